"""The EKF's single-state kernels for the paper model: its transition Jacobian (tangent-linear
RK4) and observation Jacobian written on Python floats.

They compute exactly what :meth:`SinsModel.propagate_jacobian` and
:meth:`SinsModel.observe_jacobian` compute for one state, with the same operations in the same
order (``tests/filters/test_ekf_kernels.py`` checks the bits), without the per-operation
overhead a batch of one pays in numpy: the EKF steps one state at a time.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sinsd.models.paper import SinsModel, _rk4_tangent
from sinsd.models.paper_span import ABAR, N_SPAN_STATE, WBAR, SpanSinsModel
from sinsd.state import N_OBS, N_STATE, A, W

Array = NDArray[np.float64]


def propagate_jacobian(m: SinsModel, x: Array, dt: float, u: object = None
                       ) -> tuple[Array, Array]:
    """(x(t + dt), F) for one state x (28,): the model's tangent-linear RK4."""
    m._no_inputs(u)
    x = np.asarray(x, dtype=float)
    a, w = x[A].tolist(), x[W].tolist()
    S = np.zeros((10, 16))
    S[:, :10] = np.eye(10)
    E = np.zeros((16, 16))
    E[10:, 10:] = np.eye(6)
    n = m.substeps(x, dt)

    def stage(zs: Array, Ss: Array) -> tuple[Array, Array]:
        E[:10] = Ss
        zl = zs.tolist()
        return np.array(m._f_components(zl, a, w)), _jacobian(m, zl, a, w) @ E

    z, S = _rk4_tangent(x[:10].copy(), S, stage, dt / n, n)
    out = x.copy()
    out[:10] = z
    out[16:] = m._gm_decay(x[16:], dt)
    F = np.zeros((N_STATE, N_STATE))
    F[:10, :16] = S
    idx = np.arange(10, 16)
    F[idx, idx] = 1.0
    idx = np.arange(16, 28)
    F[idx, idx] = m._gm_phi(dt)
    return out, F


def _jacobian(m: SinsModel, z: list, a: list, w: list) -> Array:
    """∂ż/∂(r, v, Q, a, ω) (10 × 16) of one state's stage, from floats."""
    """∂ż/∂(r, v, Q, a, ω) for one state (10 × 16), built from floats (EKF hot path)."""
    _, _, rd, _, _, _, q0, q1, q2, q3 = z
    ax, ay, az = a
    wx, wy, wz = w
    wn, wdn = float(m._w_ie[0]), float(m._w_ie[2])
    _, c1, c2 = m._g_poly
    lo, hi = m._rd_range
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
    C = _dcm_rows(q0, q1, q2, q3)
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


def observe_jacobian(m: SinsModel, x: Array) -> Array:
    """H = ∂h/∂x (6, 28) for one state x (28,)."""
    """H for one state from floats (the EKF hot path); equals the batched formula."""
    H = np.zeros((N_OBS, N_STATE))
    xl = x.tolist()
    q0, q1, q2, q3 = xl[6:10]
    ux, uy, uz = m._w_ie.tolist() if m.params.earth_rate_in_obs else (0.0, 0.0, 0.0)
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
    if m.params.earth_rate_in_obs:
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


def _dcm_rows(q0: float, q1: float, q2: float, q3: float) -> list[list[float]]:
    """C(Q) as nested lists of floats."""
    return [[q0*q0 + q1*q1 - q2*q2 - q3*q3, 2*(q1*q2 - q0*q3), 2*(q1*q3 + q0*q2)],
            [2*(q1*q2 + q0*q3), q0*q0 - q1*q1 + q2*q2 - q3*q3, 2*(q2*q3 - q0*q1)],
            [2*(q1*q3 - q0*q2), 2*(q2*q3 + q0*q1), q0*q0 - q1*q1 - q2*q2 + q3*q3]]


def span_propagate_jacobian(m: SpanSinsModel, x: Array, dt: float, u: object = None
                            ) -> tuple[Array, Array]:
    """(x(t + dt), F) for one state x (34,) of the span-mean variant: the 28-state kernel,
    then ā⁺ = a, ω̄⁺ = ω (:meth:`SpanSinsModel.propagate_jacobian`)."""
    x = np.asarray(x, dtype=float)
    x28, F28 = propagate_jacobian(m, x[:N_STATE], dt, u)
    out = np.concatenate([x28, x[A], x[W]])
    F = np.zeros((N_SPAN_STATE, N_SPAN_STATE))
    F[:N_STATE, :N_STATE] = F28
    i3 = np.arange(3)
    F[ABAR.start + i3, A.start + i3] = 1.0
    F[WBAR.start + i3, W.start + i3] = 1.0
    return out, F


def span_observe_jacobian(m: SpanSinsModel, x: Array) -> Array:
    """H (6, 34) for one state of the span-mean variant: the 28-state kernel at the state
    with a, ω replaced by ā, ω̄, its a and ω columns moved to ā and ω̄."""
    x = np.asarray(x, dtype=float)
    xm = x[:N_STATE].copy()
    xm[A], xm[W] = x[ABAR], x[WBAR]
    H28 = observe_jacobian(m, xm)
    H = np.zeros((N_OBS, N_SPAN_STATE))
    H[:, :N_STATE] = H28
    H[:, ABAR], H[:, WBAR] = H28[:, A], H28[:, W]
    H[:, A] = 0.0
    H[:, W] = 0.0
    return H
