"""Marginalised (Rao-Blackwellised) particle filter: the "full" MPF of Schön, Gustafsson &
Nordlund (2005), vectorised across particles.

Partition (a parameter, :class:`Partition`; SPEC §3 for the 28-state model)::

    xⁿ = (Q, s_a, s_ω)                 particles
    xˡ = (r, v, a, ω, b_a, b_ω)        a Kalman filter per particle: x̂ˡᵢ, Pᵢ

Given xⁿ the observation is affine in xˡ (a, ω enter multiplied by (I + S), the biases
additively, the Earth-rate term C(Q)ᵀω_ie depends on Q only), so ``y = h(xⁿ, x̂ˡ) + Cᵢ (xˡ − x̂ˡ)
+ e`` holds exactly with Cᵢ = ∂h/∂xˡ. The dynamics couple the parts both ways (v̇ = C(Q) a,
Q̇ = ½ Ξ(Q) ω: Aⁿ ≠ 0, the "full" case); the one-epoch map f (the model's RK4) is linearised
in xˡ only, per particle, about its KF mean (the particle part enters exactly):

    x_{k+1} ≈ f(xⁿᵢ, x̂ˡᵢ) + Jᵢ (xˡ − x̂ˡᵢ) + w,   w ~ N(0, Q_d(xᵢ)),   Jᵢ = ∂f/∂xˡ

**Time update** (Schön et al. eqs. 8–10, with the process-noise cross-covariance Qⁿˡ that
this model has: ω's random walk drives both ω and Q): per particle the predicted joint
(xⁿ, xˡ)_{k+1} is Gaussian, mean f(xᵢ), covariance Σᵢ = Jᵢ Pᵢ Jᵢᵀ + Q_dᵢ. The predicted belief
keeps these N joint Gaussians (``pending``); the particle part is drawn at the update,
where y_{k+1} is known.

**Attitude in the time update: tangent-plane projection and jitter.** Drawing Q from the
predicted Gaussian and conditioning each KF on the draw makes the attitude path a
measurement of ω (Q̇ = ½ Ξ(Q) ω). Two parts of that "measurement" are artefacts:

* *The radial direction.* A process noise mapped into Q with Ξ at the start of the epoch
  has no variance along q_k, while the predicted mean has turned to f(q_k); a nearly
  noiseless direction that is not the radial one of f(q_k) has a component sin(|ω|dt/2)
  along the rotation's tangent, so conditioning on the drawn Q measures that rate
  component. The model maps its ω-chain noise that way (alone a small effect: each KF's
  ω_z/ω_x SD 0.96 on circle), and a jitter mapped at q_k (below) made it large: ω_z pinned
  to ~1e-3 rad/s (b_ω,z to ~6e-4) against ~2.3e-3 on x and y, ratio 0.44. So the jitter is
  mapped at the predicted quaternion, and every unit-norm group's predicted covariance is
  confined to the tangent plane at its predicted mean q̂ (T = I − q̂q̂ᵀ):
  Σ_QQ ← T Σ_QQ T + (q̂ᵀ Σ_QQ q̂) q̂q̂ᵀ, Σ_ℓQ ← Σ_ℓQ T (radial variance kept, its
  correlations dropped; the draw's radial part is removed by the normalisation anyway).
  With it the ratio is 1.00 whichever quaternion the jitter uses.
* *The precision of the path.* Even in the tangent plane the only attitude noise is the
  integrated rate random walk (√(q_ω/3) ≈ 5.8e-4 rad per 1-s epoch), so each attitude draw
  pins that epoch's mean rate to ~5e-4 rad/s, much finer than one gyro reading (3.75e-3):
  ω, and through ω + b_ω the gyro bias, become particle states in effect (particles' ω means
  spread 3e-3 while each KF's ω SD is 5e-4) and the gyro readings then reweight the attitude
  paths (log-weight SD 0.7 per epoch, > 99 % from the gyro channel). ``attitude_jitter``
  σ_j (rad/√s, default 1e-2) adds a rotation-vector random walk to the particles' attitude
  in the time update, Σ_QQ += σ_j² |dt| · ¼ Ξ(q̂) Ξ(q̂)ᵀ at the predicted q̂ — roughening
  in Gordon et al.'s sense, put where the per-particle KF sees it, so it is propagated into
  every KF's r, v covariance (not a cosmetic inflation of the output). It loosens the
  attitude→rate pinning to σ_j and costs σ_j √t of extra attitude SD (0.077 rad at 60 s
  against the 0.18 rad the gyro bias produces, i.e. the mixture is slightly conservative;
  ``attitude_jitter=0`` is off).

Measured (N = 100, 10 runs × 60 epochs per scenario, median SD across particles of one
epoch's log-weight increment): plain 0.57 (circle) / 0.58 (accel); projection alone 0.57 /
0.59; jitter alone 0.23 / 0.13; both 0.13 / 0.13. Resamplings per 60-s run fell from 17.7 to
0.8 / 0.7 (median ESS before resampling 61 → 71 / 72), so the resample-moves below now
act rarely.

**Antithetic draws.** Every draw of the particle part (the proposal below, and the prior
draw when two predicts come in a row) takes its standard normals in antithetic pairs,
ε for particle i and −ε for particle i + ⌈N/2⌉ (Hammersley & Morton 1956): each particle's
draw is still exactly N(0, I), so its weight is unchanged, while the draws' contribution
to the cloud's mean cancels to first order. Measured effect on four 100-run sets (RMSE
ratio to sckf without → with): circle 1.050 → 1.010, 1.021 → 1.013, 1.002 → 1.017 and, on
``sinsd study``'s default seeds, 1.032 → 1.043; accel 1.012 → 1.006, 1.028 → 1.000,
1.015 → 1.017, 1.000 → 1.014. The means improve by 0.5 % (circle 1.026 → 1.021, accel
1.014 → 1.009) and the worst set from 1.050 to 1.043: a small gain, inside the sets'
±0.03 noise. ANEES moved by at most 0.6.

**Measurement update.** (1) Proposal: per particle, N(f(xᵢ), Σᵢ) is conditioned on y with
h linearised at f(xᵢ) (h is affine in xˡ; in xⁿ only s·a, s·ω and the Earth-rate term are
nonlinear), and xⁿ_{k+1} is drawn from that conditional q — the bootstrap choice
p(xⁿ_{k+1} | xⁿ_{0:k}, y_{0:k}) of Schön et al. wasted most particles here (ESS fell to ~30 %
in one step). (2) The KF "measurement update" with the drawn particle: with the Cholesky
factor L of Σᵢ ordered [n, l], x̂ˡ = fˡ + Lₗₙ Lₙₙ⁻¹(xⁿ − fⁿ), P = Lₗₗ Lₗₗᵀ (the Schur complement
Σₗₗ − Σₗₙ Σₙₙ⁻¹ Σₙₗ, PSD by construction). (3) Weights (eqs. 6–7 with the proposal
correction): log wᵢ += log N(y; h(xᵢ), Cᵢ Pᵢ Cᵢᵀ + R) + log N(xⁿ; fⁿ, Σₙₙ) − log q(xⁿ), then the
per-particle KF update with y. ESS before resampling is reported; resample when ESS < N/2.
Without an observation (two predicts in a row) the particle part is drawn from the prior.

**Resample-move 1: moment-matched Gaussian regularisation (all of xⁿ, and the KF means).**
At N = 100 the plain MPF degenerates on this model: each attitude draw pins the mean rate
of its interval to ~5e-4 rad/s (the Q process noise), finer than the next few gyro
readings (3.75e-3) can confirm, so those readings reweight the attitude paths (log-weight
SD ≈ 0.65 per epoch, almost all from the gyro channel; ESS × ~0.75 per epoch) and
resampling every 2–3 epochs makes the cloud's yaw/gyro-bias/scale-factor moments random-
walk (20 runs, 60 s: RMSE 1.15–1.17 × sckf's, ANEES 261–411 against 27). A moment-
preserving kernel (Liu–West) only preserves the *drifted* moments, so the kernel here is
fitted to a less noisy target: the Gaussian (linear-MMSE) update of the predicted mixture
— mean Σ w₀ᵢ mᵢ, covariance Σ w₀ᵢ[Σᵢ + (mᵢ − m̄)(…)ᵀ], cross-covariance with y from the
particles' own Σᵢ Hᵢᵀ and prediction spread, with y — computed at every update with
a pending belief. After resampling, survivors are moved so that the equal-weight mixture
has exactly that mean and covariance:
  xⁿ: whitened by the target (in the quaternion's tangent plane at the normalised mean;
      the radial direction only carries normalisation), shrunk and jittered,
      z' = √(1 − h²) z + h ε with h = ``roughening``, then affinely re-whitened so the set
      has exactly zero mean and unit covariance (variance-preserving by construction);
  x̂ˡ: the target's regression on xⁿ, E[xˡ] + B (xⁿ' − E[xⁿ]), B = Π_ln Π_nn⁺, plus each
      survivor's residual recoloured to the target's conditional covariance less the mean
      KF covariance (clamped PSD); Pᵢ unchanged.
It is an approximation (no Metropolis–Hastings correction, as for any regularised PF):
it replaces the MC-noisy moments of the cloud by those of a Gaussian update at each
resampling, and keeps the per-particle KFs, weights and shape between resamplings.

**Resample-move 2: near-static components (s_a, s_ω), a prior-reversible (pCN) move after
resampling.** The scale factors drift by ~3e-5 per epoch (τ = 3 h) against a prior SD of
2e-3, so their particle values never renew and (y pins (1 + s)a + b, not s) the data say
almost nothing about them; the moment target above still lets their spread and mean
wander (spurious sample correlations at N = 100: s-block NEES ≈ 3–5 × its dimension
without this move). After each resampling they take a preconditioned Crank–Nicolson step
that is reversible with respect to their Gauss–Markov stationary prior N(s̄, σ²)
(``model.gauss_markov_prior``):

    s' = s̄ + a (s − s̄) + β σ ε,   a = √(1 − β²),   β = ``roughening`` (default 0.5)

— the same AR(1) form as the model's own s dynamics, with a shorter effective correlation
time. It is accepted without a Metropolis–Hastings test (the exact acceptance would need
each particle's likelihood of the whole history as a function of s), so it pulls the
s-cloud toward its prior at rate β² per resampling: biased toward the prior by O(β²) if
the data did inform s. Each particle's KF mean is shifted by the minimum-P-norm Δ with
C'ᵢ Δ = h(xᵢ) − h(x'ᵢ), which keeps its predicted observation. ``roughening=0`` disables
both moves (the plain Schön et al. MPF; the exactness tests use it).

**Measured (60 s, common random numbers, N = 100; RMSE ratio to sckf's with its paired-
bootstrap 95 % interval, final-epoch ANEES over 27 error dimensions; issue 4 asks for a
ratio <= 1.05 and ANEES in [13.5, 54])**, defaults (jitter 1e-2 at the predicted
quaternion, antithetic draws, roughening 0.5), three 100-run seed sets:

=========  ==========================  ==========================
seeds      accel                       circle
=========  ==========================  ==========================
1000 + r   1.006 [0.992, 1.023] / 26.5  1.010 [0.990, 1.031] / 25.1
5000 + r   1.000 [0.978, 1.024] / 25.3  1.013 [0.980, 1.052] / 25.4
9000 + r   1.017 [1.000, 1.036] / 23.4  1.017 [0.993, 1.044] / 23.1
study      1.014 / 23.9                 1.043 / 24.1
=========  ==========================  ==========================

("study" is ``sinsd study``'s default seed 20110624; its table gives no paired interval.)
sckf's ANEES on the same runs: 44–48 (accel), 25–29 (circle). The jitter was chosen on the
1000 and 5000 sets (before the antithetic draws, with the jitter mapped at q_k) from
{0, 3e-3, 5e-3, 7e-3, 1e-2, 1.5e-2, 2e-2}: seeds 1000 circle 1.047 / 27.0 at 7e-3,
1.040 / 25.5 at 1e-2, 1.051 / 23.2 at 1.5e-2; seeds 5000 circle 1.056 / 31.2 at 5e-3,
1.018 / 25.3 at 1e-2; with the projection alone (no jitter) 1.184 / 99.6, with the jitter
alone 1.087 / 37.8 (5e-3) and 1.203 / 30.1 (2e-2). Before any of this (roughening 0.5
only) the seeds-1000 set gave accel 1.060 / 123, circle 1.095 / 103. Each ratio is one
draw of a noisy statistic (its interval is about ±0.03); the ANEES figures are stable to
±2. At N = 1000 (30 runs, circle, seeds 5000) the ratio is 1.016
[1.002, 1.031] with ANEES 20.3 — no better than N = 100 on the same runs (1.006 / 25.6):
the jitter, tuned for N = 100, makes the larger cloud more conservative than it needs.
The incremental weights equal the exact (linearised) Gaussian predictive
log p(y | xⁿ_{0:k}, y_{0:k}) of each particle to 5e-5, checked against a 4·10⁴-sample
nonlinear predictive.

**Output**: the mixture mean Σ wᵢ xᵢ and covariance Σ wᵢ[(xᵢ − x̄)(xᵢ − x̄)ᵀ + blkdiag(0, Pᵢ)] over
all n states in the model's order (before resampling); the mean's quaternion renormalised.

All particle arrays are batched on axis 0, (N, ·) and (N, k, k); no Python loop over
particles. What the model must offer is :class:`ConditionallyLinearModel`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Protocol

import numpy as np

from sinsd import quat
from sinsd.filters.base import Array, Filter, FilterError, StepDiagnostics
from sinsd.filters.linalg import EIG_FLOOR, symmetrize
from sinsd.filters.pf import (
    ESS_FRACTION,
    check_nonneg,
    check_particles,
    check_roughening,
    factor_min_diag,
    require_rng,
)
from sinsd.filters.resampling import (
    effective_sample_size,
    get_resampler,
    normalize_log_weights,
)
from sinsd.state import BA, BW, SA, SW, A, Q, R, V, W

DEFAULT_PARTICLES = 100
DEFAULT_ROUGHENING = 0.5
DEFAULT_ATTITUDE_JITTER = 1e-2  # rad/√s
_MOVE_REL_FLOOR = 1e-10


class ConditionallyLinearModel(Protocol):
    """What the MPF needs of a model (``SinsModel`` provides all of it)."""

    n: int

    def propagate_jacobian_batch(self, X: Array, dt: float) -> tuple[Array, Array]: ...
    def process_noise_factor_batch(self, X: Array, dt: float) -> Array: ...
    def observe(self, x: Array) -> Array: ...
    def observe_jacobian(self, x: Array) -> Array: ...
    def normalize(self, x: Array) -> Array: ...


def _indices(*blocks: slice) -> tuple[int, ...]:
    return tuple(i for b in blocks for i in range(b.start, b.stop))


@dataclass(frozen=True)
class Partition:
    """Which state indices are particles (``nonlinear``) and which a per-particle KF
    (``linear``); ``static`` ⊂ ``nonlinear`` are the near-static ones that get the move."""

    nonlinear: tuple[int, ...]
    linear: tuple[int, ...]
    static: tuple[int, ...] = ()
    unit_norm: tuple[tuple[int, ...], ...] = ()

    def __post_init__(self) -> None:
        both = set(self.nonlinear) | set(self.linear)
        if set(self.nonlinear) & set(self.linear) or len(both) != len(self.nonlinear) + len(
                self.linear):
            raise ValueError("partition: nonlinear and linear indices must be disjoint")
        if not set(self.static) <= set(self.nonlinear):
            raise ValueError("partition: static indices must be nonlinear (particle) indices")

    @property
    def n(self) -> int:
        return len(self.nonlinear) + len(self.linear)


SINS_PARTITION = Partition(nonlinear=_indices(Q, SA, SW), linear=_indices(R, V, A, W, BA, BW),
                           static=_indices(SA, SW), unit_norm=(_indices(Q),))


@dataclass(frozen=True, eq=False)
class MixtureBelief:
    """A weighted mixture over N particles, ``log_weights`` (N,) normalised.

    Drawn (``pending`` False): ``X`` (N, n) holds each particle's xⁿ and KF mean x̂ˡ, ``P``
    (N, l, l) the KF covariances over ``linear``. Predicted (``pending`` True): particle i
    is the joint Gaussian N(X[i], P[i]) over all n states (model order); its xⁿ is drawn at
    the next update, where the observation can shape the proposal.
    """

    X: Array
    P_: Array | None
    log_weights: Array
    linear: tuple[int, ...]
    pending: bool = False
    estimate: tuple[Array, Array] | None = field(default=None, repr=False)
    normalize: Callable[[Array], Array] | None = field(default=None, repr=False)
    joint: SinsJoint | None = field(default=None, repr=False)

    @cached_property
    def P(self) -> Array:
        """(N, l, l) KF covariances, or (N, n, n) joint covariances when pending (formed
        from ``joint`` on first use if the structured path left them in blocks)."""
        if self.P_ is not None:
            return self.P_
        assert self.joint is not None
        return self.joint.full()

    @property
    def weights(self) -> Array:
        return np.exp(self.log_weights)

    @cached_property
    def _moments(self) -> tuple[Array, Array]:
        if self.estimate is not None:
            return self.estimate
        return mixture_moments(self.X, self.P, self.weights, None if self.pending else
                               self.linear, self.normalize)

    @property
    def mean(self) -> Array:
        return self._moments[0]

    @property
    def cov(self) -> Array:
        return self._moments[1]


# Positions inside xˡ = (r, v, a, ω, b_a, b_ω) and xⁿ = (Q, s_a, s_ω) of SINS_PARTITION.
_LA, _LW, _LBA, _LBW = slice(6, 9), slice(9, 12), slice(12, 15), slice(15, 18)


@dataclass(frozen=True, eq=False)
class SinsJoint:
    """The predicted joint covariance Σ of each particle on the 28-state model with
    SINS_PARTITION, in blocks: [[Σ_QQ, 0, Σ_Qℓ], [0, diag(σ²_s), 0], [Σ_ℓQ, 0, Σ_ℓℓ]] over
    (Q, s, xˡ). The zeros are structure: in one epoch s is touched only by its own
    Gauss–Markov noise (F and G have no s–other entries), and xˡ is what J multiplies."""

    SQQ: Array  # (N, 4, 4)
    SlQ: Array  # (N, 18, 4)
    Sll: Array  # (N, 18, 18)
    s_var: Array  # (6,)
    nl: Array
    li: Array
    n: int

    def full(self) -> Array:
        """Σ (N, n, n) in the model's order."""
        N = self.Sll.shape[0]
        out = np.zeros((N, self.n, self.n))
        q, s, li = self.nl[:4], self.nl[4:], self.li
        out[:, q[:, None], q] = self.SQQ
        out[:, li[:, None], q] = self.SlQ
        out[:, q[:, None], li] = np.swapaxes(self.SlQ, -1, -2)
        out[:, li[:, None], li] = self.Sll
        out[:, s, s] = self.s_var
        return out

    def weighted(self, w: Array) -> Array:
        """Σ wᵢ Σᵢ (n, n) in the model's order."""
        out = np.zeros((self.n, self.n))
        q, s, li = self.nl[:4], self.nl[4:], self.li
        lq = np.tensordot(w, self.SlQ, axes=1)
        out[np.ix_(q, q)] = np.tensordot(w, self.SQQ, axes=1)
        out[np.ix_(li, q)] = lq
        out[np.ix_(q, li)] = lq.T
        out[np.ix_(li, li)] = np.tensordot(w, self.Sll, axes=1)
        out[s, s] = self.s_var * w.sum()
        return out


