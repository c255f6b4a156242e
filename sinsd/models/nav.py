"""The navigation model: the IMU as the input, pre-integrated at the sensor's own rate.

State x (22 parameters; :data:`P` … :data:`BG` name the blocks)::

    p (3) NED position, m          v (3) NED velocity, m/s       q (4) body→NED quaternion
    s_a (3) accel scale factors    s_g (3) gyro scale factors
    b_a (3) accel biases, m/s²     b_g (3) gyro biases, rad/s

Tangent (error) vector ξ (21): (ρ_p, ρ_v, φ, δs_a, δs_g, δb_a, δb_g), the navigation part
left-invariant on SE₂(3): with X = (R, v, p) and Exp the group's exponential,
X ⊕ ξ = X · Exp(ξ), i.e.::

    R' = R Exp(φ),   v' = v + R J_l(φ) ρ_v,   p' = p + R J_l(φ) ρ_p

(J_l the left Jacobian of SO(3), J_l(φ) = J_r(−φ)), so ρ_p and ρ_v are body-frame errors
(m, m/s) and φ a right rotation vector (rad); the sensor errors are additive. x ⊖ y inverts
it: φ = Log(R_yᵀ R_x), ρ = J_l(φ)⁻¹ R_yᵀ (p_x − p_y) (and likewise v). To first order the
NED errors are δp = R ρ_p, δv = R ρ_v (:func:`ned_transform`, :func:`ned_covariance`).
In these coordinates the one-epoch error map is linear in the navigation error and does not
depend on the estimated attitude (up to Earth-rate and gravity-gradient terms); what is
nonlinear is the sensor errors' part, whose second-order terms
:meth:`NavModel.second_order_moments` gives (docs/nav-model.md).

Frames, gravity and Earth rate are those of the paper model (docs/conventions.md): a local NED
frame fixed to the Earth at the origin (it turns with ω_ie, no transport rate), normal gravity
g_n = [0, 0, γ(h₀ − p_D)]. With the epoch's increments (ΔR, Δv, Δp, Δm) of
:mod:`sinsd.models.preintegration`, corrected to first order for the state's own sensor
errors, R_i = C(q_i) and T the epoch length (docs/nav-model.md)::

    R_j = Exp(−ω_ie T) R_i ΔR
    v_j = v_i + R_i Δv − [ω_ie×] R_i Δm + g T − 2 ω_ie × (v_i T + R_i Δp + ½ g T²)
    p_j = p_i + v_i T + ½ g T² + R_i Δp − [ω_ie×] R_i Δn − ω_ie × (v_i + (R_i Δv + g T)/3) T²
    e_j = ē + φ (e_i − ē),  φ = e^(−T/τ)           (scale factors and biases, Gauss–Markov)

The Earth's rotation within the epoch enters through the moments Δm and Δn; dropping them
would bias the velocity by ~g ω_ie T/2 per epoch and the position by ~g ω_ie T³/6. The model
has no observation of its own (``n_obs = 0``): the IMU is its input; aiding (GNSS, zero
velocity) comes as measurements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sinsd import quat
from sinsd.earth import (
    _M,
    WGS84_A,
    WGS84_F,
    earth_rate_ned,
    normal_gravity,
    normal_gravity_dh,
)
from sinsd.models import kernels as _k
from sinsd.models.preintegration import (
    Increments,
    preintegrate,
    psd_from_sample_sd,
    skew,
    so3_exp,
    so3_right_jacobian,
)
from sinsd.models.preintegration import cross as _cross
from sinsd.sensors import SensorErrors, vec3

Array = NDArray[np.float64]

# State blocks (x, 22) and tangent blocks (δx, 21).
P, V, Q = slice(0, 3), slice(3, 6), slice(6, 10)
SA, SG, BA, BG = slice(10, 13), slice(13, 16), slice(16, 19), slice(19, 22)
ERR = slice(10, 22)  # the sensor errors (s_a, s_g, b_a, b_g)
DP, DV, DTH = slice(0, 3), slice(3, 6), slice(6, 9)
DSA, DSG, DBA, DBG = slice(9, 12), slice(12, 15), slice(15, 18), slice(18, 21)
DERR = slice(9, 21)
N_PARAM, N_TANGENT = 22, 21
BLOCKS: dict[str, slice] = {"p": P, "v": V, "q": Q, "s_a": SA, "s_g": SG, "b_a": BA, "b_g": BG}
TANGENT_BLOCKS: dict[str, slice] = {"p": DP, "v": DV, "theta": DTH, "s_a": DSA, "s_g": DSG,
                                    "b_a": DBA, "b_g": DBG}

# Heights (m above the ellipsoid) outside which gravity is held at its value at the bound.
GRAVITY_H_MIN_M = -10_000.0
GRAVITY_H_MAX_M = 100_000.0


def so3_left_jacobian(phi: Array) -> Array:
    """J_l(φ) = J_r(−φ) = I + (1 − cos θ)/θ² [φ×] + (θ − sin θ)/θ³ [φ×]², batched (..., 3)."""
    return so3_right_jacobian(-np.asarray(phi, dtype=float))


def so3_left_jacobian_inv(phi: Array) -> Array:
    """J_l(φ)⁻¹ = I − ½ [φ×] + (1/θ² − cot(θ/2)/(2θ)) [φ×]², batched (..., 3), θ = |φ| ≤ π
    (cot(θ/2)/(2θ) = (1 + cos θ)/(2θ sin θ))."""
    phi = np.asarray(phi, dtype=float)
    th2 = np.sum(phi * phi, axis=-1)
    th = np.sqrt(th2)
    small = th2 < 1e-8
    ths = np.where(small, 1.0, th)
    c = np.where(small, 1.0 / 12.0 + th2 / 720.0,
                 1.0 / (ths * ths) - np.cos(0.5 * ths) / (2.0 * ths * np.sin(0.5 * ths)))
    K = skew(phi)
    return np.eye(3) - 0.5 * K + c[..., None, None] * (K @ K)


def _bch2_tensor() -> Array:
    """M (9, 9, 9) with ½ ad_a c = M[i, j, k] a_j c_k for a, c in (ρ_p, ρ_v, φ) order:
    ½ ad_a c = ½ (a_φ × c_p + a_p × c_φ, a_φ × c_v + a_v × c_φ, a_φ × c_φ)."""
    eps = np.zeros((3, 3, 3))
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        eps[i, j, k], eps[i, k, j] = 1.0, -1.0
    M = np.zeros((9, 9, 9))
    for o, a, c in ((DP, DTH, DP), (DP, DP, DTH), (DV, DTH, DV), (DV, DV, DTH), (DTH, DTH, DTH)):
        M[o, a, c] += 0.5 * eps
    return M


_BCH2 = _bch2_tensor()


def ned_transform(x: Array) -> Array:
    """T(x) (..., 21, 21) = blockdiag(R, R, I₃, I₁₂), R = C(q) of x (..., 22): the first-order
    map from the tangent ξ at x to the NED errors (δp, δv, δθ, δe) = T ξ."""
    x = np.asarray(x, dtype=float)
    R = quat.dcm(x[..., Q])
    T = np.zeros((*x.shape[:-1], N_TANGENT, N_TANGENT))
    T[..., DP, DP] = R
    T[..., DV, DV] = R
    i = np.arange(6, N_TANGENT)
    T[..., i, i] = 1.0
    return T


def ned_covariance(x: Array, P: Array) -> Array:
    """T P Tᵀ: the covariance (..., 21, 21) of (δp_NED, δv_NED, δθ, δe) of a belief (x, P)
    in the model's tangent (the p and v blocks R P_ρρ Rᵀ, m², (m/s)²)."""
    T = ned_transform(x)
    return T @ np.asarray(P, dtype=float) @ np.swapaxes(T, -1, -2)


