"""The filter interface shared by every filter.

Filters hold configuration and a :class:`sinsd.models.base.Model`; a *belief* (mean and
covariance, or a factor, or particles) is a value passed in and returned, never stored.
Covariances live in the model's tangent space (``model.dim``); means are states
(``model.n``). Every ``update`` returns :class:`StepDiagnostics`: innovation, its covariance,
NIS, the smallest diagonal element of the covariance's triangular factor, the repairs counted
in that step and, for particle filters, the ESS (``docs/filters.md``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from sinsd.filters.linalg import Array, FilterError, safe_cholesky, symmetrize
from sinsd.models.base import Measurement, Model


@dataclass(frozen=True, slots=True)
class Gaussian:
    """Mean ``x`` (n,) and covariance ``P`` (dim, dim); ``L`` caches a lower factor of P."""

    x: Array
    P: Array
    L: Array | None = None

    @property
    def mean(self) -> Array:
        return self.x

    @property
    def cov(self) -> Array:
        return self.P


@dataclass(frozen=True, slots=True)
class StepDiagnostics:
    """What one update reports."""

    innovation: Array  # y − ŷ, (n_obs,)
    innovation_cov: Array  # S, (n_obs, n_obs)
    nis: float  # νᵀ S⁻¹ ν
    min_factor_diag: float  # smallest diagonal of the posterior covariance's lower factor
    repairs: dict[str, int] = field(default_factory=dict)  # this step's repairs by kind
    ess: float | None = None  # particle filters: effective sample size before resampling


class Filter(ABC):
    """Common shape of all filters: ``step = update ∘ predict``; variants override hooks."""

    name: ClassVar[str]

    def __init__(self, model: Model) -> None:
        self.model = model

    def initialize(self, x0: Array, P0: Array, *, rng: np.random.Generator | None = None
                   ) -> object:
        """Belief from a mean x0 (n,) and covariance P0 (dim, dim): P0 symmetrised and
        factored (:func:`sinsd.filters.linalg.safe_cholesky`, repairs allowed), x0 projected
        onto the manifold; the belief type is :meth:`_belief`'s."""
        repairs: dict[str, int] = {}
        L, P = safe_cholesky(symmetrize(np.asarray(P0, float), repairs), repairs)
        return self._belief(self.model.normalize(np.asarray(x0, float).copy()), P, L)

    def _belief(self, x: Array, P: Array, L: Array) -> object:
        """The filter's belief for mean x, covariance P = L Lᵀ (default :class:`Gaussian`)."""
        return Gaussian(x, P, L)

    @abstractmethod
    def predict(self, belief: object, dt: float, *, u: object = None,
                rng: np.random.Generator | None = None) -> object:
        """Belief propagated over ``dt`` seconds with the epoch's model inputs ``u`` (None
        for a model without inputs, e.g. the paper model; the epoch's IMU samples for the
        nav model)."""

    @abstractmethod
    def update(self, belief: object, y: Array, R: Array, *,
               rng: np.random.Generator | None = None,
               measurement: Measurement | None = None) -> tuple[object, StepDiagnostics]:
        """Belief conditioned on observation ``y`` with noise covariance ``R``: of the
        model's own observation, or of ``measurement`` (z = h(x) + v) when given."""

    def step(self, belief: object, dt: float, y: Array, R: Array, *, u: object = None,
             rng: np.random.Generator | None = None) -> tuple[object, StepDiagnostics]:
        """One epoch: predict over ``dt`` (inputs ``u``) then update with ``y``; a model
        without an observation of its own (``n_obs == 0``) is only predicted, and its
        diagnostics carry an empty innovation."""
        pred = self.predict(belief, dt, u=u, rng=rng)
        if self.model.n_obs == 0:
            _, P = self.mean_cov(pred)
            L = np.linalg.cholesky(0.5 * (P + P.T))
            return pred, StepDiagnostics(np.zeros(0), np.zeros((0, 0)), 0.0,
                                         float(np.min(np.diag(L))), {})
        return self.update(pred, y, R, rng=rng)

    @staticmethod
    def mean_cov(belief: object) -> tuple[Array, Array]:
        """(mean, covariance) of any belief."""
        return belief.mean, belief.cov  # type: ignore[attr-defined]


__all__ = ["Array", "Filter", "FilterError", "Gaussian", "Model", "StepDiagnostics"]