def _forward(L: Array, B: Array) -> Array:
    """L⁻¹ B for batched lower-triangular L (N, k, k) and B (N, k, m), by forward
    substitution written over the k rows (numpy has no batched triangular solve, and
    ``np.linalg.solve``'s LU costs ~5× more at k = 6)."""
    k = L.shape[-1]
    Z = np.empty_like(B)
    for i in range(k):
        r = B[:, i]
        if i:
            r = r - np.matmul(L[:, i:i + 1, :i], Z[:, :i])[:, 0]
        Z[:, i] = r / L[:, i, i, None]
    return Z


def _ht(M: Array, da: Array, dw: Array) -> Array:
    """M Cᵀ for M (N, k, 18) over xˡ and C = ∂h/∂xˡ of the SINS model (diagonal in a, ω
    with 1 + s, identity in b_a, b_ω): (N, k, 6)."""
    out = np.empty((*M.shape[:-1], 6))
    out[..., :3] = M[..., _LA] * da[:, None, :] + M[..., _LBA]
    out[..., 3:] = M[..., _LW] * dw[:, None, :] + M[..., _LBW]
    return out


def _h(M: Array, da: Array, dw: Array) -> Array:
    """C M for M (N, 18, k): (N, 6, k)."""
    out = np.empty((M.shape[0], 6, M.shape[-1]))
    out[:, :3] = M[:, _LA] * da[:, :, None] + M[:, _LBA]
    out[:, 3:] = M[:, _LW] * dw[:, :, None] + M[:, _LBW]
    return out


