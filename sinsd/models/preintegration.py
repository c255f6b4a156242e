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

from sinsd.models import kernels as _k

Array = NDArray[np.float64]

SAMPLE_KINDS = ("point", "mean")


def skew(v: Array) -> Array:
    """[v×] for ``(..., 3)`` → ``(..., 3, 3)``."""
    v = np.asarray(v, dtype=float)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -z, y
    out[..., 1, 0], out[..., 1, 2] = z, -x
    out[..., 2, 0], out[..., 2, 1] = -y, x
    return out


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


def _right_jacobian_coefficients(phi: Array, th2: Array | None = None
                                  ) -> tuple[Array, Array]:
    """(a, b) of J_r(φ) = I − a [φ×] + b [φ×]²: a = (1 − cos θ)/θ², b = (θ − sin θ)/θ³, by
    their series below θ² = 1e-10; θ = |φ|, batched over φ's leading axes (``th2``: θ²
    if already at hand)."""
    th2 = np.sum(phi * phi, axis=-1) if th2 is None else th2
    small = th2 < 1e-10
    if not small.any():  # the closed forms everywhere (the series' branch unused)
        th = np.sqrt(th2)
        return (1.0 - np.cos(th)) / th2, (th - np.sin(th)) / (th ** 3)
    th = np.sqrt(th2)
    ths = np.where(small, 1.0, th)
    a = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / np.where(small, 1.0, th2))
    b = np.where(small, 1.0 / 6.0 - th2 / 120.0, (ths - np.sin(ths)) / (ths ** 3))
    return a, b


def so3_right_jacobian(phi: Array) -> Array:
    """J_r(φ) = I − (1 − cos θ)/θ² [φ×] + (θ − sin θ)/θ³ [φ×]², batched ``(..., 3)``:
    Exp(φ + δ) ≈ Exp(φ) Exp(J_r(φ) δ)."""
    phi = np.asarray(phi, dtype=float)
    a, b = _right_jacobian_coefficients(phi)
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
    dq: Array  # (4,) ΔR as a unit quaternion, scalar first (q₀ ≥ 0)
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
        return Increments(0.0, np.eye(3), np.array([1.0, 0.0, 0.0, 0.0]), z3, z3, z3, z3,
                          z36, z36, z36, z36, z36, np.zeros((9, 9)), lin_g, lin_a, 0)
    tt = np.empty(K + 1)
    tt[0], tt[1:] = t0, t
    dt = tt[1:] - tt[:-1]
    if np.any(dt < 0) or not np.all(np.isfinite(dt)):
        raise ValueError("sample times must be finite and non-decreasing from t0")
    gpsd = np.ascontiguousarray(np.broadcast_to(np.asarray(gyro_psd, float), (3,)))
    apsd = np.ascontiguousarray(np.broadcast_to(np.asarray(accel_psd, float), (3,)))
    k6 = 1.0 / (1.0 + np.concatenate([lin_g[3:], lin_a[3:]]))
    b6 = np.concatenate([lin_g[:3], lin_a[:3]])
    if gyro0 is not None and accel0 is not None:
        start0 = (np.concatenate([np.asarray(gyro0, float), np.asarray(accel0, float)])
                  - b6) * k6
    else:  # the first sample held over the first interval
        start0 = (np.concatenate([gyro[0], accel[0]]) - b6) * k6
    if not _k.FAST:
        return _preintegrate_numpy(tt, gyro, accel, gyro0, accel0, lin_g, lin_a, gpsd, apsd,
                                   kind)
    dR, dq, dv, dp, dm, dn, J, cov = _k.preintegrate(
        tt, np.ascontiguousarray(gyro), np.ascontiguousarray(accel), start0, lin_g, lin_a,
        gpsd, apsd, kind == "point")
    return Increments(float(tt[-1] - t0), dR, dq, dv, dp, dm, dn, J[0], J[1], J[2], J[3], J[4],
                      cov, lin_g, lin_a, K)


