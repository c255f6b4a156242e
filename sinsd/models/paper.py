"""The 28-state SINS model (SPEC §2, paper eqs. 1–2): dynamics, observation, noise, Jacobians.

Everything is batched on the leading axis: ``propagate`` takes ``(28,)`` or ``(N, 28)`` and
serves one EKF mean, 57 sigma points and 10⁵ particles through the same code.

Continuous dynamics (paper eq. 1, with the Gauss–Markov sign fixed, SPEC §2)::

    ṙ = v
    v̇ = g_n(r) + C(Q) a − 2 ω_ie^n × v
    Q̇ = ½ Ω(ω) Q
    ȧ = w_a,  ω̇ = w_ω                         (random walks, PSD q_a, q_ω)
    ṡ = −(s − s̄)/τ_s + w_s,  ḃ = −(b − b̄)/τ_b + w_b   (first-order Gauss–Markov)

The Gauss–Markov processes revert to the configured prior mean s̄, b̄ (the sensor table's
"mean"); with a zero mean this is exactly SPEC's ṡ = −s/τ + w. Their driving noise is chosen
so the stationary SD equals the configured SD: q = 2σ²/τ, discretised exactly as
Φ = e^(−dt/τ), Q_d = σ²(1 − e^(−2dt/τ)).

Observation (paper eq. 2, with Earth rate added to the gyro channel)::

    Y_a = (I + S_a) a + b_a + n_a
    Y_ω = (I + S_ω)(ω + C(Q)ᵀ ω_ie^n) + b_ω + n_ω

Propagation over one epoch holds a and ω constant (their random walks have zero-mean
increments) and integrates (r, v, Q) with classical RK4 in M sub-steps, where M is chosen so
no sub-step turns more than ``max_substep_angle_rad``. The one-epoch transition Jacobian is
the exact derivative of that discrete map (tangent-linear RK4), not a first-order
approximation, so the EKF and the Cramér–Rao bound linearise the same map the sigma-point
filters and particles go through.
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
from sinsd.sensors import SensorErrors, vec3
from sinsd.state import BA, BW, N_OBS, N_STATE, SA, SW, A, Q, R, V, W

Array = NDArray[np.float64]

# Heights (m above the ellipsoid) outside which gravity is held at its value at the bound.
GRAVITY_H_MIN_M = -10_000.0
GRAVITY_H_MAX_M = 100_000.0


@dataclass(frozen=True)
class ModelParams:
    """Configuration of the model. Tuning values are ours, not the paper's (it gives none).

    q_accel: PSD of the specific-force random walk, (m/s²)²/s.
    q_gyro: PSD of the angular-rate random walk, (rad/s)²/s.
    q_norm_sd: SD per √s of a process noise along the quaternion itself. It keeps the 4×4
        quaternion block of P positive definite (the attitude has 3 DOF); its size is far
        below anything physical, and the estimate is renormalised every step.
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