def mixture_moments(X: Array, P: Array, w: Array, linear: tuple[int, ...] | None,
                    normalize: Callable[[Array], Array] | None) -> tuple[Array, Array]:
    """Mean and covariance of Σ wᵢ N(xᵢ, Pᵢ) with Pᵢ over ``linear`` (None: all states),
    centred sums."""
    m = w @ X
    D = X - m
    cov = (D.T * w) @ D
    if linear is None:
        cov += np.tensordot(w, P, axes=1)
    else:
        li = np.asarray(linear)
        cov[np.ix_(li, li)] += np.tensordot(w, P, axes=1)
    cov = 0.5 * (cov + cov.T)
    return (m if normalize is None else normalize(m)), cov


def batched_factor(S: Array, repairs: dict[str, int]) -> Array:
    """Lower factors L (N, k, k) of PSD matrices S (N, k, k), on the correlation matrices.

    A zero-variance component (a deterministic one) gets a zero row and column in L. If a
    Cholesky fails, the correlation matrices' eigenvalues are clamped to ``EIG_FLOOR`` and
    a ``jitter`` repair is counted per repaired matrix.
    """
    if not np.all(np.isfinite(S)):
        raise FilterError("mpf: covariance has non-finite entries")
    k = S.shape[-1]
    d2 = np.diagonal(S, axis1=-2, axis2=-1)
    if np.any(d2 < 0.0):
        raise FilterError("mpf: covariance has a negative diagonal")
    d = np.sqrt(d2)
    zero = d == 0.0
    ds = np.where(zero, 1.0, d)
    C = S / (ds[..., :, None] * ds[..., None, :])
    if zero.any():
        C = np.where(zero[..., :, None] | zero[..., None, :], 0.0, C)
        ii = np.arange(k)
        C[..., ii, ii] = np.where(zero, 1.0, C[..., ii, ii])
    try:
        Lc = np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        lam, V = np.linalg.eigh(0.5 * (C + np.swapaxes(C, -1, -2)))
        bad = lam.min(axis=-1) < EIG_FLOOR
        repairs["jitter"] = repairs.get("jitter", 0) + int(bad.sum())
        lam = np.maximum(lam, EIG_FLOOR)
        C = (V * lam[..., None, :]) @ np.swapaxes(V, -1, -2)
        Lc = np.linalg.cholesky(C)
    return d[..., :, None] * Lc


