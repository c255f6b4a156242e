"""The EKF's single-state kernels for the nav model: one propagation of the mean shared by the
transition Jacobian and the noise factor, on 3-vectors and 3 × 3 blocks.

:func:`propagate_jacobian_noise` computes what :meth:`NavModel.propagate_jacobian` and
:meth:`NavModel.process_noise_factor` compute for one state (same equations, docstrings of
:mod:`sinsd.models.nav`), without propagating twice and without the batched code's
per-operation overhead on a batch of one (compiled, :mod:`sinsd.models.kernels`, with a numpy
fallback); :func:`second_order_moments` is :meth:`NavModel.second_order_moments` summed over
the bilinear tensor's nonzero entries (numpy fallback: the tensor contracted as one matrix).
The results agree with the batched reference to rounding
(``tests/filters/test_ekf_nav_kernels.py``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from sinsd.models import kernels as _k
from sinsd.models.nav import (
    _BCH2,
    DBG,
    DP,
    DSG,
    DTH,
    DV,
    GRAVITY_H_MAX_M,
    GRAVITY_H_MIN_M,
    N_PARAM,
    N_TANGENT,
    NavModel,
    _require_epoch,
    increment_noise_factor,
)

Array = NDArray[np.float64]

_I3 = np.eye(3)
_IDX_E = np.arange(9, 21)
# The bilinear map b_i = M[i, j, k] a_j c_k as a (9, 81) matrix on vec(a cᵀ), and its nonzero
# entries.
_M81 = _BCH2.reshape(9, 81)
_NZ_IDX = np.argwhere(_BCH2 != 0.0).astype(np.int64)
_NZ_VAL = _BCH2[_BCH2 != 0.0].copy()


def _skew(v: Array) -> Array:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _dcm(q0: float, q1: float, q2: float, q3: float) -> Array:
    """C(q) (3, 3) from the quaternion's components (as :func:`sinsd.quat.dcm`)."""
    return np.array([
        [q0*q0 + q1*q1 - q2*q2 - q3*q3, 2*(q1*q2 - q0*q3), 2*(q1*q3 + q0*q2)],
        [2*(q1*q2 + q0*q3), q0*q0 - q1*q1 + q2*q2 - q3*q3, 2*(q2*q3 - q0*q1)],
        [2*(q1*q3 - q0*q2), 2*(q2*q3 + q0*q1), q0*q0 - q1*q1 - q2*q2 + q3*q3]])


def _qmul(p: tuple[float, ...], q: tuple[float, ...]) -> tuple[float, float, float, float]:
    p0, p1, p2, p3 = p
    q0, q1, q2, q3 = q
    return (p0*q0 - p1*q1 - p2*q2 - p3*q3, p0*q1 + p1*q0 + p2*q3 - p3*q2,
            p0*q2 - p1*q3 + p2*q0 + p3*q1, p0*q3 + p1*q2 - p2*q1 + p3*q0)


def _qexp(phi: Array) -> tuple[float, float, float, float]:
    """Quaternion of the rotation vector φ: [cos(θ/2), sin(θ/2) φ/θ] (series below θ = 1e-6)."""
    x, y, z = phi.tolist()
    th = math.sqrt(x * x + y * y + z * z)
    k = 0.5 - th * th / 48.0 if th < 1e-6 else math.sin(0.5 * th) / th
    return (math.cos(0.5 * th), k * x, k * y, k * z)


def _exp_jr(phi: Array) -> tuple[Array, Array]:
    """(Exp(φ), J_r(φ)) (3 × 3 each): I + α K + β K², I − β K + γ K² with K = [φ×],
    α = sin θ/θ, β = (1 − cos θ)/θ², γ = (θ − sin θ)/θ³ (series for small θ)."""
    th2 = float(phi @ phi)
    th = math.sqrt(th2)
    if th2 < 1e-12:
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    if th2 < 1e-10:
        rb, rc = 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0
    else:
        rb, rc = (1.0 - math.cos(th)) / th2, (th - math.sin(th)) / (th * th2)
    K = _skew(phi)
    K2 = K @ K
    return _I3 + a * K + b * K2, _I3 - rb * K + rc * K2


