"""Bootstrap SIR particle filter (Gordon, Salmond & Smith 1993), on log weights.

Particles go through the shared batched model; the proposal is the prior (the model's own
process-noise sampler), the weight is the observation likelihood:

    predict:  xᵢ⁻ = f(xᵢ, u) ⊕ wᵢ,  wᵢ ~ N(0, Q_d(xᵢ))      (quaternion renormalised per particle)
    update:   log wᵢ += −½ ‖L_R⁻¹ (y − h(xᵢ⁻))‖²,  normalise (log-sum-exp),
              ESS = 1/Σwᵢ²;  resample when ESS < τ N (``resample_threshold`` τ, default ½;
              τ = 1: at every update), then the optional move (roughening or regularisation)

Regularisation (``regularization`` h ∈ [0, 1], Liu & West 2001 kernel shrinkage; on a
manifold state h = 1 and τ = 1 by default, on a vector state none and τ = ½): after
resampling each survivor is moved to x̄ ⊕ (√(1 − h²) (xᵢ ⊖ x̄) + h L εᵢ), εᵢ ~ N(0, I), with
x̄ and L Lᵀ = P the weighted mean and covariance before resampling (x ⊖ x̄ = x − x̄ on a vector
state). The move keeps the cloud's mean and covariance in expectation and renews every
component, where resampling alone duplicates particles that near-noiseless dynamics (constant
sensor errors, a few mm of position noise between fixes) never separate again.

The estimate is the weighted mean and the centred weighted covariance Σ wᵢ (xᵢ − x̄)(xᵢ − x̄)ᵀ,
taken *before* resampling (resampling adds noise, not information); the mean's quaternion is
renormalised; on a manifold state (the nav model, ``dim < n``) the mean is the model's and
the covariance is taken in the tangent space at it, Σ wᵢ (xᵢ ⊖ x̄)(xᵢ ⊖ x̄)ᵀ, the initial draw
and the noise are retracted (x ⊕ w). ``u`` is the epoch's model input (the nav model's
ImuEpoch), passed to the kernels. The ESS reported in the diagnostics is the one before
resampling (a step without an observation reports the unchanged weights' ESS). The
innovation is y − Σ wᵢ h(xᵢ⁻) under the predicted weights, with covariance
Σ wᵢ (h(xᵢ⁻) − ŷ)(h(xᵢ⁻) − ŷ)ᵀ + R.

Particles are stored component-first, ``xt`` of shape (n, N) with one contiguous row per
state component; the model is reached through :mod:`sinsd.filters.pf_kernels` (the model's
fast row-arithmetic kernels where declared, its reference methods otherwise). On the
28-state model the filter collapses (docs/filters.md): the 6-D IMU observation is far
sharper than the one-step prior on a and ω, so ESS ≈ 1 for any affordable N. It is here as
the paper's baseline; :mod:`sinsd.filters.mpf` is the particle filter that works on this
model.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.linalg as sla

from sinsd.filters.base import Array, Filter, FilterError, StepDiagnostics
from sinsd.filters.linalg import safe_cholesky, symmetrize
from sinsd.filters.pf_kernels import kernels_for
from sinsd.filters.resampling import (
    effective_sample_size,
    get_resampler,
    normalize_log_weights,
    roughen,
)
from sinsd.filters.sigma import mean_and_deviations
from sinsd.models.base import Measurement, Model

DEFAULT_PARTICLES = 1000
# Resample when ESS < ESS_FRACTION · N.
ESS_FRACTION = 0.5
# On a manifold state (the nav model): the Liu–West bandwidth and resampling at every
# update (docs/filters.md, "Particle filters on the nav model").
NAV_REGULARIZATION = 1.0
NAV_RESAMPLE_THRESHOLD = 1.0


def require_rng(rng: np.random.Generator | None, name: str) -> np.random.Generator:
    """Particle filters draw; every draw comes from the caller's Generator (determinism)."""
    if rng is None:
        raise ValueError(f"filter {name!r} draws random numbers: pass rng=np.random.Generator")
    return rng


def check_particles(particles: int | None, default: int) -> int:
    n = default if particles is None else particles
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"particles must be a positive integer, got {particles!r}")
    return int(n)


def check_nonneg(name: str, value: float, unit: str = "") -> float:
    """``value`` as a float if it is a finite real number >= 0, else ValueError naming
    ``name`` (``unit`` is added to the message, e.g. " (rad/√s)")."""
    ok = isinstance(value, int | float | np.floating) and not isinstance(value, bool)
    v = float(value) if ok else float("nan")
    if not np.isfinite(v) or v < 0.0:
        raise ValueError(f"{name} must be a finite number >= 0{unit}, got {value!r}")
    return v


def check_roughening(roughening: float | None) -> float:
    return 0.0 if roughening is None else check_nonneg("roughening", roughening)


def check_unit(name: str, value: float) -> float:
    """``value`` as a float in [0, 1], else ValueError naming ``name``."""
    v = check_nonneg(name, value)
    if v > 1.0:
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
    return v


