"""Linear algebra shared by the filters: a guarded Cholesky, Tria, symmetrisation."""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

Array = NDArray[np.float64]


class FilterError(RuntimeError):
    """A filter cannot continue: non-finite numbers or a covariance beyond repair."""


# Relative asymmetry above which symmetrising counts as a repair. Below it the asymmetry is
# rounding of a formula symmetric in exact arithmetic, and symmetrising is part of the formula.
ASYMMETRY_TOL = 1e-9
# Smallest eigenvalue, relative to the (unit) diagonal of the correlation matrix, kept by the
# eigenvalue clamp that repairs a covariance whose Cholesky failed.
EIG_FLOOR = 1e-12


def symmetrize(P: Array, repairs: dict[str, int]) -> Array:
    """½(P + Pᵀ); counts a ``symmetrize`` repair if P was asymmetric beyond rounding."""
    scale = float(np.max(np.abs(np.diagonal(P)))) or 1.0
    if float(np.max(np.abs(P - P.T))) > ASYMMETRY_TOL * scale:
        repairs["symmetrize"] = repairs.get("symmetrize", 0) + 1
    return 0.5 * (P + P.T)


def safe_cholesky(P: Array, repairs: dict[str, int]) -> tuple[Array, Array]:
    """Lower factor L with L Lᵀ = P, computed on the correlation matrix D⁻¹PD⁻¹.

    The paper model's covariance spans ~20 orders of magnitude (position m² to quaternion-norm
    variance); factorising the correlation matrix keeps the Cholesky well conditioned. If it
    still fails, eigenvalues of the correlation matrix are clamped to ``EIG_FLOOR`` and a
    ``jitter`` repair is counted. Returns (L, P) where P is the (possibly repaired) matrix.
    Raises :class:`FilterError` on non-finite input or a non-positive diagonal.
    """
    if not np.all(np.isfinite(P)):
        raise FilterError("covariance has non-finite entries")
    d2 = np.diagonal(P)
    if np.any(d2 <= 0.0):
        raise FilterError("covariance has a non-positive diagonal")
    d = np.sqrt(d2)
    C = P / np.outer(d, d)
    try:
        Lc = np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        repairs["jitter"] = repairs.get("jitter", 0) + 1
        w, V = np.linalg.eigh(0.5 * (C + C.T))
        w = np.maximum(w, EIG_FLOOR)
        C = (V * w) @ V.T
        P = C * np.outer(d, d)
        Lc = np.linalg.cholesky(C)
    return d[:, None] * Lc, P


def tria(A: Array) -> Array:
    """Tria(A): lower-triangular S with S Sᵀ = A Aᵀ, from the QR of Aᵀ (diagonal ≥ 0)."""
    r = sla.qr(A.T, mode="r", check_finite=False, overwrite_a=True)[0]
    n = A.shape[0]
    r = r[:n]
    s = np.sign(np.diagonal(r))
    s[s == 0] = 1.0
    return (r * s[:, None]).T


def min_diag(L: Array) -> float:
    return float(np.min(np.diagonal(L)))
