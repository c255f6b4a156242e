"""The guard against a broken estimate: what counts as broken, and the way back.

A filter step may raise (:class:`~sinsd.filters.FilterError`, a LinAlgError from a factor) or
return numbers that must never reach a subscriber (NaN, inf, a covariance with a non-positive
diagonal, a quaternion far from unit norm). The pipeline then re-initialises the filter from
the last good estimate with its covariance multiplied by an inflation factor, and counts it
under ``reinits.<reason>``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sinsd.state import Q

Array = NDArray[np.float64]

QUAT_NORM_TOL = 1e-3


def belief_problem(x: Array, P: Array) -> str | None:
    """None if (x, P) may be published; else a short reason (a counter name). Both models
    keep the quaternion at ``x[6:10]``; P is the model's (28 × 28 paper, 21 × 21 nav)."""
    if not np.isfinite(x).all():
        return "nonfinite_mean"
    if not np.isfinite(P).all():
        return "nonfinite_cov"
    if not (np.diagonal(P) > 0).all():
        return "cov_not_pd"
    if abs(float(np.linalg.norm(x[Q])) - 1.0) > QUAT_NORM_TOL:
        return "quaternion_norm"
    return None


def inflated(x: Array, P: Array, factor: float) -> tuple[Array, Array]:
    """The re-initialisation belief: the same mean, covariance × ``factor`` (symmetrised)."""
    P = factor * 0.5 * (P + P.T)
    return x.copy(), P
