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


def whitened_kf_update(P: Array, C: Array, nu: Array, R: Array
                       ) -> tuple[Array, Array, Array]:
    """One batched Kalman update of every particle's linear part, whitened: (S, L_S, Wᵗ) with
    S = C P Cᵀ + R (N, p, p), L_S its Cholesky factor and Wᵗ = L_S⁻¹ [ν, C P] (N, p, 1 + l):
    its first column the whitened innovation e, the rest Uᵀ = L_S⁻¹ C P, so that
    x̂ˡ += Uᵀᵀ e and P −= Uᵀᵀ Uᵀ. P (N, l, l), C (N, p, l), ν (N, p), R (p, p)."""
    PCt = P @ np.swapaxes(C, -1, -2)  # (N, l, p)
    S = C @ PCt + R
    LS = np.linalg.cholesky(S)
    Wt = np.linalg.solve(LS, np.concatenate([nu[:, :, None], np.swapaxes(PCt, -1, -2)],
                                            axis=2))
    return S, LS, Wt


def mixture_innovation(w: Array, Yh: Array, S: Array, y: Array
                       ) -> tuple[Array, Array, Array, Array, float]:
    """The mixture's predictive innovation under weights w (N,): (ŷ = Σ wᵢ ŷᵢ, Dy = ŷᵢ − ŷ,
    S_mix = Σ wᵢ Sᵢ + Σ wᵢ Dyᵢ Dyᵢᵀ (symmetrised), ν = y − ŷ, NIS νᵀ S_mix⁻¹ ν)."""
    yhat = w @ Yh
    Dy = Yh - yhat
    Smix = np.tensordot(w, S, axes=1) + (Dy.T * w) @ Dy
    Smix = 0.5 * (Smix + Smix.T)
    innov = y - yhat
    return yhat, Dy, Smix, innov, float(innov @ np.linalg.solve(Smix, innov))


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
