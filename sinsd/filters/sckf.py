"""Square-root cubature Kalman filter (Arasaratnam & Haykin 2009, 2008).

The covariance is kept as a lower-triangular factor S (P = S Sᵀ, dim × dim) and changed
only by QR (Tria); after ``initialize`` no Cholesky of a full covariance is ever taken. With
m = 2·dim cubature points Xᵢ = x ⊕ S ξᵢ, equal weights, and weighted centred matrices
χ* = (X⁻ ⊖ x⁻)ᵀ/√m:

    predict:  x⁻ = mean(X⁻),  S⁻ = Tria([χ*, G])             (a 28 × 59 QR for the paper model)
    update:   𝒳 = (X ⊖ x⁻)ᵀ/√m,  𝒵 = (Z − ẑ)ᵀ/√m,  S_zz = Tria([𝒵, S_R]),
              P_xz = 𝒳 𝒵ᵀ,  K = (P_xz / S_zzᵀ) / S_zz,
              x = x⁻ ⊕ K ν,  S = Tria([𝒳 − K 𝒵, K S_R]),  NIS = ‖S_zz⁻¹ ν‖²
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from sinsd.filters.base import Array, Filter, StepDiagnostics
from sinsd.filters.linalg import min_diag, tria
from sinsd.filters.sigma import mean_and_deviations
from sinsd.models.base import Measurement, Model


@dataclass(frozen=True, slots=True)
class SqrtGaussian:
    """Mean ``x`` and lower-triangular factor ``S`` of the covariance."""

    x: Array
    S: Array

    @property
    def mean(self) -> Array:
        return self.x

    @property
    def cov(self) -> Array:
        return self.S @ self.S.T


class SCKF(Filter):
    name = "sckf"

    def __init__(self, model: Model) -> None:
        super().__init__(model)
        dim = model.dim
        e = math.sqrt(dim) * np.eye(dim)
        self._xi = np.vstack([e, -e])
        self._sqrt_m = math.sqrt(2 * dim)

    def _belief(self, x: Array, P: Array, L: Array) -> SqrtGaussian:
        return SqrtGaussian(x, L)

    def predict(self, belief: SqrtGaussian, dt: float, *, u: object = None,
                rng: np.random.Generator | None = None) -> SqrtGaussian:
        Xp = self.model.propagate(self.model.retract(belief.x, self._xi @ belief.S.T), dt, u)
        x, D = mean_and_deviations(self.model, Xp)
        chi = D.T / self._sqrt_m
        G = self.model.process_noise_factor(belief.x, dt, u)
        return SqrtGaussian(x, tria(np.hstack([chi, G])))

    def update(self, belief: SqrtGaussian, y: Array, R: Array, *,
               rng: np.random.Generator | None = None,
               measurement: Measurement | None = None
               ) -> tuple[SqrtGaussian, StepDiagnostics]:
        x0, S = belief.x, belief.S
        X = self.model.retract(x0, self._xi @ S.T)
        Z = (self.model if measurement is None else measurement).observe(X)
        z = Z.mean(axis=0)
        Xc = self.model.difference(X, x0).T / self._sqrt_m
        Zc = (Z - z).T / self._sqrt_m
        SR = np.linalg.cholesky(R)  # R is the (small, diagonal) observation noise, not P
        Szz = tria(np.hstack([Zc, SR]))
        Pxz = Xc @ Zc.T
        K = sla.solve_triangular(Szz, sla.solve_triangular(Szz, Pxz.T, lower=True,
                                                           check_finite=False),
                                 lower=True, trans="T", check_finite=False).T
        nu = y - z
        x = self.model.normalize(self.model.retract(x0, K @ nu))
        Snew = tria(np.hstack([Xc - K @ Zc, K @ SR]))
        e = sla.solve_triangular(Szz, nu, lower=True, check_finite=False)
        return SqrtGaussian(x, Snew), StepDiagnostics(nu, Szz @ Szz.T, float(e @ e),
                                                      min_diag(Snew), {})
