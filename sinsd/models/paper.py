"""The paper's 28-state SINS model: dynamics (eq. 1), IMU observation (eq. 2), noise, Jacobians.

The state is a plain vector (:mod:`sinsd.state` names its blocks; ``docs/model.md`` gives the
layout with units and the derivation of each piece below), so x ⊕ δ = x + δ, x ⊖ y = x − y
and ``dim = n = 28``. Every method is batched on the leading axis: ``(28,)`` or ``(N, 28)``,
one EKF mean, 57 sigma points or 10⁵ particles through the same code.

Continuous dynamics::

    ṙ = v
    v̇ = g_n(r) + C(Q) a − 2 ω_ie^n × v
    Q̇ = ½ Ω(ω) Q
    ȧ = w_a,  ω̇ = w_ω                                     (random walks, PSD q_a, q_ω)
    ṡ = −(s − s̄)/τ_s + w_s,  ḃ = −(b − b̄)/τ_b + w_b      (first-order Gauss–Markov)

Observation (the IMU reading, with Earth rate in the gyro channel)::

    Y_a = (I + S_a) a + b_a + n_a
    Y_ω = (I + S_ω)(ω + C(Q)ᵀ ω_ie^n) + b_ω + n_ω
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sinsd import quat
from sinsd.earth import DEFAULT_ORIGIN, earth_rate_ned, normal_gravity, normal_gravity_dh
from sinsd.models.base import VectorState
from sinsd.sensors import SensorErrors, vec3
from sinsd.state import BA, BW, N_OBS, N_STATE, SA, SW, A, Q, R, V, W

Array = NDArray[np.float64]

# Heights (m above the ellipsoid) outside which gravity is held at its value at the bound.
GRAVITY_H_MIN_M = -10_000.0
GRAVITY_H_MAX_M = 100_000.0
# Columns of the process-noise factor G: 9 specific-force chain, 6 rate chain, 12
# Gauss–Markov, 1 quaternion norm.
N_NOISE = 31


@dataclass(frozen=True)
class ModelParams:
    """Configuration of the model. Tuning values are ours, not the paper's (it gives none).

    lat0_rad, h0_m: latitude (rad) and height (m) of the NED origin.
    q_accel: PSD of the specific-force random walk, (m/s²)²/s.
    q_gyro: PSD of the angular-rate random walk, (rad/s)²/s.
    q_norm_sd: SD per √s of a process noise along the quaternion itself, keeping the 4×4
        quaternion block of P positive definite (the attitude has 3 degrees of freedom).
    earth_rate_in_obs: add C(Q)ᵀ ω_ie^n to the gyro observation.
    max_substep_angle_rad: largest turn |ω|·h of one RK4 sub-step, rad.
    min_substeps: least number of RK4 sub-steps per epoch.
    """

    lat0_rad: float = math.radians(DEFAULT_ORIGIN.lat_deg)
    h0_m: float = DEFAULT_ORIGIN.alt_m
    sensor: SensorErrors = field(default_factory=SensorErrors)
    q_accel: float = 1e-4
    q_gyro: float = 1e-6
    q_norm_sd: float = 1e-5
    earth_rate_in_obs: bool = True
    max_substep_angle_rad: float = 0.2
    min_substeps: int = 1


class SinsModel(VectorState):
    """The paper model as a :class:`sinsd.models.base.Model`: functions of a parameter set,
    holding no estimate."""

    __slots__ = ("_g_poly", "_gm_mean", "_gm_sd", "_gm_tau", "_rd_range", "_w_ie", "params")
    name = "paper"
    n = N_STATE
    dim = N_STATE
    n_obs = N_OBS

    def __init__(self, params: ModelParams | None = None) -> None:
        self.params = params or ModelParams()
        self._w_ie = earth_rate_ned(self.params.lat0_rad)
        self._gm_mean = self.params.sensor.mean_vector()
        self._gm_sd = self.params.sensor.sd_vector()
        self._gm_tau = self.params.sensor.tau_vector()
        # γ(h0 − r_D) is exactly quadratic in r_D (free-air term): γ = c0 + c1 r_D + c2 r_D².
        h0, lat = self.params.h0_m, self.params.lat0_rad
        c2 = 0.5 * (normal_gravity(lat, h0 + 1.0) - 2 * normal_gravity(lat, h0)
                    + normal_gravity(lat, h0 - 1.0))
        c1 = -float(normal_gravity_dh(lat, h0))
        self._g_poly = (float(normal_gravity(lat, h0)), c1, float(c2))
        self._rd_range = (h0 - GRAVITY_H_MAX_M, h0 - GRAVITY_H_MIN_M)

    # ------------------------------------------------------------------ the state space
    @staticmethod
    def normalize(x: Array) -> Array:
        """x with its quaternion scaled to unit norm (in place; also returned)."""
        q = x[..., Q]
        x[..., Q] = q / np.linalg.norm(q, axis=-1, keepdims=True)
        return x

    # ------------------------------------------------------------------ helpers
    @property
    def earth_rate(self) -> Array:
        """ω_ie^n, rad/s."""
        return self._w_ie

    def gravity(self, r_down: Array | float) -> Array:
        """γ at height h0 − r_D, m/s² (WGS-84 normal gravity with the free-air term)."""
        return normal_gravity(self.params.lat0_rad, self.params.h0_m - np.asarray(r_down))

    def substeps(self, x: Array, dt: float) -> int:
        """Sub-steps M = max(min_substeps, ⌈max |ω|·|dt| / max_substep_angle⌉) over the batch."""
        w = np.asarray(x)[..., W]
        rate = float(np.sqrt(np.max(np.sum(w * w, axis=-1)))) if w.size else 0.0
        m = math.ceil(rate * abs(dt) / self.params.max_substep_angle_rad) if rate > 0 else 1
        return max(self.params.min_substeps, m, 1)

    def _gm_phi(self, dt: float) -> Array:
        """Gauss–Markov transition φ = e^(−|dt|/τ), (12,)."""
        return np.exp(-abs(dt) / self._gm_tau)

    def _gm_decay(self, s: Array, dt: float) -> Array:
        """Gauss–Markov mean over dt: s⁺ = s̄ + φ (s − s̄), s = x[..., 16:28]."""
        return self._gm_mean + self._gm_phi(dt) * (s - self._gm_mean)

    def _gm_noise_sd(self, dt: float) -> Array:
        """Gauss–Markov increment SD over dt: σ √(1 − e^(−2|dt|/τ)), (12,)."""
        return self._gm_sd * np.sqrt(-np.expm1(-2.0 * abs(dt) / self._gm_tau))

    @staticmethod
    def _no_inputs(u: object) -> None:
        if u is not None:
            raise ValueError("the paper model takes no epoch inputs (its IMU reading is the "
                             f"observation): u must be None, got {type(u).__name__}")

    # ------------------------------------------------------------------ dynamics
    def _f_components(self, z: list, a: list, w: list) -> list:
        """ż = f(z) for z = (r, v, Q) as 10 components, a and ω held.

        Arithmetic only, so each component may be a Python float or a row of a batch
        (component-first layout): the same operations in the same order either way.
        v̇ uses C(Q) a / |Q|², a pure rotation even where an RK4 stage leaves |Q| ≠ 1:
        C(Q) a = (q0² − |q_v|²) a + 2 (q_v·a) q_v + 2 q0 (q_v × a). Gravity is the quadratic
        c0 + c1 r_D + c2 r_D² with r_D clamped to the heights [GRAVITY_H_MIN_M, GRAVITY_H_MAX_M].
        """
        _, _, rd, vn, ve, vd, q0, q1, q2, q3 = z
        ax, ay, az = a
        wx, wy, wz = w
        wn, wdn = self._w_ie[0], self._w_ie[2]
        c0, c1, c2 = self._g_poly
        lo, hi = self._rd_range
        rdc = min(max(rd, lo), hi) if isinstance(rd, float) else np.clip(rd, lo, hi)
        g = c0 + (c1 + c2 * rdc) * rdc
        q00 = q0 * q0
        qvv = q1 * q1 + q2 * q2 + q3 * q3
        inv = 1.0 / (q00 + qvv)
        sc = (q00 - qvv) * inv
        k = 2.0 * inv
        dq = (q1 * ax + q2 * ay + q3 * az) * k
        k0 = q0 * k
        can = sc * ax + dq * q1 + k0 * (q2 * az - q3 * ay)
        cae = sc * ay + dq * q2 + k0 * (q3 * ax - q1 * az)
        cad = sc * az + dq * q3 + k0 * (q1 * ay - q2 * ax)
        return [vn, ve, vd,
                can + 2.0 * wdn * ve,
                cae - 2.0 * (wdn * vn - wn * vd),
                cad + g - 2.0 * wn * ve,
                0.5 * (-q1 * wx - q2 * wy - q3 * wz),
                0.5 * (q0 * wx - q3 * wy + q2 * wz),
                0.5 * (q3 * wx + q0 * wy - q1 * wz),
                0.5 * (-q2 * wx + q1 * wy + q0 * wz)]

    def _f(self, z: Array, a: Array, w: Array) -> Array:
        """ż = f(z), ``(..., 10)``, for z = (r, v, Q) ``(..., 10)`` and a, ω ``(..., 3)``."""
        zt, at, wt = np.moveaxis(z, -1, 0), np.moveaxis(a, -1, 0), np.moveaxis(w, -1, 0)
        return np.stack(self._f_components(list(zt), list(at), list(wt)), axis=-1)

    def _jac_components(self, z: list, a: list, w: list) -> Array:
        """∂ż/∂(r, v, Q, a, ω), ``(N, 10, 16)``, from component rows (N,) of z, a and ω.

        With n = |Q|²: ∂(C a/n)/∂Q = (∂(C a)/∂Q)/n − (C a)(2Q)ᵀ/n², where
        ∂(C a)/∂q0 = 2(q0 a + q_v × a) and ∂(C a)/∂q_v = 2(q_vᵀa I + q_v aᵀ − a q_vᵀ − q0[a×]);
        ∂v̇/∂a = C/n; ∂Q̇/∂Q = ½Ω(ω), ∂Q̇/∂ω = ½Ξ(Q); ∂v̇_D/∂r_D = c1 + 2 c2 r_D inside the
        gravity clamp, 0 outside; the Coriolis term gives the constant −2[ω_ie×] block.
        """
        _, _, rd, _, _, _, q0, q1, q2, q3 = z
        ax, ay, az = a
        wn, wdn = float(self._w_ie[0]), float(self._w_ie[2])
        _, c1, c2 = self._g_poly
        lo, hi = self._rd_range
        q = np.stack(z[6:10], axis=-1)
        J = np.zeros((q.shape[0], 10, 16))
        J[:, 0:3, 3:6] = np.eye(3)
        J[:, 3, 4] = 2 * wdn
        J[:, 4, 3] = -2 * wdn
        J[:, 4, 5] = 2 * wn
        J[:, 5, 4] = -2 * wn
        J[:, 5, 2] = np.where((lo < rd) & (rd < hi), c1 + 2 * c2 * rd, 0.0)
        qa = q1 * ax + q2 * ay + q3 * az
        d0 = [2 * (q0 * ax + q2 * az - q3 * ay), 2 * (q0 * ay + q3 * ax - q1 * az),
              2 * (q0 * az + q1 * ay - q2 * ax)]
        qv, av = (q1, q2, q3), (ax, ay, az)
        sk = ((0.0, -az, ay), (az, 0.0, -ax), (-ay, ax, 0.0))
        C = quat.dcm(q)
        inv = 1.0 / (q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        for i in range(3):
            ca = C[:, i, 0] * ax + C[:, i, 1] * ay + C[:, i, 2] * az
            J[:, 3 + i, 6] = d0[i] * inv - 2.0 * ca * q0 * inv * inv
            for j in range(3):
                dq = 2 * ((qa if i == j else 0.0) + qv[i] * av[j] - av[i] * qv[j]
                          - q0 * sk[i][j])
                J[:, 3 + i, 7 + j] = dq * inv - 2.0 * ca * qv[j] * inv * inv
        J[:, 3:6, 10:13] = C * inv[:, None, None]
        J[:, 6:10, 6:10] = 0.5 * quat.omega_matrix(np.stack(w, axis=-1))
        J[:, 6:10, 13:16] = 0.5 * quat.xi_matrix(q)
        return J

    def propagate(self, x: Array, dt: float, u: object = None) -> Array:
        """x(t + dt) from x(t), ``(..., 28)``.

        (r, v, Q): M = :meth:`substeps` classical RK4 steps of h = dt/M of ż = f(z) with a, ω
        held; a, ω unchanged; Gauss–Markov states s⁺ = s̄ + φ (s − s̄), φ = e^(−|dt|/τ).
        """
        self._no_inputs(u)
        x = np.asarray(x, dtype=float)
        X = x.reshape(-1, N_STATE)
        xt = np.ascontiguousarray(X.T)  # component-first
        z = list(xt[:10])
        a, w = list(xt[A]), list(xt[W])
        m = self.substeps(X, dt)
        h = dt / m
        for _ in range(m):
            z = self._rk4_components(z, a, w, h)
        out = X.copy()
        out[:, :10] = np.stack(z, axis=-1)
        out[:, 16:] = self._gm_decay(X[:, 16:], dt)
        return out.reshape(x.shape)

    def _rk4_components(self, z: list, a: list, w: list, h: float) -> list:
        """One classical RK4 step of ż = f(z) on component lists."""
        f = self._f_components
        k1 = f(z, a, w)
        k2 = f([zi + 0.5 * h * ki for zi, ki in zip(z, k1, strict=True)], a, w)
        k3 = f([zi + 0.5 * h * ki for zi, ki in zip(z, k2, strict=True)], a, w)
        k4 = f([zi + h * ki for zi, ki in zip(z, k3, strict=True)], a, w)
        return [zi + (h / 6.0) * (p + 2.0 * q + 2.0 * r + s)
                for zi, p, q, r, s in zip(z, k1, k2, k3, k4, strict=True)]

    def propagate_jacobian(self, x: Array, dt: float, u: object = None
                           ) -> tuple[Array, Array]:
        """(x(t + dt), F) with F = ∂x(t + dt)/∂x(t), the exact Jacobian of :meth:`propagate`.

        ``(28,)`` → ((28,), (28, 28)); ``(N, 28)`` → ((N, 28), (N, 28, 28)). Tangent-linear
        RK4: the sensitivity S = ∂z/∂(z₀, a, ω) (10 × 16) is carried through the same
        stages, each stage's derivative being J_f(stage) · E with E = [[S], [0, I₆]]. a and
        ω are held (identity rows), the Gauss–Markov rows are diag(φ).
        """
        self._no_inputs(u)
        x = np.asarray(x, dtype=float)
        X = x.reshape(-1, N_STATE)
        nb = X.shape[0]
        at, wt = list(X[:, A].T), list(X[:, W].T)
        S = np.zeros((nb, 10, 16))
        S[:, :, :10] = np.eye(10)
        E = np.zeros((nb, 16, 16))
        E[:, 10:, 10:] = np.eye(6)
        m = self.substeps(X, dt)

        def stage(zs: Array, Ss: Array) -> tuple[Array, Array]:
            E[:, :10] = Ss
            zl = list(zs.T)
            return (np.stack(self._f_components(zl, at, wt), axis=-1),
                    self._jac_components(zl, at, wt) @ E)

        z, S = _rk4_tangent(X[:, :10], S, stage, dt / m, m)
        out = X.copy()
        out[:, :10] = z
        out[:, 16:] = self._gm_decay(X[:, 16:], dt)
        F = np.zeros((nb, N_STATE, N_STATE))
        F[:, :10, :16] = S
        idx = np.arange(10, 16)
        F[:, idx, idx] = 1.0
        idx = np.arange(16, 28)
        F[:, idx, idx] = self._gm_phi(dt)
        return out.reshape(x.shape), F.reshape(*x.shape[:-1], N_STATE, N_STATE)

    # ------------------------------------------------------------------ observation
    # The states the observation reads as the specific force and the rate (a subclass may
    # observe others in their place: the span-mean variant, sinsd.models.paper_span).
    _obs_a = A
    _obs_w = W

    def _w_ib(self, x: Array) -> Array:
        """ω_ib = ω + C(Q)ᵀ ω_ie^n, body, rad/s (what a gyro measures)."""
        w = x[..., self._obs_w]
        if not self.params.earth_rate_in_obs:
            return w
        q = x[..., Q]
        return w + quat.rotate_t(q, np.broadcast_to(self._w_ie, (*q.shape[:-1], 3)))

    def observe(self, x: Array) -> Array:
        """h(x) = [(I + S_a) a + b_a, (I + S_ω) ω_ib + b_ω], ``(..., 6)``, m/s² and rad/s."""
        x = np.asarray(x, dtype=float)
        ya = (1.0 + x[..., SA]) * x[..., self._obs_a] + x[..., BA]
        yw = (1.0 + x[..., SW]) * self._w_ib(x) + x[..., BW]
        return np.concatenate([ya, yw], axis=-1)

    def observe_jacobian(self, x: Array) -> Array:
        """H = ∂h/∂x, ``(..., 6, n)``: diagonal in a, s_a, ω, s_ω, identity in b_a, b_ω, and
        ∂y_ω/∂Q = (I + S_ω) ∂(C(Q)ᵀ ω_ie^n)/∂Q."""
        x = np.asarray(x, dtype=float)
        batch = x.shape[:-1]
        H = np.zeros((*batch, N_OBS, self.n))
        i3 = np.arange(3)
        a, w = self._obs_a, self._obs_w
        H[..., i3, a.start + i3] = 1.0 + x[..., SA]
        H[..., i3, SA.start + i3] = x[..., a]
        H[..., i3, BA.start + i3] = 1.0
        H[..., 3 + i3, w.start + i3] = 1.0 + x[..., SW]
        H[..., 3 + i3, SW.start + i3] = self._w_ib(x)
        H[..., 3 + i3, BW.start + i3] = 1.0
        if self.params.earth_rate_in_obs:
            q = x[..., Q]
            u = np.broadcast_to(self._w_ie, (*batch, 3))
            H[..., 3:6, Q] = (1.0 + x[..., SW])[..., :, None] * _d_rotate_t_dq(q, u)
        return H

    def obs_noise_cov(self, count: int = 1, floor_sd: Array | None = None) -> Array:
        """R of an epoch observation averaging ``count`` samples: diag(σ²)/count, floored."""
        sd = self.params.sensor.obs_noise_sd() / math.sqrt(max(count, 1))
        if floor_sd is not None:
            sd = np.maximum(sd, floor_sd)
        return np.diag(sd**2)

    # ------------------------------------------------------------------ process noise
    def _chain_factors(self, dt: float) -> tuple[Array, Array]:
        """Cholesky factors of the integrated random walks, one axis.

        a-chain over (ΔW, ∫W, ∫∫W): q_a [[dt, dt²/2, dt³/6], [dt²/2, dt³/3, dt⁴/8],
        [dt³/6, dt⁴/8, dt⁵/20]]; ω-chain over (ΔW, ∫W): q_ω [[dt, dt²/2], [dt²/2, dt³/3]].
        """
        return _chain_factors(self.params.q_accel, self.params.q_gyro, abs(float(dt)))

    def process_noise_factor(self, x: Array, dt: float, u: object = None) -> Array:
        """G with Q_d = G Gᵀ over dt, at the state x: ``(28,)`` → (28, 31), ``(N, 28)`` →
        (N, 28, 31).

        Columns 0–8: the specific-force walk per axis i (column 3i + j, row j of the a-chain
        factor) on a, and rotated to nav by C(Q) on v and r; 9–14: the rate walk per axis
        (column 9 + 2i + j) on ω and through ½Ξ(Q) on Q; 15–26: the exact Gauss–Markov
        increments; 27: q_norm_sd √|dt| along Q/|Q|.
        """
        self._no_inputs(u)
        x = np.asarray(x, dtype=float)
        X = x.reshape(-1, N_STATE)
        nb = X.shape[0]
        la, lw = self._chain_factors(dt)
        q = X[:, Q]
        C = quat.dcm(q)
        Xi = 0.5 * quat.xi_matrix(q)
        G = np.zeros((nb, N_STATE, N_NOISE))
        G[:, A.start + _I3[:, None], 3 * _I3[:, None] + _I3[None, :]] = la[0][None, :]
        G[:, V, :9] = (C[:, :, :, None] * la[1]).reshape(nb, 3, 9)
        G[:, R, :9] = (C[:, :, :, None] * la[2]).reshape(nb, 3, 9)
        G[:, W.start + _I3[:, None], 9 + 2 * _I3[:, None] + np.arange(2)[None, :]] = lw[0]
        G[:, Q, 9:15] = (Xi[:, :, :, None] * lw[1]).reshape(nb, 4, 6)
        G[:, _I12 + 16, _I12 + 15] = self._gm_noise_sd(dt)
        G[:, Q, 27] = (self.params.q_norm_sd * math.sqrt(abs(dt))
                       * q / np.linalg.norm(q, axis=-1, keepdims=True))
        return G.reshape(*x.shape[:-1], N_STATE, N_NOISE)

    def process_noise(self, x: Array, dt: float) -> Array:
        """Q_d = G Gᵀ at state x, ``(..., 28, 28)``."""
        G = self.process_noise_factor(x, dt)
        return G @ np.swapaxes(G, -1, -2)

    # ------------------------------------------------------------------ initial belief
    def from_paper_belief(self, x: Array, P: Array) -> tuple[Array, Array]:
        """A 28-state belief (x, P) as this model's: unchanged here (a model with more
        states extends it)."""
        return x, P

    def initial_covariance(self, q: Array, *, pos_sd: Array, vel_sd: Array, att_sd_rad: Array,
                           accel_sd: float, rate_sd: float) -> Array:
        """P₀ from per-axis SDs. Attitude SD is a small rotation in body axes mapped to the
        quaternion by ½Ξ(Q); the quaternion-norm direction gets ``q_norm_sd``² (1 s worth)."""
        P = np.zeros((N_STATE, N_STATE))
        P[R, R] = np.diag(vec3(pos_sd) ** 2)
        P[V, V] = np.diag(vec3(vel_sd) ** 2)
        Xi = 0.5 * quat.xi_matrix(q)
        qn = q / np.linalg.norm(q)
        P[Q, Q] = Xi @ np.diag(vec3(att_sd_rad) ** 2) @ Xi.T + self.params.q_norm_sd**2 * np.outer(
            qn, qn)
        P[A, A] = np.eye(3) * accel_sd**2
        P[W, W] = np.eye(3) * rate_sd**2
        idx = np.arange(16, 28)
        P[idx, idx] = self._gm_sd**2
        return P


def _rk4_tangent(z: Array, S: Array, stage: Callable[[Array, Array], tuple[Array, Array]],
                 h: float, m: int
                 ) -> tuple[Array, Array]:
    """m classical RK4 steps of ż = f(z) together with the sensitivity S = ∂z/∂(z₀, a, ω):
    ``stage(z, S) -> (f(z), ∂f/∂(z₀, a, ω))`` gives each stage's slope and its derivative."""
    for _ in range(m):
        k1, d1 = stage(z, S)
        k2, d2 = stage(z + 0.5 * h * k1, S + 0.5 * h * d1)
        k3, d3 = stage(z + 0.5 * h * k2, S + 0.5 * h * d2)
        k4, d4 = stage(z + h * k3, S + h * d3)
        z = z + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        S = S + (h / 6.0) * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
    return z, S



