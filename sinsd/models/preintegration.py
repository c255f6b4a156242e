"""On-manifold pre-integration of one epoch's IMU samples (Forster, Carlone, Dellaert,
Scaramuzza 2017, "On-Manifold Preintegration"), extended to per-axis scale factors.

Sensor model, per axis (docs/nav-model.md)::

    ω̃ = (1 + s_g) ω_ib + b_g + n_g          ã = (1 + s_a) f + b_a + n_a

At a linearisation point (s̄, b̄) a sample is corrected to ω̂ = (ω̃ − b̄_g)/(1 + s̄_g),
â = (ã − b̄_a)/(1 + s̄_a), and a perturbation of the gyro errors g = (b_g, s_g) (6,) changes it
by δω̂ = −D δg with D = [diag(1/(1 + s̄_g)), diag(ω̂/(1 + s̄_g))] (3 × 6); E is the same for the
accelerometer errors a = (b_a, s_a).

The epoch [t_0, t_K] is cut at the sample times into K intervals. Over interval k (length
dt_k) the rate and specific force are the mean of its two end samples, with the coning term
(ω_{k−1} × ω_k) dt_k²/12 added to the rotation (``kind="point"``, for sensors that sample
instantaneously, e.g. the ADIS16354) or the sample that ends it
(``kind="mean"``, for samples that are averages over the preceding interval, e.g. PX4's
``sensor_combined``). With R_k the rotation from the body at t_k to the body at t_0
(R_0 = I, R_{k+1} = R_k Exp(ω̄_k dt_k)) and the velocity increment of the interval in its own
body frame, to third order in the rotation within it,
c_k = ā_k dt_k + ½ dt_k² ω̄_k × ā_k + ⅙ dt_k³ ω̄_k × (ω̄_k × ā_k) (plus, for ``kind="point"``,
the sculling term (dt_k²/12)(ω̄_k × Δa_k − Δω_k × ā_k) of samples varying linearly over the
interval)::

    ΔR = R_K,   Δv = Σ R_k c_k,   Δp = Σ (V_k dt_k + R_k s_k),   V_k = Σ_{l<k} R_l c_l

with s_k = ½ ā_k dt_k² + ⅙ dt_k³ ω̄_k × ā_k (− dt_k² Δa_k/12 for ``point``) the interval's own
displacement
    Δm = Σ (τ_k + dt_k/2) R_k c_k            (first moment, τ_k = t_k − t_0)
    Δn = Σ (T − τ_k − dt_k/2)(τ_k + dt_k/2) R_k c_k     (second moment)

all in the body frame at t_0. First-order perturbations (δθ right-multiplied on ΔR, δv, δp
additive) of the gyro noise w_g,k = n_g dt_k and the accelerometer's w_a,k = n_a dt_k at
interval k reach the end of the epoch through (Γ_k = R_{k+1} J_r(ω̄_k dt_k))::

    δθ = Σ R_Kᵀ Γ_k w_g,k
    δv = Σ −[(Δv − V_{k+1})×] Γ_k w_g,k + R_k w_a,k
    δp = Σ −[(Δp − P_{k+1} − V_{k+1}(T − τ_{k+1}))×] Γ_k w_g,k + (T − τ_{k+1} + dt_k/2) R_k w_a,k

with P_k the position increment up to t_k and T = t_K − t_0. The same maps give the
Jacobians of (ΔR, Δv, Δp) with respect to the sensor errors (w_g,k = −D̄_k dt_k δg,
w_a,k = −Ē_k dt_k δa, plus the sculling term's own dependence) and the increments' noise
covariance Σ = Σ_k B_k diag(N_g dt_k I₃, N_a dt_k I₃) B_kᵀ, where N_g, N_a are the white-noise
power spectral densities ((rad/s)²/Hz, (m/s²)²/Hz). Because the noise enters as a density,
the same sensor sampled at 819.2 SPS or at 50 Hz gives the same covariance for the same epoch.

A point whose sensor errors differ from the linearisation point by (δg, δa) uses, to first
order and without integrating the samples again::

    ΔR Exp(J^R_g δg),   Δv + J^v_g δg + J^v_a δa,   Δp + J^p_g δg + J^p_a δa
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

SAMPLE_KINDS = ("point", "mean")


def skew(v: Array) -> Array:
    """[v×] for ``(..., 3)`` → ``(..., 3, 3)``."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = np.zeros_like(x)
    return np.stack([np.stack([o, -z, y], -1), np.stack([z, o, -x], -1),
                     np.stack([-y, x, o], -1)], -2)


