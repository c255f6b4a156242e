"""Resampling for the particle filters, on log weights (Douc, Cappé & Moulines 2005).

Weights are carried as logarithms; :func:`normalize_log_weights` turns them into
probabilities with a log-sum-exp (no ``+ 1e-300`` anywhere: a particle of zero weight stays
at zero and is never drawn). Every scheme is ``f(weights, rng) -> indices`` with ``weights``
non-negative and summing to 1 up to rounding, and returns N ancestor indices whose offspring
counts o_i are unbiased, E[o_i] = N wᵢ:

* ``systematic`` (default): one uniform, points (u + k)/N.
* ``stratified``: one uniform per stratum, points (k + u_k)/N.
* ``residual``: ⌊N wᵢ⌋ copies, then the remaining R = N − Σ⌊N wᵢ⌋ drawn multinomially from
  the residuals N wᵢ − ⌊N wᵢ⌋ (not wᵢ − ⌊N wᵢ⌋, a bug seen in FilterPy).
* ``multinomial``: N independent draws (sorted uniforms).

The cumulative sum is divided by its last element and its last element then set to exactly
1, so rounding in Σw never yields an index N (FilterPy's IndexError when Σw < 1) and a
trailing zero-weight particle is never drawn.

:func:`roughen` is the roughening of Gordon, Salmond & Smith (1993): after resampling each
component j is jittered by N(0, (K Eⱼ N^(−1/d))²) with Eⱼ the particles' range in that
component and d the number of roughened components.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]

# Largest double below 1: a uniform point is clipped to it so that (u + N − 1)/N rounding to
# 1.0 cannot select past the last positive weight.
_BELOW_ONE = float(np.nextafter(1.0, 0.0))


def normalize_log_weights(log_w: Array) -> tuple[Array, Array]:
    """(log w − logsumexp(log w), w): normalised log weights and probabilities.

    Raises ``ValueError`` when no weight is positive and finite (all −inf or any NaN).
    """
    log_w = np.asarray(log_w, dtype=float)
    top = float(np.max(log_w))
    if not np.isfinite(top) or np.isnan(log_w).any():
        raise ValueError("no particle has a positive finite weight")
    shifted = log_w - top
    total = float(np.sum(np.exp(shifted)))
    lw = shifted - np.log(total)
    return lw, np.exp(lw)


def effective_sample_size(w: Array) -> float:
    """ESS = 1 / Σ wᵢ² of normalised weights (N for uniform weights, 1 for one survivor)."""
    return float(1.0 / np.dot(w, w))


def _cumulative(weights: Array) -> Array:
    w = np.asarray(weights, dtype=float)
    if w.ndim != 1 or w.size == 0:
        raise ValueError("weights must be a non-empty 1-D array")
    if np.any(w < 0.0) or not np.all(np.isfinite(w)):
        raise ValueError("weights must be finite and non-negative")
    c = np.cumsum(w)
    if c[-1] <= 0.0:
        raise ValueError("weights sum to zero")
    c /= c[-1]  # monotone: c[k] <= c[-1] implies c[k]/c[-1] <= 1 in IEEE arithmetic
    c[-1] = 1.0
    return c


def _search(c: Array, u: Array) -> IntArray:
    """Indices i with c[i−1] <= u < c[i] (so zero-weight particles are never chosen)."""
    return np.searchsorted(c, np.minimum(u, _BELOW_ONE), side="right").astype(np.intp)


def systematic(weights: Array, rng: np.random.Generator) -> IntArray:
    """Systematic resampling: points (u + k)/N, k = 0..N−1, one u ~ U[0, 1)."""
    c = _cumulative(weights)
    n = c.size
    return _search(c, (rng.random() + np.arange(n)) / n)


def stratified(weights: Array, rng: np.random.Generator) -> IntArray:
    """Stratified resampling: points (k + u_k)/N, u_k ~ U[0, 1) independent."""
    c = _cumulative(weights)
    n = c.size
    return _search(c, (np.arange(n) + rng.random(n)) / n)


def multinomial(weights: Array, rng: np.random.Generator) -> IntArray:
    """Multinomial resampling: N independent draws (sorted uniforms, one search)."""
    c = _cumulative(weights)
    return _search(c, np.sort(rng.random(c.size)))


def residual(weights: Array, rng: np.random.Generator) -> IntArray:
    """Residual resampling: ⌊N wᵢ⌋ deterministic copies, the rest multinomial on
    N wᵢ − ⌊N wᵢ⌋."""
    c = _cumulative(weights)  # validates
    n = c.size
    w = np.asarray(weights, dtype=float)
    nw = n * (w / np.sum(w))
    # N·w within rounding of an integer counts as that integer (uniform weights give
    # N·(1/N) = 1 − 1e-16, whose floor would send every particle to the random part).
    counts = np.floor(nw + 4.0 * n * np.finfo(float).eps).astype(np.intp)
    excess = int(counts.sum()) - n
    if excess > 0:  # rounding only (e.g. N·w landing on an integer from below): trim
        counts[np.argsort(counts)[::-1][:excess]] -= 1
    rest = n - int(counts.sum())
    idx = np.repeat(np.arange(n, dtype=np.intp), counts)
    if rest > 0:
        res = np.maximum(nw - counts, 0.0)
        cr = _cumulative(np.maximum(res, 0.0))
        idx = np.concatenate([idx, _search(cr, np.sort(rng.random(rest)))])
    return idx


Resampler = Callable[[Array, np.random.Generator], IntArray]

RESAMPLERS: dict[str, Resampler] = {
    "systematic": systematic,
    "stratified": stratified,
    "residual": residual,
    "multinomial": multinomial,
}


def get_resampler(name: str) -> Resampler:
    try:
        return RESAMPLERS[name]
    except KeyError:
        raise ValueError(f"unknown resampling scheme {name!r}; expected one of: "
                         f"{', '.join(RESAMPLERS)}") from None


def roughening_sd(X: Array, k: float, *, axis: int = 0) -> Array:
    """Gordon et al.'s jitter SD per component: K · range · N^(−1/d).

    ``axis`` is the particle axis of ``X`` (0 for (N, d), 1 for component-first (d, N)).
    """
    X = np.asarray(X, dtype=float)
    n = X.shape[axis]
    d = X.shape[1 - axis]
    span = np.max(X, axis=axis) - np.min(X, axis=axis)
    return k * span * n ** (-1.0 / d)


def roughen(X: Array, rng: np.random.Generator, k: float, *, axis: int = 0) -> Array:
    """X plus Gordon et al.'s roughening jitter (a new array, same layout)."""
    sd = roughening_sd(X, k, axis=axis)
    shape = (1, -1) if axis == 0 else (-1, 1)
    return X + sd.reshape(shape) * rng.standard_normal(X.shape)