class SinsModel:
    """The model as plain functions of a parameter set; holds no estimate."""

    __slots__ = ("_g_poly", "_gm_mean", "_gm_sd", "_gm_tau", "_rd_range", "_w_ie", "params")
    n = N_STATE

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

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def normalize(x: Array) -> Array:
        """x with its quaternion scaled to unit norm (in place; also returned)."""
        q = x[..., Q]
        x[..., Q] = q / np.linalg.norm(q, axis=-1, keepdims=True)
        return x

    @property
    def earth_rate(self) -> Array:
        """ω_ie^n, rad/s."""
        return self._w_ie

    def gravity(self, r_down: Array | float) -> Array:
        """γ at height h0 − r_D, m/s² (WGS-84 normal gravity with the free-air term)."""
        return normal_gravity(self.params.lat0_rad, self.params.h0_m - np.asarray(r_down))

    def substeps(self, x: Array, dt: float) -> int:
        """Sub-steps M so that |ω|·dt/M <= max_substep_angle over the whole batch."""
        w = np.asarray(x)[..., W]
        rate = float(np.sqrt(np.max(np.sum(w * w, axis=-1)))) if w.size else 0.0
        m = math.ceil(rate * abs(dt) / self.params.max_substep_angle_rad) if rate > 0 else 1
        return max(self.params.min_substeps, m, 1)

    # ------------------------------------------------------------------ dynamics
    def _f_components(self, z: list, a: list, w: list) -> list:
        """ż for z = (r, v, Q) as 10 components, constant a, ω (eq. 1).

        Written with arithmetic only, so each component may be a Python float (one state) or
        a contiguous row of a batch (component-first layout): the same algebra serves both.
        """
        _, _, rd, vn, ve, vd, q0, q1, q2, q3 = z
        ax, ay, az = a
        wx, wy, wz = w
        wn, wdn = self._w_ie[0], self._w_ie[2]
        c0, c1, c2 = self._g_poly
        lo, hi = self._rd_range
        # Normal gravity's height series holds for |h| << a; beyond the clamp (h outside
        # [−10 km, 100 km]) it would feed the vertical channel's instability to overflow.
        rdc = min(max(rd, lo), hi) if isinstance(rd, float) else np.clip(rd, lo, hi)
        g = c0 + (c1 + c2 * rdc) * rdc
        # C(Q) a / |Q|² = [(q0² − |q_v|²) a + 2 (q_v·a) q_v + 2 q0 (q_v × a)] / |Q|²: a pure
        # rotation even where an RK4 stage leaves |Q| ≠ 1 (by ~1e-3 at 0.15 rad/s), which
        # would otherwise scale the gravity-cancelling specific force.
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
        """Time derivative of z = (r, v, Q) (``(..., 10)``) for constant a, ω (eq. 1)."""
        zt, at, wt = np.moveaxis(z, -1, 0), np.moveaxis(a, -1, 0), np.moveaxis(w, -1, 0)
        return np.stack(self._f_components(list(zt), list(at), list(wt)), axis=-1)

    def _jac_single(self, z: list, a: list, w: list) -> Array:
        """∂ż/∂(r, v, Q, a, ω) for one state (10 × 16), built from floats (EKF hot path)."""
        _, _, rd, _, _, _, q0, q1, q2, q3 = z
        ax, ay, az = a
        wx, wy, wz = w
        wn, wdn = float(self._w_ie[0]), float(self._w_ie[2])
        _, c1, c2 = self._g_poly
        lo, hi = self._rd_range
        dg = c1 + 2 * c2 * rd if lo < rd < hi else 0.0
        # ∂(C(Q)a)/∂Q (NOTES): columns q0 | q_v.
        qa = q1 * ax + q2 * ay + q3 * az
        d0 = [2 * (q0 * ax + q2 * az - q3 * ay), 2 * (q0 * ay + q3 * ax - q1 * az),
              2 * (q0 * az + q1 * ay - q2 * ax)]
        qv = (q1, q2, q3)
        av = (ax, ay, az)
        sk = ((0.0, -az, ay), (az, 0.0, -ax), (-ay, ax, 0.0))
        dq = [[2 * ((qa if i == j else 0.0) + qv[i] * av[j] - av[i] * qv[j] - q0 * sk[i][j])
               for j in range(3)] for i in range(3)]
        C = [[q0*q0 + q1*q1 - q2*q2 - q3*q3, 2*(q1*q2 - q0*q3), 2*(q1*q3 + q0*q2)],
             [2*(q1*q2 + q0*q3), q0*q0 - q1*q1 + q2*q2 - q3*q3, 2*(q2*q3 - q0*q1)],
             [2*(q1*q3 - q0*q2), 2*(q2*q3 + q0*q1), q0*q0 - q1*q1 - q2*q2 + q3*q3]]
        # v̇ uses C(Q) a / n with n = |Q|²: ∂/∂Q = (∂(C a)/∂Q)/n − (C a)(2Q)ᵀ/n².
        inv = 1.0 / (q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        ca = [C[i][0] * ax + C[i][1] * ay + C[i][2] * az for i in range(3)]
        qq = (q0, q1, q2, q3)
        d0 = [d0[i] * inv - 2.0 * ca[i] * q0 * inv * inv for i in range(3)]
        dq = [[dq[i][j] * inv - 2.0 * ca[i] * qq[j + 1] * inv * inv for j in range(3)]
              for i in range(3)]
        C = [[c * inv for c in row] for row in C]
        z3 = [0.0, 0.0, 0.0]
        h = 0.5
        rows = [
            [0, 0, 0, 1, 0, 0, 0, 0, 0, 0, *z3, *z3],
            [0, 0, 0, 0, 1, 0, 0, 0, 0, 0, *z3, *z3],
            [0, 0, 0, 0, 0, 1, 0, 0, 0, 0, *z3, *z3],
            [0, 0, 0, 0, 2 * wdn, 0, d0[0], *dq[0], *C[0], *z3],
            [0, 0, 0, -2 * wdn, 0, 2 * wn, d0[1], *dq[1], *C[1], *z3],
            [0, 0, dg, 0, -2 * wn, 0, d0[2], *dq[2], *C[2], *z3],
            [0, 0, 0, 0, 0, 0, 0, -h * wx, -h * wy, -h * wz, *z3, -h * q1, -h * q2, -h * q3],
            [0, 0, 0, 0, 0, 0, h * wx, 0, h * wz, -h * wy, *z3, h * q0, -h * q3, h * q2],
            [0, 0, 0, 0, 0, 0, h * wy, -h * wz, 0, h * wx, *z3, h * q3, h * q0, -h * q1],
            [0, 0, 0, 0, 0, 0, h * wz, h * wy, -h * wx, 0, *z3, -h * q2, h * q1, h * q0],
        ]
        return np.array(rows, dtype=float)

    def _jac_f(self, z: Array, a: Array, w: Array) -> Array:
        """∂ż/∂(r, v, Q, a, ω): ``(..., 10, 16)``, analytic (NOTES: EKF Jacobians)."""
        batch = z.shape[:-1]
        J = np.zeros((*batch, 10, 16))
        q = z[..., 6:10]
        J[..., 0:3, 3:6] = np.eye(3)
        rd = z[..., 2]
        inside = (rd > self._rd_range[0]) & (rd < self._rd_range[1])
        J[..., 5, 2] = np.where(inside, self._g_poly[1] + 2.0 * self._g_poly[2] * rd, 0.0)
        wn, wd = self._w_ie[0], self._w_ie[2]
        J[..., 3, 4] = 2.0 * wd
        J[..., 4, 3] = -2.0 * wd
        J[..., 4, 5] = 2.0 * wn
        J[..., 5, 4] = -2.0 * wn
        n = np.sum(q * q, axis=-1)[..., None, None]
        C = quat.dcm(q)
        ca = C @ a[..., :, None]  # (..., 3, 1)
        J[..., 3:6, 6:10] = _d_rotate_dq(q, a) / n - 2.0 * ca * q[..., None, :] / n**2
        J[..., 3:6, 10:13] = C / n
        J[..., 6:10, 6:10] = 0.5 * quat.omega_matrix(w)
        J[..., 6:10, 13:16] = 0.5 * quat.xi_matrix(q)
        return J

    def propagate(self, x: Array, dt: float) -> Array:
        """x(t + dt) from x(t), batched ``(..., 28)`` (RK4 on (r, v, Q); exact GM decay)."""
        x = np.asarray(x, dtype=float)
        out = x.copy()
        m = self.substeps(x, dt)
        h = dt / m
        if x.ndim == 1:
            z = x[:10].tolist()
            a, w = x[A].tolist(), x[W].tolist()
            for _ in range(m):
                z = self._rk4_components(z, a, w, h)
            out[:10] = z
        else:
            xt = np.ascontiguousarray(np.moveaxis(x, -1, 0))  # component-first
            z = list(xt[:10])
            a, w = list(xt[A]), list(xt[W])
            for _ in range(m):
                z = self._rk4_components(z, a, w, h)
            out[..., :10] = np.stack(z, axis=-1)
        phi = np.exp(-abs(dt) / self._gm_tau)
        out[..., 16:] = self._gm_mean + phi * (x[..., 16:] - self._gm_mean)
        return out

    def _rk4_components(self, z: list, a: list, w: list, h: float) -> list:
        """One classical RK4 step of ż = f(z) on component lists."""
        f = self._f_components
        k1 = f(z, a, w)
        k2 = f([zi + 0.5 * h * ki for zi, ki in zip(z, k1, strict=True)], a, w)
        k3 = f([zi + 0.5 * h * ki for zi, ki in zip(z, k2, strict=True)], a, w)
        k4 = f([zi + h * ki for zi, ki in zip(z, k3, strict=True)], a, w)
        return [zi + (h / 6.0) * (p + 2.0 * q + 2.0 * r + s)
                for zi, p, q, r, s in zip(z, k1, k2, k3, k4, strict=True)]

    def propagate_jacobian(self, x: Array, dt: float) -> tuple[Array, Array]:
        """(x(t + dt), F) with F = ∂x(t+dt)/∂x(t), the exact Jacobian of :meth:`propagate`.

        Tangent-linear RK4: with E = [[S], [0, I₆]] (16 × 16) the sensitivity of the stage
        argument to (z₀, a, ω), each stage's derivative is dk = J_f(stage) · E. One state
        only (the EKF and the CRB call it per state); ``_jac_f`` is the batched twin.
        """
        x = np.asarray(x, dtype=float)
        a, w = x[A].tolist(), x[W].tolist()
        z = x[:10].copy()
        S = np.zeros((10, 16))
        S[:, :10] = np.eye(10)
        E = np.zeros((16, 16))
        E[10:, 10:] = np.eye(6)
        m = self.substeps(x, dt)
        h = dt / m
        f, jac = self._f_components, self._jac_single

        def stage(zs: Array, Ss: Array) -> tuple[Array, Array]:
            E[:10] = Ss
            zl = zs.tolist()
            return np.array(f(zl, a, w)), jac(zl, a, w) @ E

        z, S = _rk4_tangent(z, S, stage, h, m)
        out = x.copy()
        out[:10] = z
        phi = np.exp(-abs(dt) / self._gm_tau)
        out[16:] = self._gm_mean + phi * (x[16:] - self._gm_mean)
        F = np.zeros((N_STATE, N_STATE))
        F[:10, :16] = S
        idx = np.arange(10, 16)
        F[idx, idx] = 1.0
        idx = np.arange(16, 28)
        F[idx, idx] = phi
        return out, F

    # ------------------------------------------------------------------ observation
    def _w_ib(self, x: Array) -> Array:
        """ω_ib = ω + C(Q)ᵀ ω_ie^n, body, rad/s (what a gyro measures)."""
        if not self.params.earth_rate_in_obs:
            return x[..., W]
        q = x[..., Q]
        return x[..., W] + quat.rotate_t(q, np.broadcast_to(self._w_ie, (*q.shape[:-1], 3)))

    def observe(self, x: Array) -> Array:
        """h(x) = [(I + S_a) a + b_a, (I + S_ω) ω_ib + b_ω], ``(..., 6)`` (eq. 2)."""
        x = np.asarray(x, dtype=float)
        ya = (1.0 + x[..., SA]) * x[..., A] + x[..., BA]
        yw = (1.0 + x[..., SW]) * self._w_ib(x) + x[..., BW]
        return np.concatenate([ya, yw], axis=-1)

    def observe_jacobian(self, x: Array) -> Array:
        """H = ∂h/∂x, ``(..., 6, 28)``, analytic."""
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            return self._observe_jacobian_single(x)
        batch = x.shape[:-1]
        H = np.zeros((*batch, N_OBS, N_STATE))
        i3 = np.arange(3)
        H[..., i3, A.start + i3] = 1.0 + x[..., SA]
        H[..., i3, SA.start + i3] = x[..., A]
        H[..., i3, BA.start + i3] = 1.0
        H[..., 3 + i3, W.start + i3] = 1.0 + x[..., SW]
        H[..., 3 + i3, SW.start + i3] = self._w_ib(x)
        H[..., 3 + i3, BW.start + i3] = 1.0
        if self.params.earth_rate_in_obs:
            q = x[..., Q]
            u = np.broadcast_to(self._w_ie, (*batch, 3))
            H[..., 3:6, Q] = (1.0 + x[..., SW])[..., :, None] * _d_rotate_t_dq(q, u)
        return H

    def _observe_jacobian_single(self, x: Array) -> Array:
        """H for one state from floats (the EKF hot path); equals the batched formula."""
        H = np.zeros((N_OBS, N_STATE))
        xl = x.tolist()
        q0, q1, q2, q3 = xl[6:10]
        ux, uy, uz = self._w_ie.tolist() if self.params.earth_rate_in_obs else (0.0, 0.0, 0.0)
        C = _dcm_rows(q0, q1, q2, q3)
        # C(Q)ᵀ u
        cu = [C[0][i] * ux + C[1][i] * uy + C[2][i] * uz for i in range(3)]
        for i in range(3):
            H[i, 10 + i] = 1.0 + xl[16 + i]
            H[i, 16 + i] = xl[10 + i]
            H[i, 22 + i] = 1.0
            H[3 + i, 13 + i] = 1.0 + xl[19 + i]
            H[3 + i, 19 + i] = xl[13 + i] + cu[i]
            H[3 + i, 25 + i] = 1.0
        if self.params.earth_rate_in_obs:
            u = (ux, uy, uz)
            qv = (q1, q2, q3)
            qu = q1 * ux + q2 * uy + q3 * uz
            # q_v × u
            cr = (q2 * uz - q3 * uy, q3 * ux - q1 * uz, q1 * uy - q2 * ux)
            sk = ((0.0, -uz, uy), (uz, 0.0, -ux), (-uy, ux, 0.0))
            for i in range(3):
                k = 1.0 + xl[19 + i]
                H[3 + i, 6] = k * 2.0 * (q0 * u[i] - cr[i])
                for j in range(3):
                    H[3 + i, 7 + j] = k * 2.0 * ((qu if i == j else 0.0) + qv[i] * u[j]
                                                 - u[i] * qv[j] + q0 * sk[i][j])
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

    def process_noise_factor(self, x: Array, dt: float) -> Array:
        """G (28 × 31) with Q_d = G Gᵀ, evaluated at the state x (one state, not a batch).

        Columns: 9 for the specific-force random walk and its once/twice integrated effect on
        v and r (rotated to nav by C(Q)); 6 for the angular-rate walk and its integrated
        effect on Q (through ½Ξ(Q)); 12 exact Gauss–Markov increments; 1 along Q for the
        quaternion-norm term.
        """
        x = np.asarray(x, dtype=float)
        la, lw = self._chain_factors(dt)
        q = x[Q]
        q0, q1, q2, q3 = q.tolist()
        C = np.array(_dcm_rows(q0, q1, q2, q3))
        Xi = 0.5 * np.array([[-q1, -q2, -q3], [q0, -q3, q2], [q3, q0, -q1], [-q2, q1, q0]])
        G = np.zeros((N_STATE, 31))
        # a-chain: column 3i+j drives axis i with row j of the factor.
        G[A.start + _I3[:, None], 3 * _I3[:, None] + _I3[None, :]] = la[0][None, :]
        G[V, :9] = (C[:, :, None] * la[1][None, None, :]).reshape(3, 9)
        G[R, :9] = (C[:, :, None] * la[2][None, None, :]).reshape(3, 9)
        G[W.start + _I3[:, None], 9 + 2 * _I3[:, None] + np.arange(2)[None, :]] = lw[0][None, :]
        G[Q, 9:15] = (Xi[:, :, None] * lw[1][None, None, :]).reshape(4, 6)
        gm = self._gm_sd * np.sqrt(-np.expm1(-2.0 * abs(dt) / self._gm_tau))
        G[_I12 + 16, _I12 + 15] = gm
        G[Q, 27] = self.params.q_norm_sd * math.sqrt(abs(dt)) * q / np.linalg.norm(q)
        return G

    def process_noise(self, x: Array, dt: float) -> Array:
        """Q_d = G Gᵀ (28 × 28) at state x."""
        G = self.process_noise_factor(x, dt)
        return G @ G.T

    # ------------------------------------------------------------------ initial belief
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


def _dcm_rows(q0: float, q1: float, q2: float, q3: float) -> list[list[float]]:
    """C(Q) as nested lists of floats (one state)."""
    return [[q0*q0 + q1*q1 - q2*q2 - q3*q3, 2*(q1*q2 - q0*q3), 2*(q1*q3 + q0*q2)],
            [2*(q1*q2 + q0*q3), q0*q0 - q1*q1 + q2*q2 - q3*q3, 2*(q2*q3 - q0*q1)],
            [2*(q1*q3 - q0*q2), 2*(q2*q3 + q0*q1), q0*q0 - q1*q1 - q2*q2 + q3*q3]]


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
    return x, P
