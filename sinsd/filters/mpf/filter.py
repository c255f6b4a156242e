"""Marginalised (Rao-Blackwellised) particle filter: the "full" MPF of Schön, Gustafsson &
Nordlund (2005), vectorised across particles (docs/mpf.md).

A :class:`~sinsd.filters.mpf.partition.Partition` splits the state into particles xⁿ and a
Kalman filter per particle on xˡ (x̂ˡᵢ, Pᵢ). The observation is affine in xˡ given xⁿ,
y = h(xⁿ, x̂ˡ) + Cᵢ (xˡ − x̂ˡ) + e with Cᵢ = ∂h/∂xˡ; the one-epoch map f is linearised in xˡ
only, per particle, about its KF mean:

    x_{k+1} ≈ f(xⁿᵢ, x̂ˡᵢ) + Jᵢ (xˡ − x̂ˡᵢ) + w,   w ~ N(0, Q_d(xᵢ)),   Jᵢ = ∂f/∂xˡ

**Time update** (Schön et al. eqs. 8–10 with a process-noise cross-covariance Qⁿˡ): particle
i's predicted joint (xⁿ, xˡ)_{k+1} is N(f(xᵢ), Σᵢ), Σᵢ = Jᵢ Pᵢ Jᵢᵀ + Q_dᵢ, plus the attitude
jitter σ_j² |dt| · ¼ Ξ(q̂) Ξ(q̂)ᵀ on each unit-norm group at its predicted q̂, whose block is
then confined to the tangent plane (:mod:`sinsd.filters.mpf.moves`). The predicted belief
keeps the N joint Gaussians (``pending``); the particle part is drawn at the update.

**Measurement update.** (1) Proposal: N(f(xᵢ), Σᵢ) conditioned on y with h linearised at
f(xᵢ); xⁿ is drawn from that conditional q with antithetic normals. (2) The KF conditioned
on the drawn xⁿ: with the Cholesky factor L of Σᵢ ordered [n, l], x̂ˡ = fˡ + Lₗₙ Lₙₙ⁻¹ (xⁿ − fⁿ),
P = Lₗₗ Lₗₗᵀ. (3) Weights: log wᵢ += log N(y; h(xᵢ), Cᵢ Pᵢ Cᵢᵀ + R) + log N(xⁿ; fⁿ, Σₙₙ) −
log q(xⁿ), then the per-particle KF update with y. Resample when ESS < τ N (τ =
``resample_threshold``, ½ by default; on the span-mean variant of the paper model τ = 1 at an
update with a ``Measurement`` such as a GNSS fix, ½ at the span's own reading), then the
moment-matched move to the Gaussian (linear-MMSE) update of the mixture before the update
(predicted, or already updated at the same time) and the
pCN move of the static components (``roughening`` = their h and β; 0 = off). Without an
observation (two predicts in a row) the particle part is drawn from the prior.

**Output**: the mixture mean Σ wᵢ xᵢ and covariance Σ wᵢ[(xᵢ − x̄)(xᵢ − x̄)ᵀ + blkdiag(0, Pᵢ)]
over all n states in the model's order (before resampling); the mean's quaternion
renormalised.

The nav model (:class:`~sinsd.models.nav.NavModel`, a state on a manifold with the epoch's IMU
samples as input ``u``) runs on its own engine, :mod:`sinsd.filters.mpf.nav`, with its own
partition; everything below is the path of the other models.

The general path takes F, G and H from the model's reference methods; a model type declared
in :data:`~sinsd.filters.mpf.structure.STRUCTURES` runs predict and proposal on its own
blocks instead. All particle arrays are batched on axis 0, (N, ·) and (N, k, k).
"""

from __future__ import annotations

import numpy as np