def _preintegrate_numpy(tt: Array, gyro: Array, accel: Array, gyro0: Array | None,
                        accel0: Array | None, lin_g: Array, lin_a: Array, gpsd: Array,
                        apsd: Array, kind: str) -> Increments:
    """:func:`preintegrate` on numpy arrays (the fallback of :mod:`sinsd.models.kernels`):
    the same equations, vectorised along the samples."""
    K = gyro.shape[0]
    t0 = float(tt[0])
    dt = tt[1:] - tt[:-1]
    # Vectors per sample are kept component-first, (3, K) (gyro and accelerometer stacked,
    # (6, K)): every elementwise pass runs along the K samples.
    k6 = 1.0 / (1.0 + np.concatenate([lin_g[3:], lin_a[3:]]))
    kg, ka = k6[:3], k6[3:]
    b6 = np.concatenate([lin_g[:3], lin_a[:3]])
    k6c, b6c = k6[:, None], b6[:, None]
    raw = np.empty((6, K))
    raw[:3], raw[3:] = gyro.T, accel.T
    hat = (raw - b6c) * k6c  # (ω̂, â) per sample
    w_hat, a_hat = hat[:3], hat[3:]
    # D, E per sample: δω̂ = −[diag(kg), diag(ω̂ kg)] δg; stored as the two diagonals (3, K).
    if kind == "point":
        start = np.empty((6, K))
        if gyro0 is not None and accel0 is not None:
            start[:3, 0], start[3:, 0] = gyro0, accel0
            start[:, 0] = (start[:, 0] - b6) * k6
        else:
            start[:, 0] = hat[:, 0]
        start[:, 1:] = hat[:, :-1]
        bar = 0.5 * (start + hat)
        w_start, a_start = start[:3], start[3:]
    else:
        bar = hat
    w_bar, a_bar = bar[:3], bar[3:]
    es = bar * k6c  # ∂ω̄/∂s_g = −diag(ω̄/(1 + s̄_g)) (linear in the samples, so it averages)
    d_s, e_s = es[:3], es[3:]

    theta = w_bar * dt
    if kind == "point":  # coning: the rotation of a rate varying linearly over the interval
        theta = theta + _cross_c(w_start, w_hat) * (dt * dt / 12.0)
    # Matrices per interval are kept "column-first", X[j, i, k] = (M_k)_ij, (3, 3, K): the
    # products below are then sums of rows (K,) and one matrix product per column j.
    th2 = theta[0] * theta[0] + theta[1] * theta[1] + theta[2] * theta[2]
    Jt = _right_jacobian_t(theta, th2)  # J_r(θ_k)
    qt = np.empty((4, K + 1))
    qt[:, 0] = (1.0, 0.0, 0.0, 0.0)
    _prefix_quat(_quat_exp(theta, th2), out=qt[:, 1:])
    Rt = _quat_dcm(qt)  # R_k, k = 0..K, (3, 3, K + 1)
    dq = qt[:, -1] if qt[0, -1] >= 0.0 else -qt[:, -1]
    Rkt = Rt[:, :, :-1]
    RK = Rt[:, :, -1].T
    dt2 = dt * dt
    wxa = _cross_c(w_bar, a_bar)
    c = a_bar * dt + 0.5 * dt2 * wxa + (dt2 * dt / 6.0) * _cross_c(w_bar, wxa)  # (3, K)
    if kind == "point":  # sculling: rate and force varying linearly over the interval
        c = c + (dt2 / 12.0) * (_cross_c(w_bar, a_hat - a_start)
                                - _cross_c(w_hat - w_start, a_bar))
    Rc = _matvec_c(Rkt, c)
    # Position within the interval: ∫∫ of the same expansion, ½ ā dt² + ⅙ dt³ ω̄ × ā
    # (− dt² Δa/12 for samples varying linearly).
    s_in = 0.5 * dt2 * a_bar + (dt2 * dt / 6.0) * wxa
    if kind == "point":
        s_in = s_in - (dt2 / 12.0) * (a_hat - a_start)
    Rs = _matvec_c(Rkt, s_in)
    V = np.zeros((3, K + 1))  # V_k, k = 0..K
    np.cumsum(Rc, axis=1, out=V[:, 1:])
    dpos = V[:, :-1] * dt + Rs
    P = np.zeros((3, K + 1))
    np.cumsum(dpos, axis=1, out=P[:, 1:])
    tau = tt - t0  # τ_k, k = 0..K
    T = float(tau[-1])
    dv, dp = V[:, -1].copy(), P[:, -1].copy()
    mid = tau[:-1] + 0.5 * dt
    dm = Rc @ mid
    dn = Rc @ ((T - mid) * mid)

    # Maps of the interval noises to the end (module docstring): B_k = [[Bθg, 0], [Bvg, Bva],
    # [Bpg, Bpa]], column-first. Γ_k = R_{k+1} J_r: Γ[l, i] = Σ_j R_{k+1}[j, i] J[l, j].
    Gt = np.einsum("jik,ljk->lik", Rt[:, :, 1:], Jt)
    # The stacked rows (θg, vg, pg, va, va[ā×], va[ω̄×]) of the maps, (3, 18, K); the first
    # nine are B_g = [Bθg, Bvg, Bpg].
    M = np.empty((3, 18, K))
    np.matmul(RK.T, Gt, out=M[:, 0:3])  # R_Kᵀ Γ_k
    _skew_times(V[:, 1:] - dv[:, None], Gt, out=M[:, 3:6])  # −[(Δv − V_{k+1})×] Γ_k
    lever = dp[:, None] - P[:, 1:] - V[:, 1:] * (T - tau[1:])
    _skew_times(-lever, Gt, out=M[:, 6:9])
    wpa = T - tau[1:] + 0.5 * dt  # B_pa = wpa_k R_k
    B_va = Rkt
    # Σ_k B_k diag(N dt_k) B_kᵀ: per column j one product of (rows, K) by (K, rows).
    Bg = M[:, 0:9]
    cov = np.matmul(Bg * (gpsd[:, None] * dt)[:, None, :], Bg.transpose(0, 2, 1)).sum(axis=0)
    if np.all(apsd == apsd[0]):
        # B_a N B_aᵀ = n dt [[R Rᵀ, wpa R Rᵀ], [wpa R Rᵀ, wpa² R Rᵀ]] with R Rᵀ = I.
        ndt = apsd[0] * dt
        s0, s1, s2 = float(np.sum(ndt)), float(ndt @ wpa), float(ndt @ (wpa * wpa))
        i3 = np.arange(3)
        cov[3 + i3, 3 + i3] += s0
        cov[3 + i3, 6 + i3] += s1
        cov[6 + i3, 3 + i3] += s1
        cov[6 + i3, 6 + i3] += s2
    else:
        Ba = np.concatenate([B_va, wpa * B_va], axis=1)  # (3, 6, K), the rows (v, p)
        cov[3:, 3:] += np.matmul(Ba * (apsd[:, None] * dt)[:, None, :],
                                 Ba.transpose(0, 2, 1)).sum(axis=0)
    cov = 0.5 * (cov + cov.T)

    # Jacobians: w_g,k = −D_k dt_k δg, w_a,k = −E_k dt_k δa, and the sculling term
    # ½ dt² ω̄ × ā of c_k: ∂c/∂g = ½ dt² [ā×] D, ∂c/∂a = −½ dt² [ω̄×] E (besides −dt E).
    # D = [diag(kg), diag(d_s)] and E = [diag(ka), diag(e_s)], so M D = [M kg, M d_s] scales
    # M's columns and Σ_k M_k D_k needs no products of matrices; M [ā×] = (rows of M) × ā.
    # Σ_k M_k diag(d_k) for every (M, d) pair below in one product: rows of the stacked M
    # (θg, vg, pg, va, va[ā×], va[ω̄×]) against the columns d (3, 14, K): D dt, ½ dt² D,
    # wpa ½ dt² D, E dt, wpa E dt, ½ dt² E, wpa ½ dt² E, each as its two diagonals.
    M[:, 9:12] = B_va
    _rows_cross(B_va, a_bar, out=M[:, 12:15])
    _rows_cross(B_va, w_bar, out=M[:, 15:18])
    h2 = 0.5 * dt2
    d = np.empty((3, 14, K))
    dsT, esT = d_s, e_s  # (3, K)
    d[:, 0] = kg[:, None] * dt
    d[:, 1] = dsT * dt
    d[:, 2] = kg[:, None] * h2
    d[:, 3] = dsT * h2
    d[:, 4:6] = d[:, 2:4] * wpa
    d[:, 6] = ka[:, None] * dt
    d[:, 7] = esT * dt
    d[:, 8:10] = d[:, 6:8] * wpa
    d[:, 10] = ka[:, None] * h2
    d[:, 11] = esT * h2
    d[:, 12:14] = d[:, 10:12] * wpa
    S = np.matmul(M, d.transpose(0, 2, 1))  # (3, 18, 14): [j, row, col]

    def blk(rows: slice, c1: int) -> Array:  # Σ_k M_k [diag(d_c1), diag(d_c1+1)] (3, 6)
        return np.concatenate([S[:, rows, c1].T, S[:, rows, c1 + 1].T], axis=1)

    th, vg, pg, va, vA, vW = (slice(3 * i, 3 * i + 3) for i in range(6))
    J_R_g = -blk(th, 0)
    J_v_g = -blk(vg, 0) + blk(vA, 2)
    J_p_g = -blk(pg, 0) + blk(vA, 4)
    J_v_a = -blk(va, 6) - blk(vW, 10)
    J_p_a = -blk(va, 8) - blk(vW, 12)
    return Increments(T, RK, dq, dv, dp, dm, dn, J_R_g, J_v_g, J_v_a, J_p_g, J_p_a, cov, lin_g,
                      lin_a, K)


