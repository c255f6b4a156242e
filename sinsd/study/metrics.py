"""Error metrics: the 27-dimensional navigation/sensor error, NEES and chi² bands."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from sinsd import quat
from sinsd.state import N_ERROR, N_STATE, Q

Array = NDArray[np.float64]


def error_map(q_est: Array) -> Array:
    """J (27 × 28) mapping a state error to the error space: attitude as δθ = 2 Ξ(q̂)ᵀ δq.

    The quaternion's four components carry three attitude degrees of freedom; for a unit q̂,
    δq = ½ Ξ(q̂) δθ and Ξᵀ Ξ = I, so δθ = 2 Ξᵀ δq.
    """
    J = np.zeros((N_ERROR, N_STATE))
    J[:6, :6] = np.eye(6)
    J[6:9, Q] = 2.0 * quat.xi_matrix(q_est).T
    J[9:, 10:] = np.eye(18)
    return J


def state_error(x_est: Array, x_true: Array) -> Array:
    """27-vector x̂ − x with the attitude error as a rotation vector (rad, body axes)."""
    e = np.empty((*x_est.shape[:-1], N_ERROR))
    e[..., :6] = x_est[..., :6] - x_true[..., :6]
    e[..., 6:9] = quat.attitude_error(x_true[..., Q], x_est[..., Q])
    e[..., 9:] = x_est[..., 10:] - x_true[..., 10:]
    return e


def nees(x_est: Array, P: Array, x_true: Array) -> float:
    """Normalised estimation error squared eᵀ (J P Jᵀ)⁻¹ e on the 27-dim error."""
    J = error_map(x_est[Q])
    e = state_error(x_est, x_true)
    Pe = J @ P @ J.T
    d = np.sqrt(np.diagonal(Pe))
    L = np.linalg.cholesky(Pe / np.outer(d, d))
    z = np.linalg.solve(L, e / d)
    return float(z @ z)


def chi2_band(dof: int, runs: int, p: float = 0.95) -> tuple[float, float]:
    """Two-sided band for the average of ``runs`` independent chi²(dof): [lo, hi] of ANEES."""
    a = (1.0 - p) / 2.0
    return (float(stats.chi2.ppf(a, dof * runs) / runs),
            float(stats.chi2.ppf(1.0 - a, dof * runs) / runs))
