"""The Model protocol: what every filter needs of a state model, and nothing more.

A model describes a state ``x`` with ``n`` parameters that lives on a manifold of dimension
``dim`` (its tangent space). Covariances, sigma-point offsets, particle spreads and NEES are
all taken in the tangent space, through the retraction and its inverse::

    retract(x, δ)    = x ⊕ δ        (n,) ⊕ (dim,) → (n,)
    difference(x, y) = x ⊖ y        (n,) ⊖ (n,) → (dim,),   y ⊕ (x ⊖ y) = x

For a model whose state is a plain vector (the paper model keeps its quaternion additively)
``dim == n``, ⊕ is ``+`` and ⊖ is ``−``. A model with an attitude on SO(3) has
``dim = n − 1`` and ⊕ applies the rotation vector multiplicatively, so attitude errors live
in three dimensions.

Every function is batched on the leading axis: ``x`` is ``(n,)`` or ``(N, n)``, ``δ`` is
``(dim,)`` or ``(N, dim)``, and the same call serves one mean, the sigma points and 10⁵
particles; a batch's results equal the per-state results.

Propagation takes the epoch length ``dt`` (s) and the epoch's inputs ``u``: ``None`` for a
model whose IMU reading is an observation, the epoch's pre-integrated IMU samples for a
model whose IMU is the input. Its Jacobian ``F`` and noise factor ``G`` (``Q_d = G Gᵀ``) act
on the tangent space: ``x⁺ ⊖ x̄⁺ ≈ F (x ⊖ x̄) + G w``, ``w ~ N(0, I)``.

``observe``/``observe_jacobian`` give the model's own per-epoch measurement (the paper
model's 6-D IMU reading); ``n_obs == 0`` for a model that has none. Any other measurement of
the state (a GNSS fix, a zero-velocity pseudo-measurement) is a :class:`Measurement`, passed
to a filter's ``update``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@runtime_checkable
class Model(Protocol):
    """A batched state-space model on a manifold (see the module docstring)."""

    name: str  # the model's name in config, CLI and payloads ("paper", "nav")
    n: int  # parameters in the state vector x
    dim: int  # dimension of the tangent space (of δx, P, F's rows and columns, G's rows)
    n_obs: int  # dimension of the model's own per-epoch observation (0: none)

    def retract(self, x: Array, dx: Array) -> Array:
        """x ⊕ δ: (..., n), (..., dim) → (..., n)."""
        ...

    def difference(self, x: Array, y: Array) -> Array:
        """x ⊖ y: (..., n), (..., n) → (..., dim), the tangent vector δ with y ⊕ δ = x."""
        ...

    def mean(self, X: Array, w: Array | None = None) -> Array:
        """The weighted mean of points X (m, n), weights w (m,) summing to 1 (None: equal)."""
        ...

    def normalize(self, x: Array) -> Array:
        """x projected back onto the manifold (e.g. a unit quaternion), in place; returned."""
        ...

    def propagate(self, x: Array, dt: float, u: object = None) -> Array:
        """f: x(t + dt) from x(t), (..., n) → (..., n)."""
        ...

    def propagate_jacobian(self, x: Array, dt: float, u: object = None
                           ) -> tuple[Array, Array]:
        """(f(x), F) with F = ∂(x⁺ ⊖ x̄⁺)/∂(x ⊖ x̄): (..., n) → ((..., n), (..., dim, dim))."""
        ...

    def process_noise_factor(self, x: Array, dt: float, u: object = None) -> Array:
        """G with Q_d = G Gᵀ over the epoch, at x: (..., n) → (..., dim, m)."""
        ...

    def observe(self, x: Array) -> Array:
        """h(x): (..., n) → (..., n_obs)."""
        ...

    def observe_jacobian(self, x: Array) -> Array:
        """H = ∂h/∂δx: (..., n) → (..., n_obs, dim)."""
        ...


class VectorState:
    """Retraction, difference and mean of a state that is a plain vector (``dim == n``):
    x ⊕ δ = x + δ, x ⊖ y = x − y, mean = Σ wᵢ Xᵢ. A mixin for such models."""

    __slots__ = ()

    @staticmethod
    def retract(x: Array, dx: Array) -> Array:
        """x ⊕ δ = x + δ."""
        return np.asarray(x, dtype=float) + dx

    @staticmethod
    def difference(x: Array, y: Array) -> Array:
        """x ⊖ y = x − y."""
        return np.asarray(x, dtype=float) - y

    @staticmethod
    def mean(X: Array, w: Array | None = None) -> Array:
        """Σᵢ wᵢ Xᵢ (w = None: equal weights)."""
        return X.mean(axis=0) if w is None else w @ X


@runtime_checkable
class Measurement(Protocol):
    """A measurement z = h(x) + v of a model's state other than the model's own observation.

    ``observe`` is batched like the model (``(..., n) → (..., dim)``); ``jacobian`` is
    ∂h(x ⊕ δ)/∂δ at δ = 0 for one state, ``(dim, model.dim)``."""

    dim: int

    def observe(self, x: Array) -> Array:
        ...

    def jacobian(self, x: Array) -> Array:
        ...