def so3_exp(phi: Array) -> Array:
    """Exp(φ) = I + sin θ/θ [φ×] + (1 − cos θ)/θ² [φ×]² (Rodrigues), batched ``(..., 3)``."""
    phi = np.asarray(phi, dtype=float)
    th2 = np.sum(phi * phi, axis=-1)
    th = np.sqrt(th2)
    small = th2 < 1e-12
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / np.where(small, 1.0, th2))
    K = skew(phi)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def so3_right_jacobian(phi: Array) -> Array:
    """J_r(φ) = I − (1 − cos θ)/θ² [φ×] + (θ − sin θ)/θ³ [φ×]², batched ``(..., 3)``:
    Exp(φ + δ) ≈ Exp(φ) Exp(J_r(φ) δ)."""
    phi = np.asarray(phi, dtype=float)
    th2 = np.sum(phi * phi, axis=-1)
    th = np.sqrt(th2)
    small = th2 < 1e-10
    ths = np.where(small, 1.0, th)
    a = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / np.where(small, 1.0, th2))
    b = np.where(small, 1.0 / 6.0 - th2 / 120.0, (ths - np.sin(ths)) / (ths ** 3))
    K = skew(phi)
    return np.eye(3) - a[..., None, None] * K + b[..., None, None] * (K @ K)


def so3_log(R: Array) -> Array:
    """Log(R) as a rotation vector, batched ``(..., 3, 3)`` → ``(..., 3)`` (θ < π)."""
    R = np.asarray(R, dtype=float)
    tr = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) * 0.5, -1.0, 1.0)
    th = np.arccos(tr)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                  R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.sin(th)
    small = th < 1e-6
    k = np.where(small, 0.5 + th * th / 12.0, th / (2.0 * np.where(small, 1.0, s)))
    return k[..., None] * w


@dataclass(frozen=True, slots=True)
class Increments:
    """The pre-integrated epoch at a linearisation point (all in the body frame at t_0).

    ``J_*_g`` are Jacobians with respect to the gyro errors (b_g, s_g) (3 × 6), ``J_*_a``
    with respect to the accelerometer errors (b_a, s_a); ``cov`` is the 9 × 9 covariance of
    (δθ, δv, δp).
    """

    dt: float  # T = t_K − t_0, s
    dR: Array  # (3, 3)
    dv: Array  # (3,) m/s
    dp: Array  # (3,) m
    dm: Array  # (3,) m·s, first moment ∫(t − t_0) ΔR(t) â dt
    dn: Array  # (3,) m·s², second moment ∫(t_K − t)(t − t_0) ΔR(t) â dt
    J_R_g: Array  # (3, 6)
    J_v_g: Array
    J_v_a: Array
    J_p_g: Array
    J_p_a: Array
    cov: Array  # (9, 9)
    lin_g: Array  # (6,) the linearisation point (b_g, s_g)
    lin_a: Array  # (6,) (b_a, s_a)
    samples: int


