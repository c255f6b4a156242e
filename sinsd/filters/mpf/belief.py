"""The MPF's belief: N particles, each a particle part xⁿ and a Kalman filter N(x̂ˡ, P) on
the linear part, or (predicted) a joint Gaussian over all states."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Protocol

import numpy as np

from sinsd.filters.base import Array
from sinsd.filters.pf import WeightedBelief


class Joint(Protocol):
    """A predicted joint covariance per particle kept in blocks by a model structure."""

    def full(self) -> Array:
        """Σᵢ (N, n, n) in the model's order."""
        ...

    def weighted(self, w: Array) -> Array:
        """Σ wᵢ Σᵢ (n, n) in the model's order."""
        ...


def mixture_moments(X: Array, P: Array, w: Array, linear: tuple[int, ...] | None,
                    normalize: Callable[[Array], Array] | None) -> tuple[Array, Array]:
    """Mean Σ wᵢ xᵢ and covariance Σ wᵢ [(xᵢ − x̄)(xᵢ − x̄)ᵀ + Pᵢ] of the mixture Σ wᵢ N(xᵢ, Pᵢ),
    with Pᵢ over ``linear`` (None: all states); centred sums."""
    m = w @ X
    D = X - m
    cov = (D.T * w) @ D
    if linear is None:
        cov += np.tensordot(w, P, axes=1)
    else:
        li = np.asarray(linear)
        cov[np.ix_(li, li)] += np.tensordot(w, P, axes=1)
    cov = 0.5 * (cov + cov.T)
    return (m if normalize is None else normalize(m)), cov


@dataclass(frozen=True, eq=False)
class MixtureBelief(WeightedBelief):
    """A weighted mixture over N particles, ``log_weights`` (N,) normalised.

    Drawn (``pending`` False): ``X`` (N, n) holds each particle's xⁿ and KF mean x̂ˡ, ``P``
    (N, l, l) the KF covariances over ``linear``. Predicted (``pending`` True): particle i
    is the joint Gaussian N(X[i], P[i]) over all n states (model order); its xⁿ is drawn at
    the next update, where the observation can shape the proposal.
    """

    X: Array
    P_: Array | None
    log_weights: Array
    linear: tuple[int, ...]
    pending: bool = False
    estimate: tuple[Array, Array] | None = field(default=None, repr=False)
    normalize: Callable[[Array], Array] | None = field(default=None, repr=False)
    joint: Joint | None = field(default=None, repr=False)

    @cached_property
    def P(self) -> Array:
        """(N, l, l) KF covariances, or (N, n, n) joint covariances when pending (formed
        from ``joint`` on first use if a structured predict left them in blocks)."""
        if self.P_ is not None:
            return self.P_
        assert self.joint is not None
        return self.joint.full()

    def _sample_moments(self) -> tuple[Array, Array]:
        return mixture_moments(self.X, self.P, self.weights,
                               None if self.pending else self.linear, None)
