"""A linear-Gaussian state-space model and the plain Kalman filter, as references.

Every Kalman-type filter must reproduce :func:`kalman_step` on :class:`LinearGaussianModel`
(exactly, up to rounding); the particle filters are checked against it within Monte Carlo
error.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from sinsd.models.base import VectorState

Array = NDArray[np.float64]


@dataclass(frozen=True)
class LinearGaussianModel(VectorState):
    """x_{k+1} = F x_k + G w,  y = H x + v,  w ~ N(0, I), v ~ N(0, R): a
    :class:`sinsd.models.base.Model` on a plain vector (⊕ = +, ⊖ = −), with no inputs."""

    F: Array
    H: Array
    G: Array
    name: ClassVar[str] = "linear"

    @property
    def n(self) -> int:
        return self.F.shape[0]

    @property
    def dim(self) -> int:
        return self.F.shape[0]

    @property
    def n_obs(self) -> int:
        return self.H.shape[0]

    @staticmethod
    def normalize(x: Array) -> Array:
        return x

    def propagate(self, x: Array, dt: float, u: object = None) -> Array:
        return np.asarray(x) @ self.F.T

    def propagate_jacobian(self, x: Array, dt: float, u: object = None
                           ) -> tuple[Array, Array]:
        x = np.asarray(x)
        return self.propagate(x, dt), np.broadcast_to(self.F, (*x.shape[:-1], *self.F.shape)
                                                     ).copy()

    def process_noise_factor(self, x: Array, dt: float, u: object = None) -> Array:
        return np.broadcast_to(self.G, (*np.shape(x)[:-1], *self.G.shape))

    def observe(self, x: Array) -> Array:
        return np.asarray(x) @ self.H.T

    def observe_jacobian(self, x: Array) -> Array:
        return np.broadcast_to(self.H, (*np.shape(x)[:-1], *self.H.shape)).copy()


def kalman_step(x: Array, P: Array, F: Array, Qd: Array, H: Array, R: Array, y: Array
                ) -> tuple[Array, Array]:
    """The textbook Kalman filter: predict with (F, Q), update with (H, R, y)."""
    x = F @ x
    P = F @ P @ F.T + Qd
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    return x + K @ (y - H @ x), P - K @ S @ K.T