def _whiten(L: Array, r: Array) -> tuple[Array, Array]:
    """(z, log det L) with L z = r for batched lower factors that may have zero rows
    (deterministic components: their residual is 0 and they are left out of log det)."""
    diag = np.diagonal(L, axis1=-2, axis2=-1)
    zero = diag == 0.0
    if zero.any():
        L = L.copy()
        ii = np.arange(L.shape[-1])
        L[..., ii, ii] = np.where(zero, 1.0, diag)
    z = np.linalg.solve(L, r[..., None])[..., 0]
    logdet = np.log(np.where(zero, 1.0, diag)).sum(axis=-1)
    return z, logdet


class MPF(Filter):
    """Marginalised PF; see the module docstring."""

    name = "mpf"

    def __init__(self, model: ConditionallyLinearModel, *, particles: int | None = None,
                 resampling: str = "systematic", roughening: float | None = None,
                 attitude_jitter: float | None = None,
                 partition: Partition = SINS_PARTITION) -> None:
        super().__init__(model)  # type: ignore[arg-type]
        if partition.n != model.n:
            raise ValueError(f"partition covers {partition.n} states, model has {model.n}")
        self.particles = check_particles(particles, DEFAULT_PARTICLES)
        self.resampling = resampling
        self._resample = get_resampler(resampling)
        self.roughening = (DEFAULT_ROUGHENING if roughening is None
                           else check_roughening(roughening))
        self.attitude_jitter = (DEFAULT_ATTITUDE_JITTER if attitude_jitter is None
                                else check_nonneg("attitude_jitter", attitude_jitter,
                                                  " (rad/√s)"))
        self.partition = partition
        self._nl = np.asarray(partition.nonlinear, dtype=np.intp)
        self._li = np.asarray(partition.linear, dtype=np.intp)
        self._perm = np.concatenate([self._nl, self._li])
        self._st = np.asarray(partition.static, dtype=np.intp)
        pos_n = {int(j): k for k, j in enumerate(partition.nonlinear)}
        self._unit_pos = [np.array([pos_n[j] for j in g], dtype=np.intp)
                          for g in partition.unit_norm]
        # Each unit-norm group's model indices and all the others (the general predict).
        self._unit_groups = [(gi, np.setdiff1d(np.arange(partition.n), gi)) for gi in
                             (np.asarray(g, dtype=np.intp) for g in partition.unit_norm)]
        self._st_mean = self._st_sd = np.zeros(0)
        if self._st.size and self.roughening > 0.0:
            prior = getattr(model, "gauss_markov_prior", None)
            if prior is None:
                raise ValueError("mpf: the static-component move needs model.gauss_markov_prior"
                                 "(); pass roughening=0 or a partition without static indices")
            idx, mean, sd = prior()
            pos = {int(j): k for k, j in enumerate(idx)}
            if not all(int(j) in pos for j in self._st):
                raise ValueError("mpf: static indices must be Gauss–Markov states")
            sel = np.array([pos[int(j)] for j in self._st])
            self._st_mean, self._st_sd = mean[sel], sd[sel]
        # The structured path (SinsJoint blocks, sparse C, triangular solves written out)
        # when the model is the SINS model with its partition; the general one otherwise.
        self._structured = partition == SINS_PARTITION and all(
            hasattr(model, a) for a in ("propagate_tangent_blocks", "observe_blocks",
                                        "process_noise_terms"))

    def _belief(self, X: Array, P: Array | None, lw: Array, *, pending: bool = False,
                estimate: tuple[Array, Array] | None = None,
                joint: SinsJoint | None = None) -> MixtureBelief:
        return MixtureBelief(X, P, lw, self.partition.linear, pending, estimate,
                             self.model.normalize, joint)

    def _permuted(self, S: Array) -> Array:
        return S[:, self._perm][:, :, self._perm]

    def _draw(self, m: Array, L: Array, eps: Array) -> tuple[Array, Array, Array]:
        """xⁿ = mₙ + Lₙₙ ε, x̂ˡ = mₗ + Lₗₙ ε, P = Lₗₗ Lₗₗᵀ from the factor L of a joint
        Gaussian ordered [n, l] (the Schur complement, PSD by construction)."""
        k = self._nl.size
        X = m.copy()
        X[:, self._nl] += np.einsum("nij,nj->ni", L[:, :k, :k], eps)
        X[:, self._li] += np.einsum("nij,nj->ni", L[:, k:, :k], eps)
        Ll = L[:, k:, k:]
        return X, Ll @ np.swapaxes(Ll, -1, -2), eps

    def _resolve(self, belief: MixtureBelief, rng: np.random.Generator) -> MixtureBelief:
        """Draw the particle part of a predicted belief from its prior (no observation)."""
        if not belief.pending:
            return belief
        L = batched_factor(self._permuted(belief.P), {})
        eps = antithetic_normal(rng, belief.X.shape[0], self._nl.size)
        X, P, _ = self._draw(belief.X, L, eps)
        self.model.normalize(X)
        return self._belief(X, P, belief.log_weights)

    # ------------------------------------------------------------------ interface
    def initialize(self, x0: Array, P0: Array, *, rng: np.random.Generator | None = None
                   ) -> MixtureBelief:
        rng = require_rng(rng, self.name)
        n = self.particles
        P0 = symmetrize(np.asarray(P0, float), {})
        X = np.broadcast_to(np.asarray(x0, float), (n, self.model.n)).copy()
        P = np.broadcast_to(P0, (n, *P0.shape))
        return self._resolve(self._belief(X, P, np.full(n, -np.log(n)), pending=True), rng)

    def predict(self, belief: MixtureBelief, dt: float, *,
                rng: np.random.Generator | None = None) -> MixtureBelief:
        rng = require_rng(rng, self.name)
        belief = self._resolve(belief, rng)  # two predicts in a row: draw without y
        if self._structured:
            out = self._predict_sins(belief, dt)
            if out is not None:
                return out
        X = belief.X
        Xp, F = self.model.propagate_jacobian_batch(X, dt)
        J = F[:, :, self._li]  # (N, n, l): the map linearised in xˡ only
        G = self.model.process_noise_factor_batch(X, dt)
        Sigma = (J @ belief.P) @ np.swapaxes(J, -1, -2) + G @ np.swapaxes(G, -1, -2)
        for gi, rest in self._unit_groups:
            if self.attitude_jitter > 0.0:
                Sigma[:, gi[:, None], gi] += self._jitter_cov(Xp[:, gi], dt)
            Sgg, Srg = _to_tangent(Xp[:, gi], Sigma[:, gi[:, None], gi],
                                   Sigma[:, rest[:, None], gi])
            Sigma[:, gi[:, None], gi] = Sgg
            Sigma[:, rest[:, None], gi] = Srg
            Sigma[:, gi[:, None], rest] = np.swapaxes(Srg, -1, -2)
        return self._belief(Xp, Sigma, belief.log_weights, pending=True)

    def update(self, belief: MixtureBelief, y: Array, R: Array, *,
               rng: np.random.Generator | None = None
               ) -> tuple[MixtureBelief, StepDiagnostics]:
        rng = require_rng(rng, self.name)
        repairs: dict[str, int] = {}
        y = np.asarray(y, float)
        R = np.asarray(R, float)
        lw = belief.log_weights
        w0 = np.exp(lw)
        sht = None  # Σ Hᵀ per particle, [n, l] order, from the structured proposal
        if belief.pending:
            out = (self._propose_sins(belief, y, R, rng, repairs) if belief.joint is not None
                   else None)
            if out is None:
                X, P, log_ratio, (Yh0, S0) = self._propose(belief, y, R, rng, repairs)
            else:
                X, P, log_ratio, (Yh0, S0), sht = out
        else:
            X, P, log_ratio, (Yh0, S0) = belief.X, belief.P, 0.0, (None, None)
        Yh = self.model.observe(X)  # (N, p)
        nu = y - Yh
        if self._structured:
            da, dw = 1.0 + X[:, SA], 1.0 + X[:, SW]
            CP = _h(P, da, dw)  # = (P Cᵀ)ᵀ, P symmetric
            S = _ht(CP, da, dw) + R
            LS = np.linalg.cholesky(S)
            Wt = _forward(LS, np.concatenate([nu[:, :, None], CP], axis=2))
        else:
            C = self.model.observe_jacobian(X)[:, :, self._li]  # (N, p, l), exact: affine
            PCt = P @ np.swapaxes(C, -1, -2)  # (N, l, p)
            S = C @ PCt + R
            LS = np.linalg.cholesky(S)
            # One batched solve gives the whitened innovation and Uᵀ = L_S⁻¹ C P.
            Wt = np.linalg.solve(LS, np.concatenate([nu[:, :, None],
                                                     np.swapaxes(PCt, -1, -2)], axis=2))
        e, Ut = Wt[:, :, 0], Wt[:, :, 1:]
        loglik = -0.5 * np.einsum("ni,ni->n", e, e) - np.log(
            np.diagonal(LS, axis1=-2, axis2=-1)).sum(axis=-1)
        # Predictive diagnostics under the predicted weights.
        if Yh0 is None:
            Yh0, S0 = Yh, S
        yhat = w0 @ Yh0
        Dy = Yh0 - yhat
        Smix = np.tensordot(w0, S0, axes=1) + (Dy.T * w0) @ Dy
        Smix = 0.5 * (Smix + Smix.T)
        innov = y - yhat
        nis = float(innov @ np.linalg.solve(Smix, innov))
        # Target moments for the resample-move: the Gaussian (linear-MMSE) update of the
        # predicted mixture, with the mixture's own cross-covariances (module docstring).
        target = None
        if belief.pending and self.roughening > 0.0:
            m = belief.X
            Dm = m - w0 @ m
            if sht is not None:
                assert belief.joint is not None
                Pxx = belief.joint.weighted(w0) + (Dm.T * w0) @ Dm
                sh = np.empty((m.shape[1], sht.shape[2]))
                sh[self._perm] = np.tensordot(w0, sht, axes=1)
                Pxy = sh + (Dm.T * w0) @ Dy
            else:
                Hm = self.model.observe_jacobian(m)
                Pxx = np.tensordot(w0, belief.P, axes=1) + (Dm.T * w0) @ Dm
                # (a 3-operand einsum here is ~5× slower than the batched matmul at N = 1000)
                Pxy = (np.tensordot(w0, belief.P @ np.swapaxes(Hm, -1, -2), axes=1)
                       + (Dm.T * w0) @ Dy)
            K = np.linalg.solve(Smix, Pxy.T).T
            Mp = w0 @ m + K @ innov
            Pp = Pxx - K @ Pxy.T
            target = (Mp, 0.5 * (Pp + Pp.T))
        # Per-particle KF update.
        Xu = X.copy()
        Xu[:, self._li] += np.einsum("npl,np->nl", Ut, e)
        Pu = P - np.swapaxes(Ut, -1, -2) @ Ut
        Pu = 0.5 * (Pu + np.swapaxes(Pu, -1, -2))
        try:
            lw, w = normalize_log_weights(lw + loglik + log_ratio)
        except ValueError as exc:
            raise FilterError(f"mpf: {exc}") from None
        ess = effective_sample_size(w)
        estimate = mixture_moments(Xu, Pu, w, self.partition.linear, self.model.normalize)
        if ess < ESS_FRACTION * self.particles:
            idx = self._resample(w, rng)
            Pu = Pu[idx]
            lw = np.full(self.particles, -np.log(self.particles))
            Xu = Xu[idx] if target is None else self._move(Xu, Pu, idx, rng, target)
            if self.roughening > 0.0 and self._st.size:
                Xu = self._move_static(Xu, Pu, R, rng)
        diag = StepDiagnostics(innov, Smix, nis, factor_min_diag(estimate[1]), repairs, ess)
        return self._belief(Xu, Pu, lw, estimate=estimate), diag

    def _jitter_cov(self, q: Array, dt: float) -> Array:
        """Covariance (N, 4, 4) of the attitude jitter over ``dt`` s: a rotation-vector
        random walk of σ = ``attitude_jitter`` rad/√s mapped by δq = ½ Ξ(q) δθ, i.e.
        σ² |dt| · ¼ Ξ Ξᵀ = σ² |dt| · ¼ (|q|² I − q qᵀ) (module docstring)."""
        k = 0.25 * self.attitude_jitter**2 * abs(dt)
        qq = np.einsum("ni,ni->n", q, q)
        return k * (qq[:, None, None] * np.eye(q.shape[-1]) - q[:, :, None] * q[:, None, :])

    def _propose(self, belief: MixtureBelief, y: Array, R: Array, rng: np.random.Generator,
                 repairs: dict[str, int]) -> tuple[Array, Array, Array, tuple[Array, Array]]:
        """Draw xⁿ from the Gaussian approximation of p(xⁿ_{k+1} | xⁿ_{0:k}, y_{0:k+1}).

        Per particle the predicted joint N(m, Σ) is conditioned on y with h linearised in
        all states at m (h is affine in xˡ; in xⁿ only s·a, s·ω and the Earth-rate term are
        nonlinear); xⁿ is drawn from that conditional q, then xˡ is conditioned on xⁿ
        exactly as in the prior time update (the Schur complement). The importance weight
        factor p(xⁿ | past) / q(xⁿ) is returned; the caller multiplies in the exact
        p(y | xⁿ, past). Also returns the predictive (ŷ, S) of the joint, for diagnostics.
        """
        k = self._nl.size
        m, Sig = belief.X, self._permuted(belief.P)  # [n, l] order
        L = batched_factor(Sig, repairs)
        H = self.model.observe_jacobian(m)[:, :, self._perm]  # (N, p, n)
        Yh = self.model.observe(m)
        SHt = Sig @ np.swapaxes(H, -1, -2)  # (N, n, p)
        S = H @ SHt + R
        LS = np.linalg.cholesky(S)
        # Kₙ = (Σ Hᵀ)ₙ S⁻¹ via the whitened pair (L_S⁻¹ (H Σ)ₙ, L_S⁻¹ ν).
        Bt = np.linalg.solve(LS, np.concatenate([(y - Yh)[:, :, None],
                                                 np.swapaxes(SHt[:, :k], -1, -2)], axis=2))
        e, Bn = Bt[:, :, 0], Bt[:, :, 1:]  # Bn = L_S⁻¹ (H Σ)ₙ, (N, p, k)
        mq = m[:, self._nl] + np.einsum("npk,np->nk", Bn, e)
        Sq = Sig[:, :k, :k] - np.swapaxes(Bn, -1, -2) @ Bn
        Lq = batched_factor(0.5 * (Sq + np.swapaxes(Sq, -1, -2)), repairs)
        eps = antithetic_normal(rng, m.shape[0], k)
        xn = mq + np.einsum("nij,nj->ni", Lq, eps)
        zq, logdet_q = _whiten(Lq, xn - mq)  # = ε, less its deterministic components
        log_q = -0.5 * np.einsum("ni,ni->n", zq, zq) - logdet_q
        z, logdet_p = _whiten(L[:, :k, :k], xn - m[:, self._nl])
        log_p = -0.5 * np.einsum("ni,ni->n", z, z) - logdet_p
        X, P, _ = self._draw(m, L, z)
        self.model.normalize(X)
        return X, P, log_p - log_q, (Yh, S)

    def _predict_sins(self, belief: MixtureBelief, dt: float) -> MixtureBelief | None:
        """:meth:`predict` on the SINS model's structure (equal to the general path to
        rounding). With J = ∂f/∂xˡ in blocks (xˡ = (rv, aω, b)): J_ℓ = [[T, 0], [0, I, 0],
        [0, 0, Φ_b]], J_Q = J_Qω in the ω columns, J_s = 0; G Gᵀ from the chain factors
        (the a-chain rotated by C(Q), the ω-chain by ½Ξ(Q)). None if a Gauss–Markov SD is
        zero (dt = 0): the general path handles deterministic components."""
        la, lw, phi, gm, qn = self.model.process_noise_terms(dt)  # type: ignore[attr-defined]
        if not np.all(gm[:6] > 0.0):
            return None
        X, P = belief.X, belief.P
        Xp, T, Jq = self.model.propagate_tangent_blocks(X, dt)  # type: ignore[attr-defined]
        phib = phi[6:]
        M = np.empty_like(P)  # J_ℓ P
        M[:, :6] = T @ P[:, :12]
        M[:, 6:12] = P[:, 6:12]
        M[:, 12:] = phib[:, None] * P[:, 12:]
        Sll = np.empty_like(P)  # J_ℓ P J_ℓᵀ
        Sll[:, :, :6] = M[:, :, :12] @ np.swapaxes(T, -1, -2)
        Sll[:, :, 6:12] = M[:, :, 6:12]
        Sll[:, :, 12:] = M[:, :, 12:] * phib
        SlQ = M[:, :, 9:12] @ np.swapaxes(Jq, -1, -2)  # J_ℓ P J_Qᵀ
        SQQ = Jq @ SlQ[:, 9:12]  # J_Q P J_Qᵀ (rows ω of J_ℓ P are P's)
        q = X[:, Q]
        C = quat.dcm(q)
        Ct = np.swapaxes(C, -1, -2)
        CC = C @ Ct
        ka, kw = la @ la.T, lw @ lw.T  # products of the chain factors' rows
        Sll[:, 0:3, 0:3] += ka[2, 2] * CC
        Sll[:, 0:3, 3:6] += ka[2, 1] * CC
        Sll[:, 3:6, 0:3] += ka[1, 2] * CC
        Sll[:, 3:6, 3:6] += ka[1, 1] * CC
        Sll[:, 0:3, 6:9] += ka[2, 0] * C
        Sll[:, 6:9, 0:3] += ka[0, 2] * Ct
        Sll[:, 3:6, 6:9] += ka[1, 0] * C
        Sll[:, 6:9, 3:6] += ka[0, 1] * Ct
        i3, i6 = np.arange(3), np.arange(6)
        Sll[:, 6 + i3, 6 + i3] += ka[0, 0]
        Sll[:, 9 + i3, 9 + i3] += kw[0, 0]
        Sll[:, 12 + i6, 12 + i6] += gm[6:] ** 2
        Xi = 0.5 * quat.xi_matrix(q)
        SlQ[:, 9:12] += kw[0, 1] * np.swapaxes(Xi, -1, -2)
        qh = q / np.linalg.norm(q, axis=-1, keepdims=True)
        SQQ += kw[1, 1] * (Xi @ np.swapaxes(Xi, -1, -2)) + qn**2 * (qh[:, :, None]
                                                                    * qh[:, None, :])
        if self.attitude_jitter > 0.0:
            SQQ += self._jitter_cov(Xp[:, Q], dt)
        SQQ, SlQ = _to_tangent(Xp[:, Q], SQQ, SlQ)
        joint = SinsJoint(SQQ, SlQ, Sll, gm[:6] ** 2, self._nl, self._li, self.model.n)
        return self._belief(Xp, None, belief.log_weights, pending=True, joint=joint)

    def _propose_sins(self, belief: MixtureBelief, y: Array, R: Array,
                      rng: np.random.Generator, repairs: dict[str, int]
                      ) -> tuple[Array, Array, Array, tuple[Array, Array], Array] | None:
        """:meth:`_propose` on the blocks of :class:`SinsJoint` and the sparse H (equal to
        the general path to rounding; also returns Σ Hᵀ). The factor of Σ_nn is
        blkdiag(chol Σ_QQ, σ_s), L_ℓQ = Σ_ℓQ L_QQ⁻ᵀ, and P = Σ_ℓℓ − L_ℓQ L_ℓQᵀ is the Schur
        complement formed directly (L_ℓℓ is never needed). None if Σ_QQ needs a repair: the
        general path then repairs the whole joint."""
        jt = belief.joint
        assert jt is not None
        m = belief.X
        n, k = m.shape[0], self._nl.size
        local: dict[str, int] = {}
        LQ = batched_factor(jt.SQQ, local)
        dQ = np.diagonal(LQ, axis1=-2, axis2=-1)
        if local or np.any(dQ == 0.0):
            return None
        gs = np.sqrt(jt.s_var)
        da, a, dw, wib, Hq = self.model.observe_blocks(m)  # type: ignore[attr-defined]
        Yh = self.model.observe(m)
        SQl = np.swapaxes(jt.SlQ, -1, -2)
        i3 = np.arange(3)
        # H Σ (N, 6, n), [n, l] column order; built from rows of Σ (contiguous slices).
        HS = np.zeros((n, 6, self.model.n))
        HS[:, :, :4] = _h(jt.SlQ, da, dw)
        HS[:, 3:, :4] += Hq @ jt.SQQ
        HS[:, i3, 4 + i3] = jt.s_var[:3] * a
        HS[:, 3 + i3, 7 + i3] = jt.s_var[3:] * wib
        HS[:, :, k:] = _h(jt.Sll, da, dw)
        HS[:, 3:, k:] += Hq @ SQl
        S = _ht(HS[:, :, k:], da, dw) + R  # H Σ Hᵀ
        S[:, :, :3] += HS[:, :, 4:7] * a[:, None, :]
        S[:, :, 3:] += HS[:, :, :4] @ np.swapaxes(Hq, -1, -2) + HS[:, :, 7:10] * wib[:, None, :]
        LS = np.linalg.cholesky(S)
        Bt = _forward(LS, np.concatenate([(y - Yh)[:, :, None], HS[:, :, :k]], axis=2))
        e, Bn = Bt[:, :, 0], Bt[:, :, 1:]
        mq = m[:, self._nl] + np.einsum("npk,np->nk", Bn, e)
        Sq = -(np.swapaxes(Bn, -1, -2) @ Bn)
        Sq[:, :4, :4] += jt.SQQ
        Sq[:, 4 + np.arange(6), 4 + np.arange(6)] += jt.s_var
        Lq = batched_factor(0.5 * (Sq + np.swapaxes(Sq, -1, -2)), repairs)
        eps = antithetic_normal(rng, n, k)
        xn = mq + np.einsum("nij,nj->ni", Lq, eps)
        dq = np.diagonal(Lq, axis1=-2, axis2=-1)
        zero = dq == 0.0  # deterministic components: _whiten's convention
        zq = np.where(zero, 0.0, eps)
        log_q = -0.5 * np.einsum("ni,ni->n", zq, zq) - np.log(np.where(zero, 1.0, dq)).sum(-1)
        dx = xn - m[:, self._nl]
        ZW = _forward(LQ, np.concatenate([dx[:, :4, None], SQl], axis=2))
        zQ, W = ZW[:, :, 0], ZW[:, :, 1:]  # W = L_QQ⁻¹ Σ_Qℓ = L_ℓQᵀ
        zs = dx[:, 4:] / gs
        log_p = (-0.5 * (np.einsum("ni,ni->n", zQ, zQ) + np.einsum("ni,ni->n", zs, zs))
                 - np.log(dQ).sum(-1) - np.log(gs).sum())
        X = m.copy()
        X[:, self._nl[:4]] += np.einsum("nij,nj->ni", LQ, zQ)
        X[:, self._nl[4:]] += gs * zs
        X[:, self._li] += np.einsum("nkl,nk->nl", W, zQ)
        P = jt.Sll - np.swapaxes(W, -1, -2) @ W
        P = 0.5 * (P + np.swapaxes(P, -1, -2))
        self.model.normalize(X)
        return X, P, log_p - log_q, (Yh, S), np.swapaxes(HS, -1, -2)

    def _move(self, X: Array, P: Array, idx: Array, rng: np.random.Generator,
              target: tuple[Array, Array]) -> Array:
        """Moment-matched resample-move (module docstring). ``X[idx]``, ``P`` (already
        resampled) are moved so the equal-weight mixture has exactly the target mean and
        covariance: xⁿ by a shrink-and-jitter kernel whitened to the target, each KF mean
        along the target's regression of xˡ on xⁿ plus a rescaled residual."""
        nl, li = self._nl, self._li
        n = X.shape[0]
        M, Pi = target
        Xs = X[idx]
        U, Lm = Xs[:, nl], Xs[:, li]
        # Unit-norm groups (the quaternion): work in the tangent plane at the normalised
        # mean; the radial direction carries only normalisation and would amplify noise.
        Tn = np.eye(nl.size)
        Mn = M[nl].copy()
        for g in self._unit_pos:
            q = Mn[g] / np.linalg.norm(Mn[g])
            Mn[g] = q
            Tn[np.ix_(g, g)] -= np.outer(q, q)
        Pi = Pi.copy()
        Pi[np.ix_(nl, nl)] = Tn @ Pi[np.ix_(nl, nl)] @ Tn
        Pi[np.ix_(li, nl)] = Pi[np.ix_(li, nl)] @ Tn
        Pi[np.ix_(nl, li)] = Pi[np.ix_(li, nl)].T
        M = M.copy()
        M[nl] = Mn
        Dnn = Pi[np.ix_(nl, nl)]
        lam, V = np.linalg.eigh(0.5 * (Dnn + Dnn.T))
        # The jitter is drawn in this eigenbasis, so fix each vector's sign (largest entry
        # positive): LAPACK's sign is arbitrary and flipped under rounding-level changes of
        # Dnn, which made a run's path depend on BLAS rounding.
        V = V * np.sign(V[np.abs(V).argmax(axis=0), np.arange(V.shape[1])])
        top = float(lam[-1]) if lam.size else 0.0
        keep = lam > _MOVE_REL_FLOOR * top
        if top <= 0.0 or not keep.any():
            return Xs
        Vr, sr = V[:, keep], np.sqrt(lam[keep])
        dUs = (U - M[nl]) @ Tn
        Z = (dUs @ Vr) / sr
        h = min(self.roughening, 1.0)
        Z1 = np.sqrt(1.0 - h * h) * Z + h * rng.standard_normal((n, sr.size))
        Z1 = _whiten_set(Z1)
        dU1 = (Z1 * sr) @ Vr.T + (dUs - (dUs @ Vr) @ Vr.T)
        B = (Pi[np.ix_(li, nl)] @ Vr / lam[keep]) @ Vr.T  # (l, n): regression of xˡ on xⁿ
        # KF means: regression on the moved xⁿ plus the survivors' residual, rescaled so the
        # mixture's xˡ covariance given xⁿ is the target's (less the mean KF covariance).
        res = Lm - Lm.mean(axis=0) - (dUs - dUs.mean(axis=0)) @ B.T
        C_res = Pi[np.ix_(li, li)] - B @ Pi[np.ix_(nl, li)] - P.mean(axis=0)
        res = _recolour(res, 0.5 * (C_res + C_res.T))
        Xn = Xs.copy()
        Xn[:, nl] = M[nl] + dU1
        Xn[:, li] = M[li] + dU1 @ B.T + res
        self.model.normalize(Xn)
        return Xn


    def _move_static(self, X: Array, P: Array, R: Array, rng: np.random.Generator) -> Array:
        """pCN move of the static components toward their Gauss–Markov prior, with the
        KF-mean shift that keeps each particle's predicted observation (module docstring)."""
        st = self._st
        beta = min(self.roughening, 1.0)
        a = np.sqrt(1.0 - beta**2)
        Xn = X.copy()
        Xn[:, st] = (self._st_mean + a * (X[:, st] - self._st_mean)
                     + beta * self._st_sd * rng.standard_normal((X.shape[0], st.size)))
        dy = self.model.observe(X) - self.model.observe(Xn)  # (N, p)
        C = self.model.observe_jacobian(Xn)[:, :, self._li]
        PCt = P @ np.swapaxes(C, -1, -2)
        M = C @ PCt
        # Minimum-P-norm Δ with C Δ = dy (a noiseless KF step towards the old prediction).
        Xn[:, self._li] += np.einsum("nlp,np->nl", PCt,
                                     np.linalg.solve(M, dy[:, :, None])[..., 0])
        return Xn