def preintegrate(t: Array, gyro: Array, accel: Array, *, t0: float,
                 gyro0: Array | None = None, accel0: Array | None = None,
                 b_g: Array, s_g: Array, b_a: Array, s_a: Array,
                 gyro_psd: float | Array, accel_psd: float | Array,
                 kind: str = "point") -> Increments:
    """Pre-integrate samples ``t`` (K,) s, ``gyro`` (K, 3) rad/s, ``accel`` (K, 3) m/s² over
    [t0, t[-1]] at the linearisation point (b_g, s_g, b_a, s_a) (see the module docstring).

    ``gyro0``/``accel0`` is the sample at ``t0`` (the previous epoch's last); with
    ``kind="point"`` the first interval averages it with the first sample, and without it the
    first sample is held. ``gyro_psd``/``accel_psd``: white-noise PSD, (rad/s)²/Hz and
    (m/s²)²/Hz, a scalar or per axis.
    """
    if kind not in SAMPLE_KINDS:
        raise ValueError(f"kind must be one of {', '.join(SAMPLE_KINDS)}, got {kind!r}")
    t = np.asarray(t, dtype=float)
    gyro = np.asarray(gyro, dtype=float).reshape(-1, 3)
    accel = np.asarray(accel, dtype=float).reshape(-1, 3)
    K = t.size
    lin_g = np.concatenate([np.asarray(b_g, float), np.asarray(s_g, float)])
    lin_a = np.concatenate([np.asarray(b_a, float), np.asarray(s_a, float)])
    if K == 0:
        z3, z36 = np.zeros(3), np.zeros((3, 6))
        return Increments(0.0, np.eye(3), z3, z3, z3, z3, z36, z36, z36, z36, z36,
                          np.zeros((9, 9)), lin_g, lin_a, 0)
    tt = np.concatenate([[t0], t])
    dt = np.diff(tt)
    if np.any(dt < 0) or not np.all(np.isfinite(dt)):
        raise ValueError("sample times must be finite and non-decreasing from t0")
    kg, ka = 1.0 / (1.0 + lin_g[3:]), 1.0 / (1.0 + lin_a[3:])
    w_hat = (gyro - lin_g[:3]) * kg  # (K, 3)
    a_hat = (accel - lin_a[:3]) * ka
    # D, E per sample: δω̂ = −[diag(kg), diag(ω̂ kg)] δg; stored as the two diagonals (K, 3).
    if kind == "point":
        if gyro0 is not None and accel0 is not None:
            w_prev = (np.asarray(gyro0, float) - lin_g[:3]) * kg
            a_prev = (np.asarray(accel0, float) - lin_a[:3]) * ka
        else:
            w_prev, a_prev = w_hat[0], a_hat[0]
        w_start = np.vstack([w_prev, w_hat[:-1]])
        a_start = np.vstack([a_prev, a_hat[:-1]])
        w_bar = 0.5 * (w_start + w_hat)
        a_bar = 0.5 * (a_start + a_hat)
    else:
        w_bar, a_bar = w_hat, a_hat
    d_s = w_bar * kg  # ∂ω̄/∂s_g = −diag(ω̄/(1 + s̄_g)) (linear in the samples, so it averages)
    e_s = a_bar * ka
    D = np.zeros((K, 3, 6))
    E = np.zeros((K, 3, 6))
    i3 = np.arange(3)
    D[:, i3, i3] = kg
    D[:, i3, 3 + i3] = d_s
    E[:, i3, i3] = ka
    E[:, i3, 3 + i3] = e_s

    theta = w_bar * dt[:, None]
    if kind == "point":  # coning: the rotation of a rate varying linearly over the interval
        theta = theta + np.cross(w_start, w_hat) * (dt * dt / 12.0)[:, None]
    dR_k = so3_exp(theta)  # (K, 3, 3)
    Jr = so3_right_jacobian(theta)
    Rp = np.empty((K + 1, 3, 3))  # R_k, k = 0..K
    Rp[0] = np.eye(3)
    Rp[1:] = _prefix_products(dR_k)
    Rk = Rp[:-1]
    dt2 = dt * dt
    wxa = np.cross(w_bar, a_bar)
    c = (a_bar * dt[:, None] + 0.5 * dt2[:, None] * wxa
         + (dt2 * dt / 6.0)[:, None] * np.cross(w_bar, wxa))  # (K, 3)
    if kind == "point":  # sculling: rate and force varying linearly over the interval
        c = c + (dt2 / 12.0)[:, None] * (np.cross(w_bar, a_hat - a_start)
                                         - np.cross(w_hat - w_start, a_bar))
    Rc = _matvec(Rk, c)
    # Position within the interval: ∫∫ of the same expansion, ½ ā dt² + ⅙ dt³ ω̄ × ā
    # (− dt² Δa/12 for samples varying linearly).
    s_in = 0.5 * dt2[:, None] * a_bar + (dt2 * dt / 6.0)[:, None] * wxa
    if kind == "point":
        s_in = s_in - (dt2 / 12.0)[:, None] * (a_hat - a_start)
    Rs = _matvec(Rk, s_in)
    V = np.vstack([np.zeros(3), np.cumsum(Rc, axis=0)])  # V_k, k = 0..K
    dpos = V[:-1] * dt[:, None] + Rs
    P = np.vstack([np.zeros(3), np.cumsum(dpos, axis=0)])
    tau = tt - t0  # τ_k, k = 0..K
    T = float(tau[-1])
    dv, dp = V[-1], P[-1]
    mid = tau[:-1] + 0.5 * dt
    dm = np.sum(mid[:, None] * Rc, axis=0)
    dn = np.sum(((T - mid) * mid)[:, None] * Rc, axis=0)

    # Maps of the interval noises to the end (module docstring): B_k = [[Bθg, 0], [Bvg, Bva],
    # [Bpg, Bpa]].
    Gam = Rp[1:] @ Jr  # (K, 3, 3)
    RK = Rp[-1]
    B_tg = RK.T @ Gam  # R_Kᵀ Γ_k
    B_vg = -skew(dv - V[1:]) @ Gam
    lever = dp - P[1:] - V[1:] * (T - tau[1:])[:, None]
    B_pg = -skew(lever) @ Gam
    B_va = Rk
    B_pa = (T - tau[1:] + 0.5 * dt)[:, None, None] * Rk

    gpsd = np.broadcast_to(np.asarray(gyro_psd, float), (3,))
    apsd = np.broadcast_to(np.asarray(accel_psd, float), (3,))
    Bg = np.concatenate([B_tg, B_vg, B_pg], axis=1)  # (K, 9, 3)
    Ba = np.concatenate([np.zeros((K, 3, 3)), B_va, B_pa], axis=1)
    Mg = (Bg * np.sqrt(dt[:, None] * gpsd)[:, None, :]).transpose(1, 0, 2).reshape(9, -1)
    Ma = (Ba * np.sqrt(dt[:, None] * apsd)[:, None, :]).transpose(1, 0, 2).reshape(9, -1)
    cov = Mg @ Mg.T + Ma @ Ma.T
    cov = 0.5 * (cov + cov.T)

    # Jacobians: w_g,k = −D_k dt_k δg, w_a,k = −E_k dt_k δa, and the sculling term
    # ½ dt² ω̄ × ā of c_k: ∂c/∂g = ½ dt² [ā×] D, ∂c/∂a = −½ dt² [ω̄×] E (besides −dt E).
    Dd = D * dt[:, None, None]
    Ed = E * dt[:, None, None]
    sc_g = 0.5 * dt2[:, None, None] * (skew(a_bar) @ D)
    sc_a = -0.5 * dt2[:, None, None] * (skew(w_bar) @ E)
    J_R_g = -np.sum(B_tg @ Dd, axis=0)
    J_v_g = -np.sum(B_vg @ Dd, axis=0) + np.sum(B_va @ sc_g, axis=0)
    J_p_g = -np.sum(B_pg @ Dd, axis=0) + np.sum(B_pa @ sc_g, axis=0)
    J_v_a = -np.sum(B_va @ Ed, axis=0) + np.sum(B_va @ sc_a, axis=0)
    J_p_a = -np.sum(B_pa @ Ed, axis=0) + np.sum(B_pa @ sc_a, axis=0)
    return Increments(T, RK, dv, dp, dm, dn, J_R_g, J_v_g, J_v_a, J_p_g, J_p_a, cov, lin_g, lin_a,
                      K)