def _rot_rows_cols(A: Array, L: Array | None, Rr: Array | None) -> Array:
    """A with its p and v rows left-multiplied by ``L`` and its p and v columns right-multiplied
    by ``Rr`` (each (..., 3, 3) or None), in place."""
    for b in (DP, DV):
        if L is not None:
            A[..., b, :] = L @ A[..., b, :]
        if Rr is not None:
            A[..., :, b] = A[..., :, b] @ Rr
    return A


@dataclass(frozen=True, slots=True)
class ImuEpoch:
    """One epoch's IMU samples, the model's input ``u``.

    ``t`` (K,) sensor time, s; ``gyro`` (K, 3) rad/s and ``accel`` (K, 3) m/s², raw body-frame
    readings (mounting applied). The epoch runs from ``t0`` (the previous epoch's last sample
    time) to ``t[-1]``; ``gyro0``/``accel0`` is the sample at ``t0`` when known.
    """

    t: Array
    gyro: Array
    accel: Array
    t0: float
    gyro0: Array | None = None
    accel0: Array | None = None
    _memo: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t0) if self.t.size else 0.0


def split_epochs(t: Array, gyro: Array, accel: Array, *, t0: float, epoch_s: float = 1.0
                 ) -> list[ImuEpoch]:
    """The samples after ``t0`` cut into consecutive epochs of ``epoch_s`` seconds.

    Epoch i holds the samples with ``t0 + i·epoch_s < t ≤ t0 + (i+1)·epoch_s`` (at least one;
    the last may be shorter); each epoch starts at the previous epoch's last sample time and
    carries that sample as ``gyro0``/``accel0``. ``t`` (K,) s, increasing; ``gyro``/``accel``
    (K, 3)."""
    t = np.asarray(t, dtype=float)
    out: list[ImuEpoch] = []
    start, prev, k, i = float(t0), None, int(np.searchsorted(t, t0, side="right")), 1
    while k < t.size:
        j = int(np.searchsorted(t, t0 + i * epoch_s, side="right"))
        i += 1
        if j <= k:
            continue
        g0 = None if prev is None else gyro[prev]
        a0 = None if prev is None else accel[prev]
        out.append(ImuEpoch(t[k:j], gyro[k:j], accel[k:j], start, g0, a0))
        start, prev, k = float(t[j - 1]), j - 1, j
    return out


@dataclass(frozen=True)
class NavParams:
    """Configuration of the navigation model.

    ``sample_rate_hz``: the rate at which ``sensor``'s per-sample noise SDs hold (the paper's
    Table 1 is the ADIS16354 at 819.2 SPS); the model turns them into white-noise densities
    N = σ²/f so any sample rate gets the covariance it should. ``sample_kind``: ``"point"``
    (instantaneous samples, integrated by the trapezoid between samples) or ``"mean"``
    (each sample the mean over the interval it ends). ``relinearize_sd``: re-integrate the
    samples when the state's sensor errors move more than this many prior SDs from the
    linearisation point of the cached increments.
    """

    lat0_rad: float = math.radians(56.47)
    h0_m: float = 150.0
    sensor: SensorErrors = field(default_factory=SensorErrors)
    sample_rate_hz: float = 819.2
    sample_kind: str = "point"
    relinearize_sd: float = 0.5