def propagate_jacobian_noise(m: NavModel, x: Array, dt: float, u: object
                             ) -> tuple[Array, Array, Array]:
    """(x(t + T) (22,), F (21, 21), G (21, 21)) for one state x (22,) over the epoch ``u``:
    the model's propagation, its tangent transition F (:meth:`NavModel.propagate_jacobian`)
    and its noise factor G, Q_d = G Gᵀ (:meth:`NavModel.process_noise_factor`)."""
    x = np.ascontiguousarray(x, dtype=float)
    epoch = _require_epoch(u, dt)
    inc = m.increments(epoch, x)
    c = m._epoch_constants(inc)
    if not _k.FAST:
        return _propagate_jacobian_noise_numpy(m, x, epoch, inc, c)
    L = increment_noise_factor(epoch, inc)
    return _k.transition_noise(x, c["lin"], c["Jg"], c["Ja"], c["inc"], c["q_dR"], c["q_e"],
                               m._w_ie, float(inc.dt), m._gm_mean, c["phi"], m._grav,
                               inc.dR, inc.J_R_g, c["Jp_e"], c["Jv_e"], L,
                               m.markov_noise_sd(inc.dt), m._c1)


def _propagate_jacobian_noise_numpy(m: NavModel, x: Array, epoch: object, inc: object,
                                    c: dict) -> tuple[Array, Array, Array]:
    """:func:`propagate_jacobian_noise` on numpy arrays (the fallback of
    :mod:`sinsd.models.kernels`)."""
    T = inc.dt
    dg, da = m._corrections(inc, x)
    cg = dg @ c["Jg"]
    ca = da @ c["Ja"]
    phi_g = cg[0:3]
    dv = inc.dv + cg[3:6] + ca[0:3]
    dp = inc.dp + cg[6:9] + ca[3:6]
    xl = x.tolist()
    q_i = xl[6:10]
    R_i = _dcm(*q_i)
    h = m.params.h0_m - xl[2]
    gam = m.gravity_scalar(xl[2])
    g = np.array([0.0, 0.0, gam])
    Rd = R_i @ np.stack([dv, dp, inc.dm, inc.dn], axis=-1)  # (3, 4)
    Rdv, Rdp, Rm, Rn = Rd[:, 0], Rd[:, 1], Rd[:, 2], Rd[:, 3]
    v_i = x[3:6]
    Wt = c["Wt"]  # ω_ie × a = a [ω_ie×]ᵀ
    out = np.empty(N_PARAM)
    out[3:6] = v_i + Rdv + g * T - (Rm + 2.0 * (v_i * T + Rdp + 0.5 * g * T * T)) @ Wt
    out[0:3] = (x[0:3] + v_i * T + 0.5 * g * T * T + Rdp
                - (Rn + (v_i + (Rdv + g * T) / 3.0) * (T * T)) @ Wt)
    qj = _qmul(tuple(c["q_e"].tolist()), _qmul(q_i, _qmul(tuple(c["q_dR"].tolist()),
                                                            _qexp(phi_g))))
    n = math.sqrt(qj[0] * qj[0] + qj[1] * qj[1] + qj[2] * qj[2] + qj[3] * qj[3])
    qj = (qj[0] / n, qj[1] / n, qj[2] / n, qj[3] / n)
    out[6:10] = qj
    phi = c["phi"]
    out[10:22] = m._gm_mean + phi * (x[10:22] - m._gm_mean)
    R_jt = _dcm(*qj).T

    # F_NED (NavModel._transition), then rotated into the left-invariant tangent.
    W = Wt.T
    dgam = m._c1 if GRAVITY_H_MIN_M < h < GRAVITY_H_MAX_M else 0.0
    WR = W @ R_i
    F = np.zeros((N_TANGENT, N_TANGENT))
    F[DP, DP] = _I3
    F[2, 2] += 0.5 * T * T * dgam
    F[DP, DV] = T * _I3 - W * T * T
    Sdp, Sdv = _skew(dp), _skew(dv)
    F[DP, DTH] = -R_i @ Sdp + WR @ (_skew(inc.dn) + Sdv * (T * T / 3.0))
    F[DV, DV] = _I3 - 2.0 * W * T
    F[5, 2] = T * dgam
    F[DV, DTH] = -R_i @ Sdv + WR @ _skew(inc.dm) + 2.0 * WR @ Sdp
    E, Jr = _exp_jr(phi_g)
    F[DTH, DTH] = (inc.dR @ E).T
    JrJ = Jr @ inc.J_R_g
    # Sensor-error columns (s_a, s_g, b_a, b_g): R_i J^p − (T²/3) W R_i J^v, R_i J^v − 2 W R_i J^p.
    Jp, Jv = c["Jp_e"], c["Jv_e"]
    RJp, RJv = R_i @ Jp, R_i @ Jv
    F[DP, 9:] = RJp - (T * T / 3.0) * (W @ RJv)
    F[DV, 9:] = RJv - 2.0 * (W @ RJp)
    F[DTH, DBG] = JrJ[:, 0:3]
    F[DTH, DSG] = JrJ[:, 3:6]
    F[_IDX_E, _IDX_E] = phi
    for b in (DP, DV):
        F[b, :] = R_jt @ F[b, :]
    for b in (DP, DV):
        F[:, b] = F[:, b] @ R_i

    # G (NavModel.process_noise_factor): the increments' noise in the tangent at x⁺.
    A = R_jt @ R_i
    L = increment_noise_factor(epoch, inc)
    G = np.zeros((N_TANGENT, N_TANGENT))
    G[DTH, :9] = L[0:3]
    G[DV, :9] = A @ L[3:6]
    G[DP, :9] = A @ L[6:9]
    G[_IDX_E, _IDX_E] = m.markov_noise_sd(inc.dt)
    return out, F, G