def _matvec(M: Array, v: Array) -> Array:
    """M_k v_k for ``(K, 3, 3)`` and ``(K, 3)``."""
    return (M @ v[:, :, None])[:, :, 0]


def _prefix_products(M: Array) -> Array:
    """P_k = M_0 M_1 … M_k for ``(K, 3, 3)`` (an inclusive scan in log₂ K batched steps)."""
    P = M.copy()
    d = 1
    while d < P.shape[0]:
        P[d:] = P[:-d] @ P[d:]
        d *= 2
    return P


def psd_from_sample_sd(sd: float | Array, rate_hz: float) -> Array:
    """White-noise PSD N = σ²/f_s of a sensor whose samples at ``rate_hz`` have SD σ."""
    return np.asarray(sd, float) ** 2 / float(rate_hz)


def sample_sd_from_psd(psd: float | Array, rate_hz: float) -> Array:
    """σ = √(N f_s): the per-sample SD of white noise of PSD N sampled at ``rate_hz``."""
    return np.sqrt(np.asarray(psd, float) * float(rate_hz))


__all__ = ["SAMPLE_KINDS", "Increments", "preintegrate", "psd_from_sample_sd",
           "sample_sd_from_psd", "skew", "so3_exp", "so3_log", "so3_right_jacobian"]