def check_threshold(threshold: float | None, default: float) -> float:
    """The resampling threshold τ (a fraction of N in (0, 1]); None: ``default``."""
    v = default if threshold is None else check_unit("resample_threshold", threshold)
    if v <= 0.0:
        raise ValueError(f"resample_threshold must be a number in (0, 1], got {threshold!r}")
    return v


def resample_due(ess: float, particles: int, threshold: float) -> bool:
    """Resample when ESS < τ N; τ = 1 resamples at every update."""
    return threshold >= 1.0 or ess < threshold * particles


def weighted_moments(xt: Array, w: Array) -> tuple[Array, Array]:
    """Weighted mean (n,) and centred covariance (n, n) of component-first particles."""
    mean = xt @ w
    d = xt - mean[:, None]
    cov = (d * w) @ d.T
    return mean, 0.5 * (cov + cov.T)


def manifold_moments(model: Model, X: Array, w: Array) -> tuple[Array, Array]:
    """Weighted mean x̄ = ``model.mean`` (n,) of particles X (N, n) and their covariance in
    the tangent space at it, Σ wᵢ (xᵢ ⊖ x̄)(xᵢ ⊖ x̄)ᵀ (dim, dim)."""
    mean, D = mean_and_deviations(model, X, w)
    cov = (D.T * w) @ D
    return mean, 0.5 * (cov + cov.T)


def factor_min_diag(P: Array) -> float:
    """Smallest diagonal of a lower factor of P (0 when P is singular, e.g. one survivor)."""
    d2 = np.diagonal(P)
    if not np.all(np.isfinite(P)):
        raise FilterError("covariance has non-finite entries")
    if np.any(d2 <= 0.0):
        return 0.0
    d = np.sqrt(d2)
    try:
        Lc = np.linalg.cholesky(P / np.outer(d, d))
    except np.linalg.LinAlgError:
        return 0.0
    return float(np.min(d * np.diagonal(Lc)))


def innovation_stats(yt: Array, w: Array, y: Array, R: Array
                     ) -> tuple[Array, Array, float]:
    """(ν, S, NIS) of the predictive y ≈ Σ wᵢ δ(h(xᵢ)) ⊕ N(0, R); yt is (p, N)."""
    yhat, S = weighted_moments(yt, w)
    S = S + R
    nu = np.asarray(y, float) - yhat
    cS = sla.cho_factor(S, lower=True, check_finite=False)
    return nu, S, float(nu @ sla.cho_solve(cS, nu, check_finite=False))


class WeightedBelief:
    """What the particle filters' beliefs share: normalised ``log_weights`` (N,), the
    ``estimate`` (mean, cov) an update stored before resampling, the model's ``normalize``
    for a mean computed here, and :meth:`_sample_moments` (the belief's own mean and
    covariance) behind ``mean``/``cov`` when no estimate was stored."""

    log_weights: Array
    estimate: tuple[Array, Array] | None
    normalize: Callable[[Array], Array] | None

    @property
    def weights(self) -> Array:
        return np.exp(self.log_weights)

    def _sample_moments(self) -> tuple[Array, Array]:
        raise NotImplementedError

    @cached_property
    def _moments(self) -> tuple[Array, Array]:
        if self.estimate is not None:
            return self.estimate
        m, P = self._sample_moments()
        return (m if self.normalize is None else self.normalize(m)), P

    @property
    def mean(self) -> Array:
        return self._moments[0]

    @property
    def cov(self) -> Array:
        return self._moments[1]


@dataclass(frozen=True, eq=False)
class ParticleBelief(WeightedBelief):
    """Weighted particles: ``xt`` (n, N) component-first, ``log_weights`` (N,) normalised.

    ``particles`` is the (N, n) view. ``mean``/``cov`` come from ``estimate`` when the
    update stored the pre-resampling estimate, else from the particles.
    """

    xt: Array
    log_weights: Array
    estimate: tuple[Array, Array] | None = field(default=None, repr=False)
    normalize: Callable[[Array], Array] | None = field(default=None, repr=False)
    model: Model | None = field(default=None, repr=False)  # set for a manifold state

    @property
    def particles(self) -> Array:
        return self.xt.T

    def _sample_moments(self) -> tuple[Array, Array]:
        if self.model is not None:
            return manifold_moments(self.model, self.xt.T, self.weights)
        return weighted_moments(self.xt, self.weights)


