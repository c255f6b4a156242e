"""A linear-Gaussian state-space model and the plain Kalman filter, as references.

Every Kalman-type filter must reproduce :func:`kalman_step` on :class:`LinearGaussianModel`
(STYLE lesson 9); the particle filters are checked against it within Monte Carlo error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class LinearGaussianModel:
    """x_{k+1} = F x_k + G w,  y = H x + v,  w ~ N(0, I), v ~ N(0, R)."""

    F: Array
    H: Array
    G: Array

    @property
    def n(self) -> int:
        return self.F.shape[0]

    def propagate(self, x: Array, dt: float) -> Array:
        return np.asarray(x) @ self.F.T

    def propagate_jacobian(self, x: Array, dt: float) -> tuple[Array, Array]:
        return self.propagate(x, dt), self.F.copy()

    def observe(self, x: Array) -> Array:
        return np.asarray(x) @ self.H.T

    def observe_jacobian(self, x: Array) -> Array:
        return self.H.copy()

    def process_noise_factor(self, x: Array, dt: float) -> Array:
        return self.G

    def sample_process_noise(self, X: Array, dt: float, rng: np.random.Generator) -> Array:
        X = np.atleast_2d(X)
        return rng.standard_normal((X.shape[0], self.G.shape[1])) @ self.G.T

    @staticmethod
    def normalize(x: Array) -> Array:
        return x


def kalman_step(x: Array, P: Array, F: Array, Qd: Array, H: Array, R: Array, y: Array
                ) -> tuple[Array, Array]:
    """The textbook Kalman filter: predict with (F, Q), update with (H, R, y)."""
    x = F @ x
    P = F @ P @ F.T + Qd
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    return x + K @ (y - H @ x), P - K @ S @ K.T
