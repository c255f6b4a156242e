"""The Model protocol: what every filter needs of a state model, and nothing more.

A model describes a state ``x`` with ``n`` parameters that lives on a manifold of dimension
``dim`` (its tangent space). Covariances, sigma-point offsets, particle spreads and NEES are
all taken in the tangent space, through the retraction and its inverse::

    retract(x, δ)  = x ⊕ δ          (n,) ⊕ (dim,) → (n,)
    difference(x, y) = x ⊖ y        (n,) ⊖ (n,) → (dim,),   y ⊕ (x ⊖ y) = x

For a model whose state is a plain vector (the paper's 28-state model keeps the quaternion
additively) ``dim == n``, ⊕ is ``+`` and ⊖ is ``−``. A model with an attitude on SO(3) has
``dim = n − 1`` and ⊕ applies the rotation vector multiplicatively.

Every function is batched on the leading axis: ``x`` is ``(n,)`` or ``(N, n)``, ``δ`` is
``(dim,)`` or ``(N, dim)``, and the same call serves one mean, the sigma points and 10⁵
particles.

Propagation takes the epoch's inputs ``u`` (``None`` for a model whose IMU is an observation,
the epoch's pre-integrated samples for a model whose IMU is the input) and the epoch length
``dt``. Its Jacobian ``F`` and noise factor ``G`` (``Q_d = G Gᵀ``) act on the tangent space:
``δx⁺ ≈ F δx + G w``, ``w ~ N(0, I)``.

The observation ``observe``/``observe_jacobian`` is the model's own per-epoch measurement (the
paper model's 6-D IMU reading, eq. 2); ``n_obs == 0`` for a model that has none.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@runtime_checkable
class Model(Protocol):
    """A batched state-space model on a manifold (see the module docstring)."""

    name: str  # "paper" or "nav": the name used in config, CLI and payloads
    n: int  # parameters in the state vector x
    dim: int  # dimension of the tangent space (of δx, P, F, G)
    n_obs: int  # dimension of the model's own per-epoch observation (0: none)

    def retract(self, x: Array, dx: Array) -> Array:
        """x ⊕ δ, batched."""
        ...

    def difference(self, x: Array, y: Array) -> Array:
        """x ⊖ y, batched: the tangent vector δ with y ⊕ δ = x."""
        ...

    def mean(self, X: Array, w: Array) -> Array:
        """The weighted mean of points ``X`` (m, n) with weights ``w`` (m,) summing to 1."""
        ...

    def normalize(self, x: Array) -> Array:
        """x projected back onto the manifold (unit quaternion), in place; also returned."""
        ...

    def propagate(self, x: Array, dt: float, u: object = None) -> Array:
        """x(t + dt) from x(t), batched."""
        ...

    def propagate_jacobian(self, x: Array, dt: float, u: object = None
                           ) -> tuple[Array, Array]:
        """(x(t + dt), F) for one state, F = ∂(x⁺ ⊖ x̄⁺)/∂(x ⊖ x̄), (dim, dim)."""
        ...

    def process_noise_factor(self, x: Array, dt: float, u: object = None) -> Array:
        """G (dim, m) with Q_d = G Gᵀ over the epoch, evaluated at one state x."""
        ...

    def observe(self, x: Array) -> Array:
        """h(x), batched, (..., n_obs)."""
        ...

    def observe_jacobian(self, x: Array) -> Array:
        """H = ∂h/∂δx, (..., n_obs, dim)."""
        ...