_I3 = np.arange(3)
_I12 = np.arange(12)


@functools.lru_cache(maxsize=64)
def _chain_factors(q_accel: float, q_gyro: float, t: float) -> tuple[Array, Array]:
    ka = q_accel * np.array([[t, t**2 / 2, t**3 / 6],
                             [t**2 / 2, t**3 / 3, t**4 / 8],
                             [t**3 / 6, t**4 / 8, t**5 / 20]])
    kw = q_gyro * np.array([[t, t**2 / 2], [t**2 / 2, t**3 / 3]])
    la, lw = np.linalg.cholesky(ka), np.linalg.cholesky(kw)
    la.setflags(write=False)
    lw.setflags(write=False)
    return la, lw


def _d_rotate_dq(q: Array, a: Array) -> Array:
    """∂(C(Q) a)/∂Q, ``(..., 3, 4)``: [2(q0 a + q_v × a), 2(q_vᵀa I + q_v aᵀ − a q_vᵀ − q0[a×])]."""
    q0 = q[..., 0]
    qv = q[..., 1:4]
    out = np.empty((*q.shape[:-1], 3, 4))
    out[..., :, 0] = 2.0 * (q0[..., None] * a + np.cross(qv, a))
    qa = np.sum(qv * a, axis=-1)
    M = (qa[..., None, None] * np.eye(3) + qv[..., :, None] * a[..., None, :]
         - a[..., :, None] * qv[..., None, :] - q0[..., None, None] * _skew(a))
    out[..., :, 1:] = 2.0 * M
    return out