def cross(a: Array, b: Array) -> Array:
    """a × b along the last axis (broadcast), written out per component."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def _cross_c(a: Array, b: Array) -> Array:
    """a_k × b_k for component-first vectors a, b (3, K)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


def _matvec_c(M: Array, v: Array) -> Array:
    """M_k v_k for M column-first (3, 3, K) and v component-first (3, K): (3, K)."""
    return M[0] * v[0] + M[1] * v[1] + M[2] * v[2]


def _skew_times(v: Array, M: Array, out: Array | None = None) -> Array:
    """[v_k×] M_k for v component-first (3, K) and M column-first (3, 3, K): each column
    crossed with v (into ``out`` if given)."""
    v0, v1, v2 = v[0], v[1], v[2]
    m0, m1, m2 = M[:, 0], M[:, 1], M[:, 2]  # (3 columns, K)
    out = np.empty_like(M) if out is None else out
    out[:, 0] = v1 * m2 - v2 * m1
    out[:, 1] = v2 * m0 - v0 * m2
    out[:, 2] = v0 * m1 - v1 * m0
    return out


def _rows_cross(M: Array, a: Array, out: Array | None = None) -> Array:
    """M_k [a_k×] for M column-first (3, 3, K), a component-first (3, K): each row of M_k
    crossed with a_k (into ``out`` if given)."""
    a0, a1, a2 = a[0], a[1], a[2]
    out = np.empty_like(M) if out is None else out
    out[0] = M[1] * a2 - M[2] * a1
    out[1] = M[2] * a0 - M[0] * a2
    out[2] = M[0] * a1 - M[1] * a0
    return out