def second_order_moments(F: Array, P: Array) -> tuple[Array, Array]:
    """:meth:`NavModel.second_order_moments` for one F (21, 21) and P (21, 21), summing over
    the 30 nonzero entries of the bilinear tensor M only
    (:func:`sinsd.models.kernels.bch2_moments`)."""
    A = F[:9, :9] @ P[:9]
    Fe = F[:9, 9:]
    Saa = A[:, :9] @ F[:9, :9].T
    Sac = A[:, 9:] @ Fe.T
    Scc = Fe @ P[9:, 9:] @ Fe.T
    if not _k.FAST:
        mu = np.zeros(N_TANGENT)
        mu[:9] = _M81 @ Sac.reshape(81)
        X = np.kron(Saa, Scc)
        X += (Sac[:, None, None, :] * Sac.T[None, :, :, None]).reshape(81, 81)
        Q = _M81 @ X @ _M81.T
    else:
        m9, Q = _k.bch2_moments(_NZ_IDX, _NZ_VAL, Saa, Sac, Scc)
        mu = np.zeros(N_TANGENT)
        mu[:9] = m9
    Q2 = np.zeros((N_TANGENT, N_TANGENT))
    Q2[:9, :9] = 0.5 * (Q + Q.T)
    return mu, Q2


def retract(m: NavModel, x: Array, dx: Array) -> Array:
    """x ⊕ ξ for one state (22,) and tangent vector (21,) (:meth:`NavModel.retract`), with the
    quaternion normalised."""
    if not _k.FAST:
        return _retract_numpy(x, dx)
    out = _k.retract(np.ascontiguousarray(x, dtype=float).reshape(1, N_PARAM),
                     np.ascontiguousarray(dx, dtype=float).reshape(1, N_TANGENT))[0]
    q = out[6:10]
    out[6:10] = q / math.sqrt(float(q @ q))
    return out


def _retract_numpy(x: Array, dx: Array) -> Array:
    """:func:`retract` on numpy arrays (the fallback of :mod:`sinsd.models.kernels`)."""
    phi = dx[6:9]
    q = x[6:10].tolist()
    R = _dcm(*q)
    th2 = float(phi @ phi)
    # J_l(φ) = J_r(−φ) = I + β K + γ K²
    th = math.sqrt(th2)
    if th2 < 1e-10:
        rb, rc = 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0
    else:
        rb, rc = (1.0 - math.cos(th)) / th2, (th - math.sin(th)) / (th * th2)
    K = _skew(phi)
    RJ = R @ (_I3 + rb * K + rc * (K @ K))
    out = np.empty(N_PARAM)
    out[0:3] = x[0:3] + RJ @ dx[0:3]
    out[3:6] = x[3:6] + RJ @ dx[3:6]
    qn = _qmul(q, _qexp(phi))
    n = math.sqrt(qn[0] * qn[0] + qn[1] * qn[1] + qn[2] * qn[2] + qn[3] * qn[3])
    out[6:10] = (qn[0] / n, qn[1] / n, qn[2] / n, qn[3] / n)
    out[10:22] = x[10:22] + dx[9:21]
    return out
