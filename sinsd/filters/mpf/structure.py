"""Which model structures the MPF knows: a model type declared in :data:`STRUCTURES` gets
its structured predict and proposal; any other model takes the MPF's general path (full F,
G, H through the model's reference methods)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from sinsd.filters.base import Array
from sinsd.filters.mpf.belief import Joint
from sinsd.filters.mpf.moves import AttitudeJitter
from sinsd.filters.mpf.paper import PaperStructure, Proposal
from sinsd.filters.mpf.partition import Partition, indices
from sinsd.models.paper import SinsModel
from sinsd.models.paper_span import N_SPAN_STATE, SpanSinsModel
from sinsd.state import Q


class Structure(Protocol):
    """What a model structure offers the MPF (see :class:`PaperStructure`)."""

    @property
    def partition(self) -> Partition:
        """The partition the structure is written for (and the MPF's default)."""
        ...

    def static_prior(self) -> tuple[Array, Array, Array]:
        """(indices, mean, SD) of the states with a known stationary prior."""
        ...

    def predict(self, X: Array, P: Array, dt: float, jitter: AttitudeJitter
                ) -> tuple[Array, Joint] | None:
        """(X⁺, joint covariances in blocks), or None to use the general path."""
        ...

    def propose(self, m: Array, jt: Any, y: Array, R: Array, rng: np.random.Generator,
                repairs: dict[str, int]) -> Proposal | None:
        """The proposal from the joint ``jt`` this structure's predict made, or None."""
        ...

    def whitened_update(self, X: Array, P: Array, nu: Array, R: Array
                        ) -> tuple[Array, Array, Array]:
        """(S, L_S, L_S⁻¹ [ν, C P]) of the per-particle KF update."""
        ...


STRUCTURES: dict[type, Callable[[Any], Structure]] = {SinsModel: PaperStructure}

# The partition of a model type that runs on the general path (no declared structure):
# the span-mean paper model keeps only the attitude as particles, every other state (the
# scale factors too, which enter its observation bilinearly and are linearised per particle
# at its Kalman mean) in the Kalman part.
PARTITIONS: dict[type, Partition] = {
    SpanSinsModel: Partition(nonlinear=indices(Q),
                             linear=tuple(i for i in range(N_SPAN_STATE) if i not in
                                          indices(Q)),
                             unit_norm=(indices(Q),)),
}


def default_partition(model: object) -> Partition | None:
    """The partition of the model's declared structure, else of :data:`PARTITIONS`, else
    None."""
    make = STRUCTURES.get(type(model))
    if make is not None:
        return make(model).partition
    return PARTITIONS.get(type(model))


def structure_for(model: object) -> Structure | None:
    """The structure :data:`STRUCTURES` declares for the model's type, or None."""
    make = STRUCTURES.get(type(model))
    return None if make is None else make(model)