def _right_jacobian_t(phi: Array, th2: Array) -> Array:
    """J_r(φ_k) = I − a [φ×] + b [φ×]² (as :func:`so3_right_jacobian`) column-first,
    out[j, i, k] = J_r(φ_k)_ij, with [φ×]² = φφᵀ − |φ|² I written out; φ component-first
    (3, K), ``th2`` = |φ_k|² (K,)."""
    a, b = _right_jacobian_coefficients(phi, th2)
    x, y, z = phi[0], phi[1], phi[2]
    ax, ay, az = a * x, a * y, a * z
    bx, by = b * x, b * y
    diag = 1.0 - b * th2
    out = np.empty((3, 3, phi.shape[1]))
    out[0, 0] = diag + bx * x
    out[1, 1] = diag + by * y
    out[2, 2] = diag + b * z * z
    bxy, bxz, byz = bx * y, bx * z, by * z
    # (i, j) entry at out[j, i]: −a[φ×]_ij + b φ_i φ_j
    out[1, 0] = az + bxy  # (0, 1): −a(−z)
    out[2, 0] = -ay + bxz  # (0, 2): −a(y)
    out[0, 1] = -az + bxy  # (1, 0): −a(z)
    out[2, 1] = ax + byz  # (1, 2): −a(−x)
    out[0, 2] = ay + bxz  # (2, 0): −a(−y)
    out[1, 2] = -ax + byz  # (2, 1): −a(x)
    return out