from sinsd.filters.base import Array, Filter, FilterError, StepDiagnostics
from sinsd.filters.linalg import (
    batched_factor,
    batched_symmetrize,
    batched_whiten,
    symmetrize,
)
from sinsd.filters.mpf.belief import (
    Joint,
    MixtureBelief,
    mixture_innovation,
    mixture_moments,
    whitened_kf_update,
)
from sinsd.filters.mpf.moves import (
    AttitudeJitter,
    MomentMatchedMove,
    StaticPCNMove,
    antithetic_normal,
    to_tangent,
)
from sinsd.filters.mpf.nav import NAV_PARTITION, NavEngine
from sinsd.filters.mpf.paper import Proposal
from sinsd.filters.mpf.partition import Partition
from sinsd.filters.mpf.structure import default_partition, structure_for
from sinsd.filters.pf import (
    ESS_FRACTION,
    check_nonneg,
    check_particles,
    check_roughening,
    check_threshold,
    factor_min_diag,
    require_rng,
    resample_due,
)
from sinsd.filters.resampling import (
    effective_sample_size,
    get_resampler,
    normalize_log_weights,
)
from sinsd.models.base import Measurement, Model
from sinsd.models.nav import NavModel
from sinsd.models.paper_span import SpanSinsModel

DEFAULT_PARTICLES = 100
DEFAULT_ROUGHENING = 0.5
DEFAULT_ATTITUDE_JITTER = 1e-2  # rad/√s
# The nav model's engine (docs/mpf.md, "The nav model"): no jitter, a full Liu–West refresh.
NAV_DEFAULT_ROUGHENING = 1.0
NAV_DEFAULT_ATTITUDE_JITTER = 0.0
# The nav engine resamples (and moves) at every update: docs/mpf.md, "Path degeneracy".
NAV_DEFAULT_RESAMPLE_THRESHOLD = 1.0
# The span-mean variant of the paper model (docs/mpf.md, "The span-mean variant's
# defaults"): a small jitter, and a full moment-matched move at every GNSS (or other
# measurement) update, while the span's own reading resamples only when ESS < N/2.
SPAN_DEFAULT_ROUGHENING = 1.0
SPAN_DEFAULT_ATTITUDE_JITTER = 1e-3  # rad/√s
SPAN_DEFAULT_MEASUREMENT_THRESHOLD = 1.0


