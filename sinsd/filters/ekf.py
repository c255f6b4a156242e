"""Extended Kalman filter (Sage & Melsa) with analytic Jacobians and the Joseph-form update.

On the model's tangent space (``docs/filters.md``)::

    predict:  x⁻ = f(x),  P⁻ = F P Fᵀ + G Gᵀ       (F: exact Jacobian of the one-epoch map)
    update:   ν = y − h(x⁻),  S = H P⁻ Hᵀ + R,  K = P⁻ Hᵀ S⁻¹,  x = x⁻ ⊕ K ν,
              P = (I − K H) P⁻ (I − K H)ᵀ + K R Kᵀ    (Joseph form: PSD for any K)

A model that declares ``second_order_moments(F, P) → (μ, Q₂)`` (the nav model: the bilinear
part of its error map) gets those terms in the prediction, x⁻ = f(x) ⊕ μ, P⁻ += Q₂.
"""

from __future__ import annotations

from functools import partial

import numpy as np
import scipy.linalg as sla

from sinsd.filters import ekf_nav, ekf_paper
from sinsd.filters.base import Array, Filter, Gaussian, StepDiagnostics
from sinsd.filters.linalg import min_diag, safe_cholesky, symmetrize
from sinsd.models.base import Measurement, Model
from sinsd.models.nav import NavModel
from sinsd.models.paper import SinsModel
from sinsd.models.paper_span import SpanSinsModel


class EKF(Filter):
    name = "ekf"

    def __init__(self, model: Model) -> None:
        super().__init__(model)
        # The paper model's float kernels (same bits as its batched reference, without a
        # batch of one's numpy overhead); any other model through the protocol.
        if type(model) is SinsModel:
            self._F = partial(ekf_paper.propagate_jacobian, model)
            self._H = partial(ekf_paper.observe_jacobian, model)
        elif type(model) is SpanSinsModel:
            self._F = partial(ekf_paper.span_propagate_jacobian, model)
            self._H = partial(ekf_paper.span_observe_jacobian, model)
        else:
            self._F, self._H = model.propagate_jacobian, model.observe_jacobian
        self._second = getattr(model, "second_order_moments", None)
        # The nav model's single-state kernels: one propagation for F and G.
        self._nav = type(model) is NavModel

    def predict(self, belief: Gaussian, dt: float, *, u: object = None,
                rng: np.random.Generator | None = None) -> Gaussian:
        if self._nav:
            x, F, G = ekf_nav.propagate_jacobian_noise(self.model, belief.x, dt, u)
            P = F @ belief.P @ F.T + G @ G.T
            mu, Q2 = ekf_nav.second_order_moments(F, belief.P)
            return Gaussian(ekf_nav.retract(self.model, x, mu), P + Q2)
        x, F = self._F(belief.x, dt, u)
        G = self.model.process_noise_factor(belief.x, dt, u)
        P = F @ belief.P @ F.T + G @ G.T
        if self._second is not None:
            mu, Q2 = self._second(F, belief.P)
            x = self.model.normalize(self.model.retract(x, mu))
            P = P + Q2
        return Gaussian(x, P)

    def update(self, belief: Gaussian, y: Array, R: Array, *,
               rng: np.random.Generator | None = None,
               measurement: Measurement | None = None) -> tuple[Gaussian, StepDiagnostics]:
        repairs: dict[str, int] = {}
        x, P = belief.x, belief.P
        if measurement is None:
            H = self._H(x)
            nu = y - self.model.observe(x)
        else:
            H = measurement.jacobian(x)
            nu = y - measurement.observe(x)
        PHt = P @ H.T
        S = H @ PHt + R
        cS = sla.cho_factor(S, lower=True, check_finite=False)
        K = sla.cho_solve(cS, PHt.T, check_finite=False).T
        IKH = np.eye(self.model.dim) - K @ H
        P = IKH @ P @ IKH.T + K @ R @ K.T
        x = self.model.normalize(self.model.retract(x, K @ nu))
        P = symmetrize(P, repairs)
        L, P = safe_cholesky(P, repairs)
        nis = float(nu @ sla.cho_solve(cS, nu, check_finite=False))
        return Gaussian(x, P, L), StepDiagnostics(nu, S, nis, min_diag(L), repairs)