def _quat_exp(theta: Array, th2: Array) -> Array:
    """Unit quaternions (4, K) of the rotation vectors θ (3, K), component-first:
    [cos(θ/2), sin(θ/2) θ̂]; ``th2`` = |θ_k|²."""
    th = np.sqrt(th2)
    small = th2 < 1e-12
    out = np.empty((4, theta.shape[1]))
    if not small.any():
        out[0] = np.cos(0.5 * th)
        out[1:] = (np.sin(0.5 * th) / th) * theta
        return out
    ths = np.where(small, 1.0, th)
    k = np.where(small, 0.5 - th2 / 48.0, np.sin(0.5 * ths) / ths)
    out[0] = np.where(small, 1.0 - th2 / 8.0, np.cos(0.5 * ths))
    out[1:] = k * theta
    return out


def _prefix_quat(q: Array, out: Array | None = None) -> Array:
    """p_k = q_0 ⊗ q_1 ⊗ … ⊗ q_k for quaternions component-first (4, K) (into ``out`` if
    given): an inclusive scan of Hamilton products on the Cayley–Dickson pair
    q = z₁ + z₂ j (z₁ = q₀ + q₁ i, z₂ = q₂ + q₃ i, complex), where
    (z₁ + z₂ j)(w₁ + w₂ j) = (z₁ w₁ − z₂ w̄₂) + (z₁ w₂ + z₂ w̄₁) j."""
    n = q.shape[1]
    z1, z2 = np.empty(n, complex), np.empty(n, complex)
    z1.real, z1.imag, z2.real, z2.imag = q
    d = 1
    while d < n:  # both products from the previous pass's values, then stored in place
        a1, a2, b1, b2 = z1[:-d], z2[:-d], z1[d:], z2[d:]
        n1 = a1 * b1 - a2 * b2.conj()
        n2 = a1 * b2 + a2 * b1.conj()
        z1[d:], z2[d:] = n1, n2
        d *= 2
    out = np.empty((4, n)) if out is None else out
    q0, q1, q2, q3 = z1.real, z1.imag, z2.real, z2.imag
    norm = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    np.divide(q0, norm, out=out[0])
    np.divide(q1, norm, out=out[1])
    np.divide(q2, norm, out=out[2])
    np.divide(q3, norm, out=out[3])
    return out


def _quat_dcm(q: Array) -> Array:
    """C(q) for unit quaternions q component-first (4, K), column-first:
    out[j, i, k] = C(q_k)_ij."""
    q0, q1, q2, q3 = q
    out = np.empty((3, 3, q.shape[1]))
    s0, s1, s2, s3 = q0*q0, q1*q1, q2*q2, q3*q3
    q12, q03, q13, q02, q23, q01 = q1*q2, q0*q3, q1*q3, q0*q2, q2*q3, q0*q1
    out[0, 0] = s0 + s1 - s2 - s3
    out[1, 0] = 2.0 * (q12 - q03)
    out[2, 0] = 2.0 * (q13 + q02)
    out[0, 1] = 2.0 * (q12 + q03)
    out[1, 1] = s0 - s1 + s2 - s3
    out[2, 1] = 2.0 * (q23 - q01)
    out[0, 2] = 2.0 * (q13 - q02)
    out[1, 2] = 2.0 * (q23 + q01)
    out[2, 2] = s0 - s1 - s2 + s3
    return out


def psd_from_sample_sd(sd: float | Array, rate_hz: float) -> Array:
    """White-noise PSD N = σ²/f_s of a sensor whose samples at ``rate_hz`` have SD σ."""
    return np.asarray(sd, float) ** 2 / float(rate_hz)


def sample_sd_from_psd(psd: float | Array, rate_hz: float) -> Array:
    """σ = √(N f_s): the per-sample SD of white noise of PSD N sampled at ``rate_hz``."""
    return np.sqrt(np.asarray(psd, float) * float(rate_hz))


__all__ = ["SAMPLE_KINDS", "Increments", "cross", "preintegrate", "psd_from_sample_sd",
           "sample_sd_from_psd", "skew", "so3_exp", "so3_log", "so3_right_jacobian"]