class NavModel:
    """The IMU-as-input navigation model (see the module docstring); holds no estimate."""

    name = "nav"
    n = N_PARAM
    dim = N_TANGENT
    n_obs = 0

    __slots__ = (
        "_Wt",
        "_c1",
        "_consts",
        "_g_consts",
        "_gm_mean",
        "_gm_sd",
        "_gm_tau",
        "_grav",
        "_psd",
        "_relin_tol",
        "_w_ie",
        "params",
    )

    def __init__(self, params: NavParams | None = None) -> None:
        self.params = params or NavParams()
        s = self.params.sensor
        self._w_ie = earth_rate_ned(self.params.lat0_rad)
        self._Wt = np.ascontiguousarray(skew(self._w_ie).T)  # ω_ie × a = a [ω_ie×]ᵀ
        # Sensor errors in state order (s_a, s_g, b_a, b_g).
        self._gm_mean = np.concatenate([vec3(s.accel_scale_mean), vec3(s.gyro_scale_mean),
                                        vec3(s.accel_bias_mean), vec3(s.gyro_bias_mean)])
        self._gm_sd = np.concatenate([vec3(s.accel_scale_sd), vec3(s.gyro_scale_sd),
                                      vec3(s.accel_bias_sd), vec3(s.gyro_bias_sd)])
        self._gm_tau = np.repeat([s.tau_scale_s, s.tau_scale_s, s.tau_bias_s, s.tau_bias_s], 3)
        self._psd = (psd_from_sample_sd(vec3(s.gyro_noise_sd), self.params.sample_rate_hz),
                     psd_from_sample_sd(vec3(s.accel_noise_sd), self.params.sample_rate_hz))
        self._c1 = -float(normal_gravity_dh(self.params.lat0_rad, self.params.h0_m))
        self._consts: tuple[Increments, dict] | None = None
        self._relin_tol = self.params.relinearize_sd * self._gm_sd
        s2 = float(np.sin(self.params.lat0_rad) ** 2)
        self._g_consts = (float(normal_gravity(self.params.lat0_rad, 0.0)),
                          2.0 / WGS84_A * (1.0 + WGS84_F + _M - 2.0 * WGS84_F * s2))
        self._grav = np.array([*self._g_consts, self.params.h0_m, WGS84_A, GRAVITY_H_MIN_M,
                               GRAVITY_H_MAX_M])

    # ------------------------------------------------------------------ manifold
    @staticmethod
    def normalize(x: Array) -> Array:
        """x with its quaternion scaled to unit norm (in place; also returned)."""
        q = x[..., Q]
        x[..., Q] = q / np.linalg.norm(q, axis=-1, keepdims=True)
        return x

    def retract(self, x: Array, dx: Array) -> Array:
        """x ⊕ ξ: R Exp(φ), v + R J_l(φ) ρ_v, p + R J_l(φ) ρ_p, e + δe (module docstring);
        J_l(φ) ρ = ρ + β φ × ρ + γ φ × (φ × ρ), β = (1 − cos θ)/θ², γ = (θ − sin θ)/θ³."""
        x = np.asarray(x, dtype=float)
        dx = np.asarray(dx, dtype=float)
        if _k.FAST:
            return _batched(_k.retract, x, dx, N_PARAM)
        out = np.empty((*np.broadcast_shapes(x.shape[:-1], dx.shape[:-1]), N_PARAM))
        phi = dx[..., DTH]
        b, c = _jacobian_coefficients(phi)
        R = _dcm(x[..., Q])
        for blk, rho in ((P, dx[..., DP]), (V, dx[..., DV])):
            pr = _cross(phi, rho)
            j = rho + b[..., None] * pr + c[..., None] * _cross(phi, pr)  # J_l(φ) ρ
            out[..., blk] = x[..., blk] + _matvec(R, j)
        out[..., Q] = _qmul(x[..., Q], _qexp(phi))
        out[..., ERR] = x[..., ERR] + dx[..., DERR]
        return out

    def difference(self, x: Array, y: Array) -> Array:
        """x ⊖ y: φ = Log(q_y⁻¹ ⊗ q_x), ρ = J_l(φ)⁻¹ R_yᵀ (p_x − p_y) and likewise for v,
        δe = e_x − e_y; J_l(φ)⁻¹ w = w − ½ φ × w + c φ × (φ × w) (:func:`so3_left_jacobian_inv`)."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if _k.FAST:
            return _batched(_k.difference, x, y, N_TANGENT)
        out = np.empty((*np.broadcast_shapes(x.shape[:-1], y.shape[:-1]), N_TANGENT))
        phi = _rotvec(_qmul(quat.conjugate(y[..., Q]), x[..., Q]))
        out[..., DTH] = phi
        c = _jacobian_inv_coefficient(phi)[..., None]
        Rt = np.swapaxes(_dcm(y[..., Q]), -1, -2)
        for blk, d in ((DP, x[..., P] - y[..., P]), (DV, x[..., V] - y[..., V])):
            w = _matvec(Rt, d)
            pw = _cross(phi, w)
            out[..., blk] = w - 0.5 * pw + c * _cross(phi, pw)
        out[..., DERR] = x[..., ERR] - y[..., ERR]
        return out

    def mean(self, X: Array, w: Array | None = None) -> Array:
        """Weighted mean on the manifold: the point x̄ with Σ wᵢ (xᵢ ⊖ x̄) = 0; ``w`` None:
        equal weights (:meth:`_mean`)."""
        return self._mean(X, w, False)[0]

    def mean_difference(self, X: Array, w: Array | None = None) -> tuple[Array, Array]:
        """(x̄, D): :meth:`mean` and the deviations D = X ⊖ x̄ (N, 21) (:meth:`difference`),
        from the quantities the mean computes: φᵢ at x̄, and ρᵢ = J_l(φᵢ)⁻¹ R̄ᵀ pᵢ −
        J_l(φᵢ)⁻¹ R̄ᵀ p̄ (likewise for v)."""
        out, D = self._mean(X, w, True)
        return out, D  # type: ignore[return-value]

    def _mean(self, X: Array, w: Array | None, deviations: bool
              ) -> tuple[Array, Array | None]:
        """The weighted mean x̄ (and, if ``deviations``, X ⊖ x̄).

        The attitude part, Σ wᵢ φᵢ = 0 with φᵢ = Log(q̄⁻¹ ⊗ qᵢ), involves q̄ alone: Gauss–Newton
        (q̄ ← q̄ ⊗ Exp(Σ wᵢ φᵢ)) from the sign-aligned chordal mean, to |step|² < 1e-24 rad²
        (at most ten iterations). Given q̄ the position and velocity parts are linear,
        Σ wᵢ J_l(φᵢ)⁻¹ R̄ᵀ (pᵢ − p̄) = 0, so p̄ = R̄ W⁻¹ Σ wᵢ J_l(φᵢ)⁻¹ R̄ᵀ pᵢ with
        W = Σ wᵢ J_l(φᵢ)⁻¹ (likewise v̄); the sensor errors are the arithmetic mean. With
        J_l(φ)⁻¹ = I − ½ [φ×] + c (φφᵀ − |φ|² I), W = (Σ wᵢ − Σ wᵢ cᵢ |φᵢ|²) I
        − ½ [(Σ wᵢ φᵢ)×] + Σ wᵢ cᵢ φᵢ φᵢᵀ."""
        X = np.ascontiguousarray(X, dtype=float)
        w = (np.full(X.shape[0], 1.0 / X.shape[0]) if w is None
             else np.ascontiguousarray(w, dtype=float))
        if _k.FAST:
            out, D = _k.mean(X, w, deviations)
            return out, (D if deviations else None)
        out = w @ X
        q = X[:, Q]
        sign = np.where(q @ q[int(np.argmax(w))] < 0.0, -1.0, 1.0)
        qm = (w * sign) @ q
        qm = qm / math.sqrt(float(qm @ qm))
        for _ in range(10):
            phi = _rotvec(q @ _left_matrix(quat.conjugate(qm)).T)  # Log(q̄⁻¹ ⊗ qᵢ)
            d = w @ phi
            qm = _left_matrix(qm) @ _qexp1(d)
            qm = qm / math.sqrt(float(qm @ qm))
            if float(d @ d) < 1e-24:
                break
        phi = _rotvec(q @ _left_matrix(quat.conjugate(qm)).T)
        c = _jacobian_inv_coefficient(phi)
        wc = w * c
        sw, wp = float(np.sum(w)), w @ phi
        W = (sw - float(wc @ _sq_norm(phi))) * np.eye(3) - 0.5 * skew(wp) + (phi.T * wc) @ phi
        Rm = _dcm(qm)
        b = X[:, 0:6].reshape(-1, 2, 3) @ Rm  # R̄ᵀ pᵢ, R̄ᵀ vᵢ (N, 2, 3)
        ph = phi[:, None, :]
        pb = _cross(ph, b)
        cc = c[:, None, None]
        Jb = b - 0.5 * pb + cc * _cross(ph, pb)  # J_l(φᵢ)⁻¹ R̄ᵀ pᵢ, J_l(φᵢ)⁻¹ R̄ᵀ vᵢ
        rhs = w @ Jb.reshape(-1, 6)
        pv = Rm @ np.linalg.solve(W, rhs.reshape(2, 3).T)
        out[P], out[V], out[Q] = pv[:, 0], pv[:, 1], qm
        if not deviations:
            return out, None
        bm = (pv.T @ Rm)[None]  # R̄ᵀ p̄, R̄ᵀ v̄ (1, 2, 3)
        pbm = _cross(ph, bm)
        Jd = Jb - (bm - 0.5 * pbm + cc * _cross(ph, pbm))
        D = np.empty((X.shape[0], N_TANGENT))
        D[:, DP], D[:, DV], D[:, DTH] = Jd[:, 0], Jd[:, 1], phi
        D[:, DERR] = X[:, ERR] - out[ERR]
        return out, D

    # ------------------------------------------------------------------ input
    def increments(self, u: ImuEpoch, x_lin: Array) -> Increments:
        """The epoch's increments at a linearisation point near the sensor errors of
        ``x_lin`` (22,): the cached ones (of this model's parameters) if within
        ``relinearize_sd`` prior SDs, else re-integrated at ``x_lin``'s errors."""
        memo = u._memo
        err = np.asarray(x_lin, float)[ERR]
        owner, inc, lin = memo.get("inc", (None, None, None))
        if owner is self.params and np.all(np.abs(err - lin) <= self._relin_tol):
            return inc  # the cached increments (of this model's noise densities) still hold
        if u.t.size == 0:
            raise ValueError("the nav model needs the epoch's IMU samples (got none)")
        inc = preintegrate(u.t, u.gyro, u.accel, t0=u.t0, gyro0=u.gyro0, accel0=u.accel0,
                           b_g=err[9:12], s_g=err[3:6], b_a=err[6:9], s_a=err[0:3],
                           gyro_psd=self._psd[0], accel_psd=self._psd[1],
                           kind=self.params.sample_kind)
        # The linearisation point in state order (s_a, s_g, b_a, b_g).
        lin = np.concatenate([inc.lin_a[3:], inc.lin_g[3:], inc.lin_a[:3], inc.lin_g[:3]])
        memo["inc"] = (self.params, inc, lin)
        return inc

    def _lin_point(self, x: Array) -> Array:
        return x if x.ndim == 1 else np.mean(x, axis=0)

    def _corrections(self, inc: Increments, x: Array) -> tuple[Array, Array]:
        """(δg, δa) (…, 6): the state's gyro errors (b_g, s_g) and accelerometer errors
        (b_a, s_a) minus the increments' linearisation point."""
        dg = np.concatenate([x[..., BG], x[..., SG]], axis=-1) - inc.lin_g
        da = np.concatenate([x[..., BA], x[..., SA]], axis=-1) - inc.lin_a
        return dg, da

    def gravity_scalar(self, p_down: float) -> float:
        """:meth:`gravity` for one height, on floats: γ₀ (1 − k h + 3 h²/a²) with the
        latitude's γ₀ and k of :func:`sinsd.earth.normal_gravity` computed once."""
        g0, k = self._g_consts
        h = min(max(self.params.h0_m - p_down, GRAVITY_H_MIN_M), GRAVITY_H_MAX_M)
        return g0 * (1.0 - k * h + 3.0 * h**2 / WGS84_A**2)

    def gravity(self, p_down: Array | float) -> Array:
        """γ at height h₀ − p_D (held beyond [−10 km, 100 km]), m/s²:
        :func:`sinsd.earth.normal_gravity` with its latitude terms computed once."""
        g0, k = self._g_consts
        h = np.clip(self.params.h0_m - np.asarray(p_down, float), GRAVITY_H_MIN_M,
                    GRAVITY_H_MAX_M)
        return g0 * (1.0 - k * h + 3.0 * h**2 / WGS84_A**2)

    # ------------------------------------------------------------------ dynamics
    def propagate(self, x: Array, dt: float, u: object = None) -> Array:
        """x(t + T) from x(t), batched ``(..., 22)``; ``u`` is the epoch's :class:`ImuEpoch`
        (``dt`` must equal its duration)."""
        x = np.asarray(x, dtype=float)
        epoch = _require_epoch(u, dt)
        inc = self.increments(epoch, self._lin_point(x))
        return self._propagate(x, inc)[0]

    def _epoch_constants(self, inc: Increments) -> dict:
        """What the propagation of every state over the epoch of ``inc`` shares (memoised for
        the last increments): the stacked sensor-error Jacobians (also as J^p, J^v (3, 12) in
        the tangent's order s_a, s_g, b_a, b_g), the quaternions of ΔR and of Exp(−ω_ie T),
        [ω_ie×]ᵀ and the Gauss–Markov decay φ."""
        if self._consts is not None and self._consts[0] is inc:
            return self._consts[1]
        T = inc.dt
        c = {"Jg": np.ascontiguousarray(np.concatenate([inc.J_R_g, inc.J_v_g, inc.J_p_g]).T),
             "Ja": np.ascontiguousarray(np.concatenate([inc.J_v_a, inc.J_p_a]).T),  # (6, 6)
             "q_dR": inc.dq, "q_e": _qexp1(-self._w_ie * T), "Wt": self._Wt,
             "phi": np.exp(-abs(T) / self._gm_tau),
             "lin": np.concatenate([inc.lin_g, inc.lin_a]),
             "inc": np.stack([inc.dv, inc.dp, inc.dm, inc.dn])}
        for key, Ja, Jg in (("Jp_e", inc.J_p_a, inc.J_p_g), ("Jv_e", inc.J_v_a, inc.J_v_g)):
            c[key] = np.concatenate([Ja[:, 3:], Jg[:, 3:], Ja[:, :3], Jg[:, :3]], axis=1)
        self._consts = (inc, c)
        return c

    def _propagate(self, x: Array, inc: Increments) -> tuple[Array, dict]:
        T = inc.dt
        c = self._epoch_constants(inc)
        if not _k.FAST:
            return self._propagate_numpy(x, inc, c)
        lead = x.shape[:-1]
        out, R_i, dv, dp, phi_g, gam = _k.propagate(
            np.ascontiguousarray(x.reshape(-1, N_PARAM)), c["lin"], c["Jg"], c["Ja"], c["inc"],
            c["q_dR"], c["q_e"], self._w_ie, float(T), self._gm_mean, c["phi"], self._grav)
        return out.reshape(x.shape), {
            "R_i": R_i.reshape(*lead, 3, 3), "dv": dv.reshape(*lead, 3),
            "dp": dp.reshape(*lead, 3), "phi_g": phi_g.reshape(*lead, 3), "phi": c["phi"],
            "gam": gam.reshape(lead)}

    def _propagate_numpy(self, x: Array, inc: Increments, c: dict) -> tuple[Array, dict]:
        """:meth:`_propagate` on numpy arrays (the fallback of :mod:`sinsd.models.kernels`)."""
        T = inc.dt
        dg, da = self._corrections(inc, x)
        cg = dg @ c["Jg"]  # (…, 9): J^R_g δg, J^v_g δg, J^p_g δg
        ca = da @ c["Ja"]  # (…, 6): J^v_a δa, J^p_a δa
        phi_g = cg[..., 0:3]
        dv = inc.dv + cg[..., 3:6] + ca[..., 0:3]
        dp = inc.dp + cg[..., 6:9] + ca[..., 3:6]
        q_i = x[..., Q]
        R_i = _dcm(q_i)
        gam = self.gravity(x[..., 2])
        g = np.zeros((*x.shape[:-1], 3))
        g[..., 2] = gam
        Rd = R_i @ np.stack([dv, dp], axis=-1)  # (…, 3, 2)
        Rdv, Rdp = Rd[..., 0], Rd[..., 1]
        Rmn = R_i @ c["inc"][2:4].T  # R_i Δm, R_i Δn
        v_i = x[..., V]
        Wt = c["Wt"]  # ω_ie × a = a [ω_ie×]ᵀ
        out = np.empty_like(x)
        out[..., V] = (v_i + Rdv + g * T
                       - (Rmn[..., 0] + 2.0 * (v_i * T + Rdp + 0.5 * g * T * T)) @ Wt)
        out[..., P] = (x[..., P] + v_i * T + 0.5 * g * T * T + Rdp
                       - (Rmn[..., 1] + (v_i + (Rdv + g * T) / 3.0) * (T * T)) @ Wt)
        q_j = _qmul(c["q_e"], _qmul(q_i, _qmul(c["q_dR"], _qexp(phi_g))))
        out[..., Q] = q_j / np.linalg.norm(q_j, axis=-1, keepdims=True)
        phi = c["phi"]
        out[..., ERR] = self._gm_mean + phi * (x[..., ERR] - self._gm_mean)
        return out, {"R_i": R_i, "dv": dv, "dp": dp, "phi_g": phi_g, "phi": phi, "gam": gam}

    def _attitude(self, x: Array, inc: Increments) -> Array:
        """q_j (4,) of one state x (22,) over the epoch of ``inc``, as :meth:`_propagate`:
        Exp(−ω_ie T) ⊗ q_i ⊗ ΔR ⊗ Exp(J^R_g δg), normalised (4 × 4 products)."""
        c = self._epoch_constants(inc)
        dg = np.concatenate([x[BG], x[SG]]) - inc.lin_g
        q = _qexp1(dg @ c["Jg"][:, 0:3])
        for p in (c["q_dR"], x[Q], c["q_e"]):
            q = _left_matrix(p) @ q
        return q / math.sqrt(float(q @ q))

    def propagate_jacobian(self, x: Array, dt: float, u: object = None
                           ) -> tuple[Array, Array]:
        """(x(t + T), F), batched ``(..., 22)`` → ``((..., 22), (..., 21, 21))``;
        F = ∂(x⁺ ⊖ x̄⁺)/∂(x ⊖ x̄) in the left-invariant tangent (first order in the
        sensor-error corrections and in ω_ie). With ΔR' = ΔR Exp(J^R_g δg) and, for ω_ie = 0
        and constant gravity, the blocks are those of Ad(Υ⁻¹) for the epoch's increment
        Υ = (ΔR', Δv, Δp) composed with ρ_p += T ρ_v::

            F_pp = ΔR'ᵀ, F_pv = T ΔR'ᵀ, F_pθ = −ΔR'ᵀ [Δp×], F_vv = ΔR'ᵀ, F_vθ = −ΔR'ᵀ [Δv×],
            F_θθ = ΔR'ᵀ, F_p,e = ΔR'ᵀ J^p_e, F_v,e = ΔR'ᵀ J^v_e, F_θ,g = J_r(J^R_g δg) J^R_g

        (none depends on R_i); the Earth-rate and gravity-gradient terms are those of the NED
        Jacobian F_NED carried over exactly, F = T(x⁺)⁻¹ F_NED T(x) (:func:`ned_transform`).
        A batch shares one set of increments, at the batch's mean sensor errors."""
        x = np.asarray(x, dtype=float)
        epoch = _require_epoch(u, dt)
        inc = self.increments(epoch, self._lin_point(x))
        out, k = self._propagate(x, inc)
        F = self._transition(x, inc, k)
        R_jt = np.swapaxes(_dcm(out[..., Q]), -1, -2)
        return out, _rot_rows_cols(F, R_jt, k["R_i"])

    def _transition(self, x: Array, inc: Increments, k: dict) -> Array:
        """F_NED (…, 21, 21) = ∂(x⁺ − x̄⁺)/∂(x − x̄) with additive NED p, v errors and the
        body rotation vector, from the quantities of :meth:`_propagate`."""
        T = inc.dt
        R_i, dv, dp = k["R_i"], k["dv"], k["dp"]
        W = skew(self._w_ie)
        F = np.zeros((*x.shape[:-1], N_TANGENT, N_TANGENT))
        i3 = np.eye(3)
        h = self.params.h0_m - x[..., 2]
        dgam = np.where((GRAVITY_H_MIN_M < h) & (h < GRAVITY_H_MAX_M), self._c1, 0.0)
        WR = W @ R_i
        # position
        F[..., DP, DP] = i3
        F[..., 2, 2] += 0.5 * T * T * dgam
        F[..., DP, DV] = T * i3 - W * T * T
        F[..., DP, DTH] = -R_i @ skew(dp) + WR @ (skew(inc.dn) + skew(dv) * (T * T / 3.0))
        # velocity
        F[..., DV, DV] = i3 - 2.0 * W * T
        F[..., 5, 2] = T * dgam
        F[..., DV, DTH] = -R_i @ skew(dv) + WR @ skew(inc.dm) + 2.0 * WR @ skew(dp)
        # attitude: R_j = E R_i Exp(δθ) ΔR' → δθ_j = ΔR'ᵀ δθ_i + J_r(φ_g) J^R δg
        dR = inc.dR @ so3_exp(k["phi_g"])
        F[..., DTH, DTH] = np.swapaxes(dR, -1, -2)
        JrJ = so3_right_jacobian(k["phi_g"]) @ inc.J_R_g
        # sensor-error columns: (b_g, s_g) and (b_a, s_a) blocks of the increments' Jacobians
        k3 = T * T / 3.0
        Jg = np.concatenate([inc.J_p_g, inc.J_v_g], axis=1)  # (3, 12): [J^p_g, J^v_g]
        Ja = np.concatenate([inc.J_p_a, inc.J_v_a], axis=1)
        RJg, RJa = R_i @ Jg, R_i @ Ja
        WRJg, WRJa = W @ RJg, W @ RJa
        for cols, blk in ((DBG, slice(0, 3)), (DSG, slice(3, 6))):
            pb, vb = blk, slice(6 + blk.start, 6 + blk.stop)
            F[..., DP, cols] = RJg[..., pb] - k3 * WRJg[..., vb]
            F[..., DV, cols] = RJg[..., vb] - 2.0 * WRJg[..., pb]
            F[..., DTH, cols] = JrJ[..., blk]
        for cols, blk in ((DBA, slice(0, 3)), (DSA, slice(3, 6))):
            pb, vb = blk, slice(6 + blk.start, 6 + blk.stop)
            F[..., DP, cols] = RJa[..., pb] - k3 * WRJa[..., vb]
            F[..., DV, cols] = RJa[..., vb] - 2.0 * WRJa[..., pb]
        idx = np.arange(9, 21)
        F[..., idx, idx] = k["phi"]
        return F

    def second_order_moments(self, F: Array, P: Array) -> tuple[Array, Array]:
        """(μ (21,), Q₂ (21, 21)): the mean and covariance of the second-order part of the
        one-epoch error map for a prior error ξ ~ N(0, P) and the epoch's F (21, 21).

        Over an epoch the navigation error composes as Exp(ξ⁺) = Exp(a) Exp(c), a = F_nn ξ_n
        the linear map of the navigation error and c = F_ne δe the increments' error due to
        the sensor errors (n = ρ_p, ρ_v, φ; e = the sensor errors), so to second order
        (Baker–Campbell–Hausdorff) ξ⁺_n = a + c + b, b = ½ ad_a c, bilinear in the
        body-frame errors and the gyro errors (½ ρ × J δg: ρ of hundreds of metres turns with
        the gyro error's rotation). With S_aa, S_cc, S_ac the (cross-)covariances of a and c
        and b_i = M_ijk a_j c_k (Isserlis)::

            μ_i = M_ijk S_ac[j, k]
            Q₂[i, l] = M_ijk M_lmn (S_aa[j, m] S_cc[k, n] + S_ac[j, n] S_ac[m, k])

        (zero in the sensor-error rows). A linearised filter that adds these keeps its
        covariance consistent when the body-frame errors grow large."""
        F = np.asarray(F, dtype=float)
        P = np.asarray(P, dtype=float)
        A = F[:9, :9] @ P[:9]  # a's rows: F_nn [P_nn P_ne]
        Fe = F[:9, 9:]
        Saa = A[:, :9] @ F[:9, :9].T
        Sac = A[:, 9:] @ Fe.T
        Scc = Fe @ P[9:, 9:] @ Fe.T
        mu = np.zeros(N_TANGENT)
        mu[:9] = np.einsum("ijk,jk->i", _BCH2, Sac)
        Ma = np.einsum("ijk,jm->imk", _BCH2, Saa)  # (9, 9, 9)
        Q = np.einsum("imk,lmn,kn->il", Ma, _BCH2, Scc, optimize=True)
        Mb = np.einsum("ijk,jn->ink", _BCH2, Sac)
        Q += np.einsum("ink,lmn,mk->il", Mb, _BCH2, Sac, optimize=True)
        Q2 = np.zeros((N_TANGENT, N_TANGENT))
        Q2[:9, :9] = 0.5 * (Q + Q.T)
        return mu, Q2

    def process_noise_factor(self, x: Array, dt: float, u: object = None) -> Array:
        """G (…, 21, 21) with Q_d = G Gᵀ at the state x, batched ``(..., 22)``: the
        increments' noise L (rows θ, v, p, body frame at t_i) in the tangent at x⁺,
        G_θ = L_θ, G_v = R_jᵀ R_i L_v, G_p = R_jᵀ R_i L_p (R_jᵀ R_i = ΔR'ᵀ for ω_ie = 0),
        and the exact Gauss–Markov increments σ √(1 − e^(−2T/τ)). A batch shares one set of
        increments, at the batch's mean sensor errors."""
        x = np.asarray(x, dtype=float)
        epoch = _require_epoch(u, dt)
        inc = self.increments(epoch, self._lin_point(x))
        if x.ndim == 1:  # one state: only its attitude is propagated, R_jᵀ R_i = C(q_j)ᵀ C(q_i)
            q_j = self._attitude(x, inc)
            A = _dcm(q_j).T @ _dcm(x[Q])
        else:
            out, k = self._propagate(x, inc)
            A = np.swapaxes(quat.dcm(out[..., Q]), -1, -2) @ k["R_i"]
        L = increment_noise_factor(epoch, inc)  # rows (θ, v, p)
        G = np.zeros((*x.shape[:-1], N_TANGENT, N_TANGENT))
        G[..., DTH, :9] = L[0:3]
        G[..., DV, :9] = A @ L[3:6]
        G[..., DP, :9] = A @ L[6:9]
        G[..., np.arange(9, 21), np.arange(9, 21)] = self.markov_noise_sd(inc.dt)
        return G

    def markov_noise_sd(self, dt: float) -> Array:
        """The Gauss–Markov states' discrete noise SD σ √(1 − e^(−2|T|/τ)) over T, (12,)."""
        return self._gm_sd * np.sqrt(-np.expm1(-2.0 * abs(dt) / self._gm_tau))

    # ------------------------------------------------------------------ observation
    def observe(self, x: Array) -> Array:
        """The model has no observation of its own: ``(..., 0)``."""
        x = np.asarray(x, dtype=float)
        return np.zeros((*x.shape[:-1], 0))

    def observe_jacobian(self, x: Array) -> Array:
        x = np.asarray(x, dtype=float)
        return np.zeros((*x.shape[:-1], 0, N_TANGENT))

    # ------------------------------------------------------------------ initial belief
    def initial_belief(self, *, r_ned: Array, v_ned: Array, q: Array, pos_sd: Array | float,
                       vel_sd: Array | float, att_sd_rad: Array | float
                       ) -> tuple[Array, Array]:
        """(x₀, P₀): the given position, velocity and attitude with their SDs (position and
        velocity per NED axis, m and m/s; attitude as a body rotation vector, rad), sensor
        errors at the table's mean and SD. In the tangent, P₀ = T⁻¹ diag(σ²) T⁻ᵀ
        (:func:`ned_transform`): the ρ blocks are Rᵀ diag(σ_p²) R and Rᵀ diag(σ_v²) R."""
        x = np.zeros(N_PARAM)
        x[P], x[V] = r_ned, v_ned
        x[Q] = np.asarray(q, float) / np.linalg.norm(q)
        x[ERR] = self._gm_mean
        sd = np.concatenate([vec3(pos_sd), vec3(vel_sd), vec3(att_sd_rad), self._gm_sd])
        Rt = quat.dcm(x[Q]).T
        return x, _rot_rows_cols(np.diag(sd**2), Rt, Rt.T)

    def ned_covariance(self, x: Array, P: Array) -> Array:
        """The covariance of (δp_NED, δv_NED, δθ, δe) of (x, P): :func:`ned_covariance`."""
        return ned_covariance(x, P)

    @property
    def sensor_error_mean(self) -> Array:
        """Prior mean of (s_a, s_g, b_a, b_g)."""
        return self._gm_mean.copy()

    @property
    def sensor_error_sd(self) -> Array:
        """Prior (and stationary Gauss–Markov) SD of (s_a, s_g, b_a, b_g)."""
        return self._gm_sd.copy()


def increment_noise_factor(u: ImuEpoch, inc: Increments) -> Array:
    """A square root L (9 × 9, L Lᵀ = Σ) of the covariance of the epoch's increments ``inc``,
    rows (δθ, δv, δp) in the body frame at t_0; memoised on the epoch with its increments."""
    got = u._memo.get("inc_factor")
    if got is None or got[0] is not inc:
        got = (inc, _psd_factor(inc.cov))
        u._memo["inc_factor"] = got
    return got[1]


def _batched(kernel, x: Array, y: Array, width: int) -> Array:
    """``kernel`` (rows of x, rows of y → rows of width ``width``) over the broadcast leading
    axes of x (..., n_x) and y (..., n_y)."""
    lead = np.broadcast_shapes(x.shape[:-1], y.shape[:-1])
    n = math.prod(lead)
    xs = x.reshape(-1, x.shape[-1]) if math.prod(x.shape[:-1]) in (1, n) else None
    ys = y.reshape(-1, y.shape[-1]) if math.prod(y.shape[:-1]) in (1, n) else None
    if xs is None or ys is None:  # broadcasting along more than one axis: spell it out
        xs = np.broadcast_to(x, (*lead, x.shape[-1])).reshape(-1, x.shape[-1])
        ys = np.broadcast_to(y, (*lead, y.shape[-1])).reshape(-1, y.shape[-1])
    return kernel(np.ascontiguousarray(xs), np.ascontiguousarray(ys)).reshape(*lead, width)


def _require_epoch(u: object, dt: float) -> ImuEpoch:
    if not isinstance(u, ImuEpoch):
        raise TypeError(f"the nav model's input is the epoch's ImuEpoch, got {type(u).__name__}")
    if abs(u.duration - dt) > 1e-9 * max(1.0, abs(dt)):
        raise ValueError(f"dt ({dt} s) differs from the epoch's sample span ({u.duration} s)")
    return u


def _psd_factor(S: Array) -> Array:
    """A square root L (L Lᵀ = S) of a symmetric PSD matrix: Cholesky, else eigenvalues."""
    try:
        return np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        w, U = np.linalg.eigh(0.5 * (S + S.T))
        return U * np.sqrt(np.clip(w, 0.0, None))


def _sq_norm(v: Array) -> Array:
    """|v|² over the last axis (..., 3)."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return x * x + y * y + z * z


def _matvec(R: Array, v: Array) -> Array:
    """R v over the last axes: R (..., 3, 3), v (..., 3), broadcast (written out per row, so
    a batch gives each member's own result to the bit)."""
    v0, v1, v2 = v[..., 0, None], v[..., 1, None], v[..., 2, None]
    return R[..., 0] * v0 + R[..., 1] * v1 + R[..., 2] * v2


def _dcm(q: Array) -> Array:
    """C(q) (..., 3, 3) for quaternions (..., 4) (the formulas of :func:`sinsd.quat.dcm`)."""
    q0, q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty((*q.shape[:-1], 3, 3))
    out[..., 0, 0] = q0*q0 + q1*q1 - q2*q2 - q3*q3
    out[..., 0, 1] = 2*(q1*q2 - q0*q3)
    out[..., 0, 2] = 2*(q1*q3 + q0*q2)
    out[..., 1, 0] = 2*(q1*q2 + q0*q3)
    out[..., 1, 1] = q0*q0 - q1*q1 + q2*q2 - q3*q3
    out[..., 1, 2] = 2*(q2*q3 - q0*q1)
    out[..., 2, 0] = 2*(q1*q3 - q0*q2)
    out[..., 2, 1] = 2*(q2*q3 + q0*q1)
    out[..., 2, 2] = q0*q0 - q1*q1 - q2*q2 + q3*q3
    return out


def _left_matrix(p: Array) -> Array:
    """L(p) (4, 4) with p ⊗ q = L(p) q (Hamilton, scalar first) for one quaternion p."""
    p0, p1, p2, p3 = p.tolist()
    return np.array([[p0, -p1, -p2, -p3], [p1, p0, -p3, p2], [p2, p3, p0, -p1],
                     [p3, -p2, p1, p0]])


def _qmul(p: Array, q: Array) -> Array:
    """p ⊗ q (Hamilton), batched (broadcast), written out per component."""
    p0, p1, p2, p3 = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    q0, q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(np.broadcast_shapes(p.shape, q.shape))
    out[..., 0] = p0*q0 - p1*q1 - p2*q2 - p3*q3
    out[..., 1] = p0*q1 + p1*q0 + p2*q3 - p3*q2
    out[..., 2] = p0*q2 - p1*q3 + p2*q0 + p3*q1
    out[..., 3] = p0*q3 + p1*q2 - p2*q1 + p3*q0
    return out


def _qexp(phi: Array) -> Array:
    """Unit quaternions (..., 4) of rotation vectors φ (..., 3): [cos(θ/2), sin(θ/2) φ/θ],
    sin(θ/2)/θ by its series ½ − θ²/48 below θ = 1e-6 (as :func:`sinsd.quat.from_rotvec`)."""
    th2 = _sq_norm(phi)
    th = np.sqrt(th2)
    small = th < 1e-6
    k = np.where(small, 0.5 - th2 / 48.0, np.sin(0.5 * th) / np.where(small, 1.0, th))
    out = np.empty((*phi.shape[:-1], 4))
    out[..., 0] = np.cos(0.5 * th)
    out[..., 1:] = k[..., None] * phi
    return out


def _qexp1(phi: Array) -> Array:
    """:func:`_qexp` of one rotation vector (3,), on floats."""
    x, y, z = phi.tolist()
    th = math.sqrt(x * x + y * y + z * z)
    k = 0.5 - th * th / 48.0 if th < 1e-6 else math.sin(0.5 * th) / th
    return np.array([math.cos(0.5 * th), k * x, k * y, k * z])


def _rotvec(q: Array) -> Array:
    """Rotation vector (..., 3) of unit quaternions (..., 4), shortest rotation: 2 atan2(s, |q₀|)
    q_v/s · sign(q₀) with s = |q_v| (2 q_v below s = 1e-12), as :func:`sinsd.quat.to_rotvec`."""
    q0 = q[..., 0]
    v = q[..., 1:]
    s = np.sqrt(_sq_norm(v))
    big = s > 1e-12
    if big.all():
        k = 2.0 * np.arctan2(s, np.abs(q0)) / s
    else:
        k = np.where(big, 2.0 * np.arctan2(s, np.abs(q0)) / np.where(big, s, 1.0), 2.0)
    return (np.where(q0 < 0, -k, k))[..., None] * v


def _jacobian_coefficients(phi: Array) -> tuple[Array, Array]:
    """(β, γ) of J_l(φ) = I + β [φ×] + γ [φ×]²: β = (1 − cos θ)/θ², γ = (θ − sin θ)/θ³
    (series below θ² = 1e-10), over φ's leading axes."""
    th2 = _sq_norm(phi)
    small = th2 < 1e-10
    th = np.sqrt(th2)
    ths = np.where(small, 1.0, th)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / np.where(small, 1.0, th2))
    c = np.where(small, 1.0 / 6.0 - th2 / 120.0, (ths - np.sin(ths)) / (ths ** 3))
    return b, c


def _jacobian_inv_coefficient(phi: Array) -> Array:
    """c of J_l(φ)⁻¹ = I − ½ [φ×] + c [φ×]², c = 1/θ² − cot(θ/2)/(2θ) (series below θ² = 1e-8),
    over φ's leading axes."""
    th2 = _sq_norm(phi)
    small = th2 < 1e-8
    ths = np.where(small, 1.0, np.sqrt(th2))
    return np.where(small, 1.0 / 12.0 + th2 / 720.0,
                    1.0 / (ths * ths) - np.cos(0.5 * ths) / (2.0 * ths * np.sin(0.5 * ths)))
