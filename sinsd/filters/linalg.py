"""Linear algebra shared by the filters: a guarded Cholesky, Tria, symmetrisation, and the
batched factor, whitening and forward substitution the particle filters use on (N, k, k)
stacks."""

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


# ------------------------------------------------------------------ batched (N, k, k) stacks
def batched_factor(S: Array, repairs: dict[str, int]) -> Array:
    """Lower factors L (N, k, k) of PSD matrices S (N, k, k), on the correlation matrices.

    A zero-variance component (a deterministic one) gets a zero row and column in L. If a
    Cholesky fails, the correlation matrices' eigenvalues are clamped to ``EIG_FLOOR`` and
    a ``jitter`` repair is counted per repaired matrix.
    """
    if not np.all(np.isfinite(S)):
        raise FilterError("mpf: covariance has non-finite entries")
    k = S.shape[-1]
    d2 = np.diagonal(S, axis1=-2, axis2=-1)
    if np.any(d2 < 0.0):
        raise FilterError("mpf: covariance has a negative diagonal")
    d = np.sqrt(d2)
    zero = d == 0.0
    ds = np.where(zero, 1.0, d)
    C = S / (ds[..., :, None] * ds[..., None, :])
    if zero.any():
        C = np.where(zero[..., :, None] | zero[..., None, :], 0.0, C)
        ii = np.arange(k)
        C[..., ii, ii] = np.where(zero, 1.0, C[..., ii, ii])
    try:
        Lc = np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        lam, V = np.linalg.eigh(0.5 * (C + np.swapaxes(C, -1, -2)))
        bad = lam.min(axis=-1) < EIG_FLOOR
        repairs["jitter"] = repairs.get("jitter", 0) + int(bad.sum())
        lam = np.maximum(lam, EIG_FLOOR)
        C = (V * lam[..., None, :]) @ np.swapaxes(V, -1, -2)
        Lc = np.linalg.cholesky(C)
    return d[..., :, None] * Lc


def batched_whiten(L: Array, r: Array) -> tuple[Array, Array]:
    """(z, log det L) with L z = r for batched lower factors L (N, k, k) that may have zero
    rows (deterministic components: their residual is 0 and they are left out of log det)."""
    diag = np.diagonal(L, axis1=-2, axis2=-1)
    zero = diag == 0.0
    if zero.any():
        L = L.copy()
        ii = np.arange(L.shape[-1])
        L[..., ii, ii] = np.where(zero, 1.0, diag)
    z = np.linalg.solve(L, r[..., None])[..., 0]
    logdet = np.log(np.where(zero, 1.0, diag)).sum(axis=-1)
    return z, logdet


def forward_solve(L: Array, B: Array) -> Array:
    """L⁻¹ B for batched lower-triangular L (N, k, k) and B (N, k, m), by forward
    substitution written over the k rows (numpy has no batched triangular solve, and
    ``np.linalg.solve``'s LU costs ~5× more at k = 6)."""
    k = L.shape[-1]
    Z = np.empty_like(B)
    for i in range(k):
        r = B[:, i]
        if i:
            r = r - np.matmul(L[:, i:i + 1, :i], Z[:, :i])[:, 0]
        Z[:, i] = r / L[:, i, i, None]
    return Z


def batched_symmetrize(S: Array) -> Array:
    """½(S + Sᵀ) over the last two axes (no repair count: rounding of a symmetric formula)."""
    return 0.5 * (S + np.swapaxes(S, -1, -2))
