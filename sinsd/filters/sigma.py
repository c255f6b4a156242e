"""Sigma-point Kalman filters: the cubature KF and the unscented KF share everything but the
point set.

With unit points ξᵢ (m, dim) and weights (wᵐ, wᶜ), points Xᵢ = x̂ ⊕ L ξᵢ (L Lᵀ = P), and
deviations taken on the tangent space with ⊖::

    predict:  X⁻ = f(X),  x⁻ = mean(X⁻, wᵐ),  D = X⁻ ⊖ x⁻,  P⁻ = Dᵀ diag(wᶜ) D + G Gᵀ
    update:   points redrawn from (x⁻, P⁻);  Z = h(X),  ẑ = Σ wᵐ Z,
              P_zz = Σ wᶜ (Z − ẑ)(Z − ẑ)ᵀ + R,  P_xz = Σ wᶜ (X ⊖ x⁻)(Z − ẑ)ᵀ,
              K = P_xz P_zz⁻¹,  x = x⁻ ⊕ K ν,  P = P⁻ − K P_zz Kᵀ

CKF (Arasaratnam & Haykin 2009): 2·dim points √dim [I, −I], weights 1/(2·dim).

UKF (Julier & Uhlmann 2000, scaled UT): 2·dim + 1 points at ±√(dim + λ), λ = α²(dim + κ) − dim,
with α = 1, κ = 0, β = 2: λ = 0, so wᵐ₀ = 0, wᶜ₀ = β = 2, wᵢ = 1/(2·dim). No weight is negative,
so P⁻ is a sum of PSD terms; the UKF is the CKF plus a centre point carrying β's
fourth-moment correction (``docs/filters.md`` says why the common α and κ are not used).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla

from sinsd.filters.base import Array, Filter, Gaussian, StepDiagnostics
from sinsd.filters.linalg import min_diag, safe_cholesky, symmetrize
from sinsd.models.base import Measurement, Model


def mean_and_deviations(model: Model, X: Array, w: Array | None = None
                        ) -> tuple[Array, Array]:
    """(x̄, X ⊖ x̄): the model's ``mean_difference`` where it has one (both from one pass),
    else ``mean`` then ``difference``."""
    both = getattr(model, "mean_difference", None)
    if both is not None:
        return both(X, w)
    x = model.mean(X, w)
    return x, model.difference(X, x)


class SigmaPointFilter(Filter):
    """Shared predict/update; subclasses define :meth:`unit_points`."""

    def __init__(self, model: Model) -> None:
        super().__init__(model)
        self._xi, self._wm, self._wc = self.unit_points(model.dim)

    def unit_points(self, dim: int) -> tuple[Array, Array, Array]:
        """(ξ (m, dim), wᵐ (m,), wᶜ (m,))."""
        raise NotImplementedError

    def _points(self, x: Array, L: Array) -> Array:
        return self.model.retract(x, self._xi @ L.T)

    def _factor(self, belief: Gaussian, repairs: dict[str, int]) -> tuple[Array, Array]:
        if belief.L is not None:
            return belief.L, belief.P
        return safe_cholesky(belief.P, repairs)

    def predict(self, belief: Gaussian, dt: float, *, u: object = None,
                rng: np.random.Generator | None = None) -> Gaussian:
        L, _ = self._factor(belief, {})
        Xp = self.model.propagate(self._points(belief.x, L), dt, u)
        x, D = mean_and_deviations(self.model, Xp, self._wm)
        G = self.model.process_noise_factor(belief.x, dt, u)
        P = (D.T * self._wc) @ D + G @ G.T
        return Gaussian(x, P)

    def update(self, belief: Gaussian, y: Array, R: Array, *,
               rng: np.random.Generator | None = None,
               measurement: Measurement | None = None) -> tuple[Gaussian, StepDiagnostics]:
        repairs: dict[str, int] = {}
        P = symmetrize(belief.P, repairs)
        L, P = safe_cholesky(P, repairs)
        X = self._points(belief.x, L)
        Z = (self.model if measurement is None else measurement).observe(X)
        z = self._wm @ Z
        DZ = Z - z
        DX = self.model.difference(X, belief.x)
        Pzz = (DZ.T * self._wc) @ DZ + R
        Pxz = (DX.T * self._wc) @ DZ
        cS = sla.cho_factor(Pzz, lower=True, check_finite=False)
        K = sla.cho_solve(cS, Pxz.T, check_finite=False).T
        nu = y - z
        x = self.model.normalize(self.model.retract(belief.x, K @ nu))
        P = symmetrize(P - K @ Pzz @ K.T, repairs)
        Lp, P = safe_cholesky(P, repairs)
        nis = float(nu @ sla.cho_solve(cS, nu, check_finite=False))
        return Gaussian(x, P, Lp), StepDiagnostics(nu, Pzz, nis, min_diag(Lp), repairs)


class CKF(SigmaPointFilter):
    name = "ckf"

    def unit_points(self, dim: int) -> tuple[Array, Array, Array]:
        e = math.sqrt(dim) * np.eye(dim)
        w = np.full(2 * dim, 1.0 / (2 * dim))
        return np.vstack([e, -e]), w, w


class UKF(SigmaPointFilter):
    name = "ukf"
    alpha = 1.0
    beta = 2.0
    kappa = 0.0

    def unit_points(self, dim: int) -> tuple[Array, Array, Array]:
        lam = self.alpha**2 * (dim + self.kappa) - dim
        e = math.sqrt(dim + lam) * np.eye(dim)
        wi = 1.0 / (2.0 * (dim + lam))
        wm = np.concatenate([[lam / (dim + lam)], np.full(2 * dim, wi)])
        wc = wm.copy()
        wc[0] += 1.0 - self.alpha**2 + self.beta
        return np.vstack([np.zeros(dim), e, -e]), wm, wc