class PF(Filter):
    """Bootstrap SIR with log weights; see the module docstring."""

    name = "pf"

    def __init__(self, model: Model, *, particles: int | None = None,
                 resampling: str = "systematic", roughening: float | None = None,
                 regularization: float | None = None,
                 resample_threshold: float | None = None) -> None:
        super().__init__(model)
        self.particles = check_particles(particles, DEFAULT_PARTICLES)
        self.resampling = resampling
        self._resample = get_resampler(resampling)
        self.roughening = check_roughening(roughening)
        self._kernels = kernels_for(model)
        # A state on a manifold (dim < n): moments in the tangent space, draws retracted.
        self._manifold = model.dim != model.n
        # Defaults: the nav model (a manifold state) regularises at every update, the paper
        # model keeps the paper's plain SIR.
        h0, tau0 = (NAV_REGULARIZATION, NAV_RESAMPLE_THRESHOLD) if self._manifold \
            else (0.0, ESS_FRACTION)
        self.regularization = check_unit("regularization", h0 if regularization is None
                                         else regularization)
        self.resample_threshold = check_threshold(resample_threshold, tau0)

    def _normalize(self, xt: Array) -> Array:
        self.model.normalize(xt.T)  # in place through the (N, n) view
        return xt

    def _estimate(self, xt: Array, w: Array) -> tuple[Array, Array]:
        if self._manifold:
            return manifold_moments(self.model, xt.T, w)
        m, P = weighted_moments(xt, w)
        return self.model.normalize(m), P

    def _make(self, xt: Array, lw: Array, estimate: tuple[Array, Array] | None = None
              ) -> ParticleBelief:
        return ParticleBelief(xt, lw, estimate, self.model.normalize,
                              self.model if self._manifold else None)

    def _ess(self, belief: object) -> float | None:
        return effective_sample_size(np.exp(belief.log_weights))  # type: ignore[attr-defined]

    def _regularize(self, xt: Array, estimate: tuple[Array, Array],
                    rng: np.random.Generator) -> Array:
        """The Liu–West move of the module docstring on the resampled particles ``xt``."""
        h = self.regularization
        mean, P = estimate
        L, _ = safe_cholesky(symmetrize(P, {}), {})
        eps = rng.standard_normal((self.particles, L.shape[0]))
        if self._manifold:
            D = self.model.difference(xt.T, mean)
            out = self.model.retract(mean, math.sqrt(1.0 - h * h) * D + h * eps @ L.T).T
        else:
            out = (mean[:, None] + math.sqrt(1.0 - h * h) * (xt - mean[:, None])
                   + h * L @ eps.T)
        return self._normalize(np.ascontiguousarray(out))

    # ------------------------------------------------------------------ interface
    def initialize(self, x0: Array, P0: Array, *, rng: np.random.Generator | None = None
                   ) -> ParticleBelief:
        rng = require_rng(rng, self.name)
        L, _ = safe_cholesky(symmetrize(np.asarray(P0, float), {}), {})
        n = L.shape[0]
        if self._manifold:  # x0 ⊕ L ε in the tangent space
            d = L @ rng.standard_normal((n, self.particles))
            xt = self.model.retract(np.asarray(x0, float), d.T).T
        else:
            xt = np.asarray(x0, float)[:, None] + L @ rng.standard_normal((n, self.particles))
        xt = self._normalize(np.ascontiguousarray(xt))
        lw = np.full(self.particles, -np.log(self.particles))
        return self._make(xt, lw)

    def predict(self, belief: ParticleBelief, dt: float, *, u: object = None,
                rng: np.random.Generator | None = None) -> ParticleBelief:
        rng = require_rng(rng, self.name)
        # f(x) + w (f(x) ⊕ w on a manifold), Q_d evaluated at the pre-propagation particle.
        out = self._kernels.predict(belief.xt, dt, rng, u)
        return self._make(self._normalize(out), belief.log_weights)

    def update(self, belief: ParticleBelief, y: Array, R: Array, *,
               rng: np.random.Generator | None = None,
               measurement: Measurement | None = None
               ) -> tuple[ParticleBelief, StepDiagnostics]:
        rng = require_rng(rng, self.name)
        xt, lw = belief.xt, belief.log_weights
        yt = (self._kernels.observe(xt) if measurement is None
              else np.ascontiguousarray(np.asarray(measurement.observe(xt.T)).T))
        w_prior = np.exp(lw)
        nu, S, nis = innovation_stats(yt, w_prior, y, R)
        LR = np.linalg.cholesky(np.asarray(R, float))
        e = sla.solve_triangular(LR, np.asarray(y, float)[:, None] - yt, lower=True,
                                 check_finite=False)
        loglik = -0.5 * np.einsum("ij,ij->j", e, e)
        try:
            lw, w = normalize_log_weights(lw + loglik)
        except ValueError as exc:
            raise FilterError(f"pf: {exc}") from None
        ess = effective_sample_size(w)
        estimate = self._estimate(xt, w)
        if resample_due(ess, self.particles, self.resample_threshold):
            idx = self._resample(w, rng)
            xt = np.take(xt, idx, axis=1)
            if self.regularization > 0.0:
                xt = self._regularize(xt, estimate, rng)
            if self.roughening > 0.0:
                xt = self._normalize(roughen(xt, rng, self.roughening, axis=1))
            lw = np.full(self.particles, -np.log(self.particles))
        diag = StepDiagnostics(nu, S, nis, factor_min_diag(estimate[1]), {}, ess)
        return self._make(xt, lw, estimate), diag
