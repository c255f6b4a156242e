"""The filter interface shared by every filter (SPEC §3).

Filters hold configuration only; a *belief* (mean and covariance, or a factor, or particles)
is a value passed in and returned (STYLE lesson 1). Every ``update`` returns the diagnostics
of SPEC §3: innovation, its covariance, NIS, the smallest diagonal element of the
covariance's triangular factor, repair counts and, for particle filters, the ESS.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar, Protocol

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


class FilterError(RuntimeError):
    """A filter cannot continue: non-finite numbers or a covariance beyond repair."""


class StateSpaceModel(Protocol):
    """What a filter needs of a model; :class:`sinsd.models.paper.SinsModel` is the real one."""

    n: int

    def propagate(self, x: Array, dt: float) -> Array: ...
    def propagate_jacobian(self, x: Array, dt: float) -> tuple[Array, Array]: ...
    def observe(self, x: Array) -> Array: ...
    def observe_jacobian(self, x: Array) -> Array: ...
    def process_noise_factor(self, x: Array, dt: float) -> Array: ...
    def sample_process_noise(self, X: Array, dt: float, rng: np.random.Generator
                             ) -> Array: ...
    def normalize(self, x: Array) -> Array: ...


@dataclass(frozen=True, slots=True)
class Gaussian:
    """Mean ``x`` (n,) and covariance ``P`` (n, n); ``L`` caches a lower factor of P."""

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
    """What one update reports (SPEC §3; STYLE lesson 8)."""

    innovation: Array  # y − ŷ, (6,)
    innovation_cov: Array  # S, (6, 6)
    nis: float  # νᵀ S⁻¹ ν
    min_factor_diag: float  # smallest diagonal of the posterior covariance's lower factor
    repairs: dict[str, int] = field(default_factory=dict)  # this step's repairs by kind
    ess: float | None = None  # particle filters: effective sample size before resampling


class Filter(ABC):
    """Common shape of all filters: ``step = update ∘ predict``; variants override hooks."""

    name: ClassVar[str]

    def __init__(self, model: StateSpaceModel) -> None:
        self.model = model

    @abstractmethod
    def initialize(self, x0: Array, P0: Array, *, rng: np.random.Generator | None = None
                   ) -> object:
        """Belief from a mean and covariance."""

    @abstractmethod
    def predict(self, belief: object, dt: float, *, rng: np.random.Generator | None = None
                ) -> object:
        """Belief propagated over ``dt`` seconds."""

    @abstractmethod
    def update(self, belief: object, y: Array, R: Array, *,
               rng: np.random.Generator | None = None) -> tuple[object, StepDiagnostics]:
        """Belief conditioned on observation ``y`` with noise covariance ``R``."""

    def step(self, belief: object, dt: float, y: Array, R: Array, *,
             rng: np.random.Generator | None = None) -> tuple[object, StepDiagnostics]:
        """One epoch: predict over ``dt`` then update with ``y``."""
        return self.update(self.predict(belief, dt, rng=rng), y, R, rng=rng)

    @staticmethod
    def mean_cov(belief: object) -> tuple[Array, Array]:
        """(mean, covariance) of any belief."""
        return belief.mean, belief.cov  # type: ignore[attr-defined]