def antithetic_normal(rng: np.random.Generator, n: int, k: int) -> Array:
    """(n, k) standard normal draws in antithetic pairs: row i + ⌈n/2⌉ is −(row i) (module
    docstring, "Antithetic draws"); each row is still N(0, I)."""
    h = (n + 1) // 2
    e = rng.standard_normal((h, k))
    return np.concatenate([e, -e])[:n]


def _to_tangent(q: Array, Sgg: Array, Srg: Array) -> tuple[Array, Array]:
    """A unit-norm group's predicted covariance confined to the tangent plane at its
    predicted mean (module docstring, "Attitude"): with q̂ = q/|q| and T = I − q̂q̂ᵀ,
    Σ_gg ← T Σ_gg T + (q̂ᵀ Σ_gg q̂) q̂q̂ᵀ and Σ_rg ← Σ_rg T — the radial variance is kept,
    its correlations (which would act as a measurement of the rate) are dropped."""
    qh = q / np.linalg.norm(q, axis=-1, keepdims=True)
    T = np.eye(q.shape[-1]) - qh[:, :, None] * qh[:, None, :]
    rad = np.einsum("ni,nij,nj->n", qh, Sgg, qh)
    Sgg = T @ Sgg @ T + rad[:, None, None] * (qh[:, :, None] * qh[:, None, :])
    return 0.5 * (Sgg + np.swapaxes(Sgg, -1, -2)), Srg @ T


