"""An affine test model for the MPF, with a nonlinear part and a per-particle linear part."""

from __future__ import annotations

import numpy as np

from sinsd.filters import Partition


class AffineModel:
    """x = (xⁿ, xˡ): xⁿ_{k+1} = g(xⁿ, xˡ), xˡ_{k+1} = F xˡ + b(xⁿ) + noise, y = H xˡ + c(xⁿ) + e.

    With ``coupled`` False, xⁿ is deterministic (g = xⁿ + 0.3 sin xⁿ, no noise): the
    nonlinear part is trivial and the MPF must equal the KF. With ``coupled`` True the model
    is linear-Gaussian with Aⁿ ≠ 0 and noise on xⁿ correlated with xˡ's. Its reference
    methods take one state (``propagate``/``observe`` also a batch), as the Model protocol.
    """

    name = "affine"
    dim = 4
    n_obs = 2

    def __init__(self, coupled: bool) -> None:
        self.coupled = coupled
        self.n = 4
        self.Fl = np.array([[1.0, 1.0, 0.0], [0.0, 0.9, 0.2], [0.0, 0.0, 0.95]])
        self.Gl = np.array([[0.3, 0.0, 0.0], [0.1, 0.2, 0.0], [0.0, 0.05, 0.3]])
        self.H = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.0]])
        self.bvec = np.array([0.4, -0.2, 0.1])
        self.An = np.array([0.5, -0.3, 0.2])

    def _jac(self, x: np.ndarray) -> np.ndarray:
        """F at x (4,) → (4, 4), or at a batch (N, 4) → (N, 4, 4), as the protocol asks."""
        x = np.asarray(x, float)
        F = np.zeros((*x.shape[:-1], 4, 4))
        if self.coupled:
            F[..., 0, 0] = 0.8
            F[..., 0, 1:] = self.An
            F[..., 1:, 0] = 0.3
        else:
            F[..., 0, 0] = 1 + 0.3 * np.cos(x[..., 0])
            F[..., 1:, 0] = -self.bvec * np.sin(x[..., 0])[..., None]
        F[..., 1:, 1:] = self.Fl
        return F

    def propagate(self, X: np.ndarray, dt: float) -> np.ndarray:
        X = np.atleast_2d(X)
        out = np.empty_like(X)
        if self.coupled:
            out[:, 0] = 0.8 * X[:, 0] + X[:, 1:] @ self.An
            out[:, 1:] = X[:, 1:] @ self.Fl.T + 0.3 * X[:, :1]
        else:
            out[:, 0] = X[:, 0] + 0.3 * np.sin(X[:, 0])
            out[:, 1:] = X[:, 1:] @ self.Fl.T + np.cos(X[:, :1]) * self.bvec
        return out

    def propagate_jacobian(self, x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        xp = self.propagate(x, dt)
        return (xp[0] if np.ndim(x) == 1 else xp), self._jac(x)

    def process_noise_factor(self, x: np.ndarray, dt: float) -> np.ndarray:
        G = np.zeros((4, 4))
        G[1:, 1:] = self.Gl
        if self.coupled:
            G[0, 0] = 0.2
            G[0, 1] = 0.1  # correlated with the first linear noise
        return np.broadcast_to(G, (*np.shape(x)[:-1], 4, 4))

    def observe(self, X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(X)
        c = 0.7 * (X[:, :1] if self.coupled else np.sin(X[:, :1]))
        return X[:, 1:] @ self.H.T + c * np.array([1.0, -1.0])

    def observe_jacobian(self, X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(X)
        Hj = np.zeros((X.shape[0], 2, 4))
        Hj[:, :, 1:] = self.H
        dc = 0.7 * (np.ones(X.shape[0]) if self.coupled else np.cos(X[:, 0]))
        Hj[:, :, 0] = dc[:, None] * np.array([1.0, -1.0])
        return Hj

    @staticmethod
    def normalize(x: np.ndarray) -> np.ndarray:
        return x

    def full_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(F, Q_d, H) of the coupled (linear) model."""
        x = np.zeros(4)
        G = self.process_noise_factor(x, 1.0)
        return self._jac(x), G @ G.T, self.observe_jacobian(x)[0]


PART = Partition(nonlinear=(0,), linear=(1, 2, 3))
R2 = np.diag([0.2, 0.1])


def affine_observations(model: AffineModel, x: np.ndarray, steps: int,
                        rng: np.random.Generator) -> list[np.ndarray]:
    """``steps`` observations of a simulated trajectory from x."""
    ys = []
    for _ in range(steps):
        G = model.process_noise_factor(x, 1.0)
        x = model.propagate(x[None], 1.0)[0] + G @ rng.standard_normal(4)
        ys.append(model.observe(x[None])[0] + np.sqrt(np.diag(R2)) * rng.standard_normal(2))
    return ys