class MPF(Filter):
    """Marginalised PF; see the module docstring.

    partition: which states are particles; None = the partition of the model's declared
        structure (a model without one must pass it).
    structured: use the model's declared structure when its partition is the one in use
        (False: always the general path, the reference the structure is tested against).
    """

    name = "mpf"

    def __init__(self, model: Model, *, particles: int | None = None,
                 resampling: str = "systematic", roughening: float | None = None,
                 attitude_jitter: float | None = None, partition: Partition | None = None,
                 structured: bool = True, resample_threshold: float | None = None) -> None:
        super().__init__(model)
        self._nav: NavEngine | None = None
        if isinstance(model, NavModel):
            self.resample_threshold = check_threshold(resample_threshold,
                                                      NAV_DEFAULT_RESAMPLE_THRESHOLD)
            self._init_nav(model, particles, resampling, roughening, attitude_jitter,
                           partition)
            return
        self.resample_threshold = check_threshold(resample_threshold, ESS_FRACTION)
        # The threshold at an update with a Measurement (a GNSS fix, a zupt): the same as at
        # the model's own observation unless the span variant's default applies.
        self.measurement_threshold = self.resample_threshold
        if isinstance(model, SpanSinsModel):
            if resample_threshold is None:
                self.measurement_threshold = SPAN_DEFAULT_MEASUREMENT_THRESHOLD
            if roughening is None:
                roughening = SPAN_DEFAULT_ROUGHENING
            if attitude_jitter is None:
                attitude_jitter = SPAN_DEFAULT_ATTITUDE_JITTER
        structure = structure_for(model)
        if partition is None:
            partition = default_partition(model)
            if partition is None:
                raise ValueError(f"mpf: no structure is declared for {type(model).__name__}; "
                                 "pass partition=Partition(...)")
        if partition.n != model.n:
            raise ValueError(f"partition covers {partition.n} states, model has {model.n}")
        self._set_options(particles, resampling, roughening, attitude_jitter)
        self._jitter = AttitudeJitter(self.attitude_jitter)
        self.partition = partition
        self._nl = np.asarray(partition.nonlinear, dtype=np.intp)
        self._li = np.asarray(partition.linear, dtype=np.intp)
        self._perm = np.concatenate([self._nl, self._li])
        st = np.asarray(partition.static, dtype=np.intp)
        pos_n = {int(j): k for k, j in enumerate(partition.nonlinear)}
        unit_pos = tuple(np.array([pos_n[j] for j in g], dtype=np.intp)
                         for g in partition.unit_norm)
        # Each unit-norm group's model indices and all the others (the general predict).
        self._unit_groups = [(gi, np.setdiff1d(np.arange(partition.n), gi)) for gi in
                             (np.asarray(g, dtype=np.intp) for g in partition.unit_norm)]
        self._move = MomentMatchedMove(self.roughening, self._nl, self._li, unit_pos,
                                       model.normalize)
        self._move_static: StaticPCNMove | None = None
        if st.size and self.roughening > 0.0:
            if structure is None:
                raise ValueError("mpf: the static-component move needs the static states' "
                                 "prior, which only a declared model structure provides; pass "
                                 "roughening=0 or a partition without static indices")
            idx, mean, sd = structure.static_prior()
            pos = {int(j): k for k, j in enumerate(idx)}
            if not all(int(j) in pos for j in st):
                raise ValueError("mpf: static indices must be states with a stationary prior")
            sel = np.array([pos[int(j)] for j in st])
            self._move_static = StaticPCNMove(self.roughening, st, mean[sel], sd[sel],
                                              self._li, model.observe, model.observe_jacobian)
        self._structure = (structure if structured and structure is not None
                           and partition == structure.partition else None)

    def _set_options(self, particles: int | None, resampling: str,
                     roughening: float | None, attitude_jitter: float | None) -> None:
        """The options both engines take, validated, with their defaults."""
        self.particles = check_particles(particles, DEFAULT_PARTICLES)
        self.resampling = resampling
        self._resample = get_resampler(resampling)
        self.roughening = (DEFAULT_ROUGHENING if roughening is None
                           else check_roughening(roughening))
        self.attitude_jitter = (DEFAULT_ATTITUDE_JITTER if attitude_jitter is None
                                else check_nonneg("attitude_jitter", attitude_jitter,
                                                  " (rad/√s)"))

    def _init_nav(self, model: NavModel, particles: int | None, resampling: str,
                  roughening: float | None, attitude_jitter: float | None,
                  partition: Partition | None) -> None:
        """The nav model's MPF (:mod:`sinsd.filters.mpf.nav`): its own partition only."""
        if partition is not None and partition != NAV_PARTITION:
            raise ValueError("mpf: the nav model runs with its own partition (particles on "
                             "q; a KF on p, v, s_a, s_g, b_a, b_g) only")
        self.partition = NAV_PARTITION
        self._set_options(particles, resampling,
                          NAV_DEFAULT_ROUGHENING if roughening is None else roughening,
                          NAV_DEFAULT_ATTITUDE_JITTER if attitude_jitter is None
                          else attitude_jitter)
        self._structure = None
        self._nav = NavEngine(model, particles=self.particles, resample=self._resample,
                              roughening=self.roughening, attitude_jitter=self.attitude_jitter,
                              resample_threshold=self.resample_threshold)

    def _ess(self, belief: object) -> float | None:
        return effective_sample_size(np.exp(belief.log_weights))  # type: ignore[attr-defined]

    @property
    def structured(self) -> bool:
        """Whether predict, proposal and update run on the model's declared structure."""
        return self._structure is not None

    def _belief(self, X: Array, P: Array | None, lw: Array, *, pending: bool = False,
                estimate: tuple[Array, Array] | None = None,
                joint: Joint | None = None) -> MixtureBelief:
        return MixtureBelief(X, P, lw, self.partition.linear, pending, estimate,
                             self.model.normalize, joint)

    def _permuted(self, S: Array) -> Array:
        return S[:, self._perm][:, :, self._perm]

    def _draw(self, m: Array, L: Array, eps: Array) -> tuple[Array, Array]:
        """xⁿ = mₙ + Lₙₙ ε, x̂ˡ = mₗ + Lₗₙ ε, P = Lₗₗ Lₗₗᵀ from the factor L of a joint
        Gaussian ordered [n, l] (the Schur complement, PSD by construction)."""
        k = self._nl.size
        X = m.copy()
        X[:, self._nl] += np.einsum("nij,nj->ni", L[:, :k, :k], eps)
        X[:, self._li] += np.einsum("nij,nj->ni", L[:, k:, :k], eps)
        Ll = L[:, k:, k:]
        return X, Ll @ np.swapaxes(Ll, -1, -2)

    def _resolve(self, belief: MixtureBelief, rng: np.random.Generator) -> MixtureBelief:
        """Draw the particle part of a predicted belief from its prior (no observation)."""
        if not belief.pending:
            return belief
        L = batched_factor(self._permuted(belief.P), {})
        eps = antithetic_normal(rng, belief.X.shape[0], self._nl.size)
        X, P = self._draw(belief.X, L, eps)
        self.model.normalize(X)
        return self._belief(X, P, belief.log_weights)

    # ------------------------------------------------------------------ interface
    def initialize(self, x0: Array, P0: Array, *, rng: np.random.Generator | None = None
                   ) -> MixtureBelief:
        rng = require_rng(rng, self.name)
        if self._nav is not None:
            return self._nav.initialize(x0, P0, rng)  # type: ignore[return-value]
        n = self.particles
        P0 = symmetrize(np.asarray(P0, float), {})
        X = np.broadcast_to(np.asarray(x0, float), (n, self.model.n)).copy()
        P = np.broadcast_to(P0, (n, *P0.shape))
        return self._resolve(self._belief(X, P, np.full(n, -np.log(n)), pending=True), rng)

    def predict(self, belief: MixtureBelief, dt: float, *, u: object = None,
                rng: np.random.Generator | None = None) -> MixtureBelief:
        rng = require_rng(rng, self.name)
        if self._nav is not None:
            return self._nav.predict(belief, dt, u, rng)  # type: ignore[arg-type,return-value]
        if u is not None:
            raise ValueError(f"mpf: {type(self.model).__name__} takes no epoch input u")
        belief = self._resolve(belief, rng)  # two predicts in a row: draw without y
        if self._structure is not None:
            out = self._structure.predict(belief.X, belief.P, dt, self._jitter)
            if out is not None:
                return self._belief(out[0], None, belief.log_weights, pending=True,
                                    joint=out[1])
        X = belief.X
        Xp = np.asarray(self.model.propagate(X, dt))
        # One batched call each (the protocol's functions take a batch of states).
        F = np.asarray(self.model.propagate_jacobian(X, dt)[1])
        J = F[:, :, self._li]  # (N, n, l): the map linearised in xˡ only
        G = np.asarray(self.model.process_noise_factor(X, dt))
        Sigma = (J @ belief.P) @ np.swapaxes(J, -1, -2) + G @ np.swapaxes(G, -1, -2)
        for gi, rest in self._unit_groups:
            if self._jitter.active:
                Sigma[:, gi[:, None], gi] += self._jitter.cov(Xp[:, gi], dt)
            Sgg, Srg = to_tangent(Xp[:, gi], Sigma[:, gi[:, None], gi],
                                  Sigma[:, rest[:, None], gi])
            Sigma[:, gi[:, None], gi] = Sgg
            Sigma[:, rest[:, None], gi] = Srg
            Sigma[:, gi[:, None], rest] = np.swapaxes(Srg, -1, -2)
        return self._belief(Xp, Sigma, belief.log_weights, pending=True)

    def update(self, belief: MixtureBelief, y: Array, R: Array, *,
               rng: np.random.Generator | None = None,
               measurement: Measurement | None = None
               ) -> tuple[MixtureBelief, StepDiagnostics]:
        rng = require_rng(rng, self.name)
        if self._nav is not None:
            return self._nav.update(belief, y, R, rng,  # type: ignore[arg-type,return-value]
                                    measurement)
        repairs: dict[str, int] = {}
        y = np.asarray(y, float)
        R = np.asarray(R, float)
        lw = belief.log_weights
        w0 = np.exp(lw)
        sht = None  # Σ Hᵀ per particle, [n, l] order, from the structured proposal
        if belief.pending:
            prop = None
            if (belief.joint is not None and self._structure is not None
                    and measurement is None):
                prop = self._structure.propose(belief.X, belief.joint, y, R, rng, repairs)
            if prop is None:
                prop = self._propose(belief, y, R, rng, repairs, measurement)
            X, P, log_ratio, Yh0, S0, sht = (prop.X, prop.P, prop.log_ratio, prop.Yh, prop.S,
                                             prop.SHt)
        else:
            X, P, log_ratio, Yh0, S0 = belief.X, belief.P, 0.0, None, None
        Yh = self._h(X, measurement)  # (N, p)
        nu = y - Yh
        if self._structure is not None and measurement is None:
            S, LS, Wt = self._structure.whitened_update(X, P, nu, R)
        else:
            C = self._H(X, measurement)[:, :, self._li]  # (N, p, l), exact: affine
            S, LS, Wt = whitened_kf_update(P, C, nu, R)
        e, Ut = Wt[:, :, 0], Wt[:, :, 1:]
        loglik = -0.5 * np.einsum("ni,ni->n", e, e) - np.log(
            np.diagonal(LS, axis1=-2, axis2=-1)).sum(axis=-1)
        # Predictive diagnostics under the predicted weights.
        if Yh0 is None or S0 is None:
            Yh0, S0 = Yh, S
        _, Dy, Smix, innov, nis = mixture_innovation(w0, Yh0, S0, y)
        target = self._target(belief, w0, Dy, Smix, innov, sht, measurement)
        # Per-particle KF update.
        Xu = X.copy()
        Xu[:, self._li] += np.einsum("npl,np->nl", Ut, e)
        Pu = batched_symmetrize(P - np.swapaxes(Ut, -1, -2) @ Ut)
        try:
            lw, w = normalize_log_weights(lw + loglik + log_ratio)
        except ValueError as exc:
            raise FilterError(f"mpf: {exc}") from None
        ess = effective_sample_size(w)
        estimate = mixture_moments(Xu, Pu, w, self.partition.linear, self.model.normalize)
        tau = self.resample_threshold if measurement is None else self.measurement_threshold
        if resample_due(ess, self.particles, tau):
            idx = self._resample(w, rng)
            Pu = Pu[idx]
            lw = np.full(self.particles, -np.log(self.particles))
            Xu = Xu[idx] if target is None else self._move(Xu, Pu, idx, rng, target)
            if self._move_static is not None:
                Xu = self._move_static(Xu, Pu, rng)
        diag = StepDiagnostics(innov, Smix, nis, factor_min_diag(estimate[1]), repairs, ess)
        return self._belief(Xu, Pu, lw, estimate=estimate), diag

    def _h(self, X: Array, measurement: Measurement | None) -> Array:
        """h of every particle (N, p): the model's observation or ``measurement``'s."""
        return (self.model if measurement is None else measurement).observe(X)

    def _H(self, X: Array, measurement: Measurement | None) -> Array:
        """∂h/∂x of every particle (N, p, n): the model's, or ``measurement``'s (its batched
        Jacobian when it has one, else one state at a time). A measurement must be affine
        in the linear states given the particle part for the per-particle KF to be exact."""
        if measurement is None:
            return self.model.observe_jacobian(X)
        try:
            H = np.asarray(measurement.jacobian(X))
        except (ValueError, IndexError, TypeError):
            H = None  # a Jacobian of one state only
        if H is None or H.shape != (X.shape[0], measurement.dim, self.model.dim):
            H = np.stack([measurement.jacobian(x) for x in X])
        return H

    def _target(self, belief: MixtureBelief, w0: Array, Dy: Array, Smix: Array, innov: Array,
                sht: Array | None, measurement: Measurement | None = None
                ) -> tuple[Array, Array] | None:
        """Target moments of the resample-move: the Gaussian (linear-MMSE) update of the
        mixture before the update with its own cross-covariances, mean Σ w₀ᵢ mᵢ + K ν and
        covariance Pxx − K Pxyᵀ, K = Pxy Smix⁻¹; None with the moves off.

        A predicted (pending) belief's components are the joint Gaussians N(mᵢ, Σᵢ); an
        updated one's (a second measurement at the same time, such as a GNSS fix after the
        span's reading) are the particle xⁿᵢ with its KF N(x̂ˡᵢ, Pᵢ), i.e. Σᵢ = blkdiag(0, Pᵢ)
        and Σᵢ Hᵢᵀ = [0; Pᵢ Cᵢᵀ]."""
        if not self.roughening > 0.0:
            return None
        m = belief.X
        Dm = m - w0 @ m
        if not belief.pending:
            li = self._li
            C = self._H(m, measurement)[:, :, li]
            Pxx = (Dm.T * w0) @ Dm
            Pxx[np.ix_(li, li)] += np.tensordot(w0, belief.P, axes=1)
            Pxy = (Dm.T * w0) @ Dy
            Pxy[li] += np.tensordot(w0, belief.P @ np.swapaxes(C, -1, -2), axes=1)
        elif sht is not None:
            assert belief.joint is not None
            Pxx = belief.joint.weighted(w0) + (Dm.T * w0) @ Dm
            sh = np.empty((m.shape[1], sht.shape[2]))
            sh[self._perm] = np.tensordot(w0, sht, axes=1)
            Pxy = sh + (Dm.T * w0) @ Dy
        else:
            Hm = self._H(m, measurement)
            Pxx = np.tensordot(w0, belief.P, axes=1) + (Dm.T * w0) @ Dm
            # (a 3-operand einsum here is ~5× slower than the batched matmul at N = 1000)
            Pxy = (np.tensordot(w0, belief.P @ np.swapaxes(Hm, -1, -2), axes=1)
                   + (Dm.T * w0) @ Dy)
        K = np.linalg.solve(Smix, Pxy.T).T
        Mp = w0 @ m + K @ innov
        Pp = Pxx - K @ Pxy.T
        return Mp, 0.5 * (Pp + Pp.T)

    def _propose(self, belief: MixtureBelief, y: Array, R: Array, rng: np.random.Generator,
                 repairs: dict[str, int], measurement: Measurement | None = None
                 ) -> Proposal:
        """Draw xⁿ from the Gaussian approximation of p(xⁿ_{k+1} | xⁿ_{0:k}, y_{0:k+1}).

        Per particle the predicted joint N(m, Σ) is conditioned on y with h linearised in
        all states at m; xⁿ is drawn from that conditional q, then xˡ is conditioned on xⁿ
        (the Schur complement). Returns the weight factor p(xⁿ | past) / q(xⁿ) (the caller
        multiplies in the exact p(y | xⁿ, past)) and the predictive (ŷ, S) of the joint.
        """
        k = self._nl.size
        m, Sig = belief.X, self._permuted(belief.P)  # [n, l] order
        L = batched_factor(Sig, repairs)
        H = self._H(m, measurement)[:, :, self._perm]  # (N, p, n)
        Yh = self._h(m, measurement)
        SHt = Sig @ np.swapaxes(H, -1, -2)  # (N, n, p)
        S = H @ SHt + R
        LS = np.linalg.cholesky(S)
        # Kₙ = (Σ Hᵀ)ₙ S⁻¹ via the whitened pair (L_S⁻¹ (H Σ)ₙ, L_S⁻¹ ν).
        Bt = np.linalg.solve(LS, np.concatenate([(y - Yh)[:, :, None],
                                                 np.swapaxes(SHt[:, :k], -1, -2)], axis=2))
        e, Bn = Bt[:, :, 0], Bt[:, :, 1:]  # Bn = L_S⁻¹ (H Σ)ₙ, (N, p, k)
        mq = m[:, self._nl] + np.einsum("npk,np->nk", Bn, e)
        Sq = Sig[:, :k, :k] - np.swapaxes(Bn, -1, -2) @ Bn
        Lq = batched_factor(batched_symmetrize(Sq), repairs)
        eps = antithetic_normal(rng, m.shape[0], k)
        xn = mq + np.einsum("nij,nj->ni", Lq, eps)
        zq, logdet_q = batched_whiten(Lq, xn - mq)  # = ε, less its deterministic components
        log_q = -0.5 * np.einsum("ni,ni->n", zq, zq) - logdet_q
        z, logdet_p = batched_whiten(L[:, :k, :k], xn - m[:, self._nl])
        log_p = -0.5 * np.einsum("ni,ni->n", z, z) - logdet_p
        X, P = self._draw(m, L, z)
        self.model.normalize(X)
        return Proposal(X, P, log_p - log_q, Yh, S)