def _whiten_set(Z: Array) -> Array:
    """Z (n, r) affinely mapped to exactly zero mean and identity covariance (equal
    weights), when n is large enough for that to be well defined; else centred only."""
    n, r = Z.shape
    Zc = Z - Z.mean(axis=0)
    if n <= 2 * r + 1:
        return Zc
    try:
        Ls = np.linalg.cholesky(Zc.T @ Zc / n)
    except np.linalg.LinAlgError:
        return Zc
    return np.linalg.solve(Ls, Zc.T).T


def _recolour(E: Array, C: Array) -> Array:
    """Rows of E (n, l), centred, mapped to sample covariance C (PSD part) exactly where the
    set spans it: E' = E S^(−½) C^(½) on the set's principal subspace."""
    n, d = E.shape
    if n <= 2 * d + 1:
        return E
    lam, V = np.linalg.eigh(C)
    lam = np.maximum(lam, 0.0)
    Cs = (V * np.sqrt(lam)) @ V.T
    S = E.T @ E / n
    ls, Vs = np.linalg.eigh(0.5 * (S + S.T))
    top = float(ls[-1])
    if top <= 0.0:
        return E
    ok = ls > 1e-12 * top
    Sinv_half = (Vs[:, ok] / np.sqrt(ls[ok])) @ Vs[:, ok].T
    return E @ Sinv_half @ Cs