def _d_rotate_t_dq(q: Array, u: Array) -> Array:
    """∂(C(Q)ᵀ u)/∂Q, ``(..., 3, 4)``:
    [2(q0 u − q_v × u), 2(q_vᵀu I + q_v uᵀ − u q_vᵀ + q0[u×])]."""
    q0 = q[..., 0]
    qv = q[..., 1:4]
    out = np.empty((*q.shape[:-1], 3, 4))
    out[..., :, 0] = 2.0 * (q0[..., None] * u - np.cross(qv, u))
    qu = np.sum(qv * u, axis=-1)
    M = (qu[..., None, None] * np.eye(3) + qv[..., :, None] * u[..., None, :]
         - u[..., :, None] * qv[..., None, :] + q0[..., None, None] * _skew(u))
    out[..., :, 1:] = 2.0 * M
    return out


def _skew(v: Array) -> Array:
    """[v×], ``(..., 3, 3)``."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = np.zeros_like(x)
    return np.stack([np.stack([o, -z, y], -1), np.stack([z, o, -x], -1),
                     np.stack([-y, x, o], -1)], -2)


def initial_state(model: SinsModel, *, r_ned: Array, v_ned: Array, q: Array, y0: Array,
                  pos_sd: Array | float, vel_sd: Array | float, att_sd_rad: Array | float,
                  accel_sd: float = 1.0, rate_sd: float = 0.1) -> tuple[Array, Array]:
    """(x₀, P₀) from initial conditions (e.g. a GNSS fix) and the first IMU reading ``y0``.

    Scale factors and biases start at the sensor prior (table mean, SD). The specific force
    and rate start at the first reading corrected by the nominal parameters,
    a₀ = (Y_a − b̄_a)/(1 + s̄_a), ω₀ = (Y_ω − b̄_ω)/(1 + s̄_ω) − C(Q)ᵀω_ie, with vague SDs
    (``accel_sd`` m/s², ``rate_sd`` rad/s): a linearisation point, not information — the
    first update with y0 carries the information and its correlation with the biases.
    Returned as ``model.from_paper_belief(x₀, P₀)`` (the span-mean variant's 34 states).
    """
    sens = model.params.sensor
    mu = sens.mean_vector()
    x = np.zeros(N_STATE)
    x[R], x[V] = r_ned, v_ned
    x[Q] = np.asarray(q, float) / np.linalg.norm(q)
    x[A] = (y0[:3] - mu[6:9]) / (1.0 + mu[0:3])
    w_ie_b = quat.rotate_t(x[Q], model.earth_rate) if model.params.earth_rate_in_obs else 0.0
    x[W] = (y0[3:] - mu[9:12]) / (1.0 + mu[3:6]) - w_ie_b
    x[16:] = mu
    P = model.initial_covariance(x[Q], pos_sd=pos_sd, vel_sd=vel_sd, att_sd_rad=att_sd_rad,
                                 accel_sd=accel_sd, rate_sd=rate_sd)
    return model.from_paper_belief(x, P)
