"""The paper model with the span's mean specific force and rate as states: 34 states, the
paper's 28 (:mod:`sinsd.state`) then ā (3, m/s²) and ω̄ (3, rad/s), the means of a and ω
over the last predicted span. Used where the paper model's readings are spans of IMU samples
(GNSS aiding): a span's mean reading observes the mean, not the value at the span's end.

Over a span of length T the paper model's random walks give a(t) = a₀ + W_a(t − t₀) (and
likewise ω), so with the process noise the 28-state model already draws — the walk's
increment ΔW, its integral ∫W and (for a) its double integral — the means are

    ā⁺ = a₀ + (1/T) ∫₀ᵀ W_a,    ω̄⁺ = ω₀ + (1/T) ∫₀ᵀ W_ω,

exactly, jointly Gaussian with the increments that enter a, v, r and ω, Q (the same noise
columns of G). The observation is the paper's with the means in place of the end values,

    Y_a = (I + S_a) ā + b_a + n_a,    Y_ω = (I + S_ω)(ω̄ + C(Q)ᵀ ω_ie^n) + b_ω + n_ω,

so a span's mean reading constrains the velocity and attitude increments (T ā and T ω̄ to
first order) the way an IMU integration does. ā and ω̄ carry nothing from one span to the
next: each predict redraws them from a and ω.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from sinsd.models.paper import N_NOISE, ModelParams, SinsModel
from sinsd.models.preintegration import SAMPLE_KINDS
from sinsd.state import N_STATE, A, W

Array = NDArray[np.float64]

N_SPAN_STATE = N_STATE + 6
ABAR = slice(N_STATE, N_STATE + 3)  # mean specific force over the last span, body, m/s²
WBAR = slice(N_STATE + 3, N_STATE + 6)  # mean body rate over the last span, body, rad/s
_I3 = np.arange(3)
# The longest span one predict and update cover, s. The model holds a and ω over a span and
# observes only their means, so what it misses within a span (the rotation of the specific
# force, coning) grows with the span; docs/aiding.md gives the dead-reckoning figures.
DEFAULT_MAX_SPAN_S = 0.1


class SpanSinsModel(SinsModel):
    """The paper model with span-mean states (module docstring); the 28 leading states are
    the paper model's, propagated by it unchanged."""

    __slots__ = ("max_span_s", "sample_kind")
    name = "paper"
    n = N_SPAN_STATE
    dim = N_SPAN_STATE
    # The observation (SinsModel.observe and its Jacobian) reads the span means:
    # h(x) = [(I + S_a) ā + b_a, (I + S_ω)(ω̄ + C(Q)ᵀ ω_ie) + b_ω].
    _obs_a = ABAR
    _obs_w = WBAR

    def __init__(self, params: ModelParams | None = None, *,
                 max_span_s: float = DEFAULT_MAX_SPAN_S, sample_kind: str = "mean") -> None:
        """``max_span_s`` (s, > 0): the longest span one predict and update cover (the
        fusion cuts longer ones at sample times); ``sample_kind``: ``"mean"`` for readings
        that are each the mean over their own sample interval, ``"point"`` for instantaneous
        ones (their span mean then differs from the continuous mean: :func:`sample_mean_cov`)."""
        super().__init__(params)
        if not (isinstance(max_span_s, int | float) and math.isfinite(max_span_s)
                and max_span_s > 0):
            raise ValueError(f"max_span_s must be a number of seconds > 0, got {max_span_s!r}")
        if sample_kind not in SAMPLE_KINDS:
            raise ValueError(f"sample_kind must be one of {', '.join(SAMPLE_KINDS)}, "
                             f"got {sample_kind!r}")
        self.max_span_s = float(max_span_s)
        self.sample_kind = sample_kind

    def reading_cov(self, span_t: Array, t0: float, t_end: float) -> Array:
        """What a span's mean reading adds to the sensor noise's R: 0 for mean samples, else
        :func:`sample_mean_cov` (6 × 6)."""
        if self.sample_kind == "mean":
            return np.zeros((6, 6))
        return sample_mean_cov(self.params.q_accel, self.params.q_gyro, span_t, t0, t_end)

    def from_paper_belief(self, x: Array, P: Array) -> tuple[Array, Array]:
        """A 28-state belief as this model's: :func:`extend_state`."""
        return extend_state(x, P)

    def propagate(self, x: Array, dt: float, u: object = None) -> Array:
        """x(t + dt): the paper states by :meth:`SinsModel.propagate`, ā⁺ = a, ω̄⁺ = ω (the
        means' expectations given the span's start)."""
        x = np.asarray(x, dtype=float)
        out = np.empty_like(x)
        out[..., :N_STATE] = super().propagate(x[..., :N_STATE], dt, u)
        out[..., ABAR] = x[..., A]
        out[..., WBAR] = x[..., W]
        return out

    def propagate_jacobian(self, x: Array, dt: float, u: object = None
                           ) -> tuple[Array, Array]:
        """(x(t + dt), F): the paper block's exact Jacobian, ∂ā⁺/∂a = ∂ω̄⁺/∂ω = I."""
        x = np.asarray(x, dtype=float)
        x28, F28 = super().propagate_jacobian(x[..., :N_STATE], dt, u)
        out = np.empty_like(x)
        out[..., :N_STATE] = x28
        out[..., ABAR] = x[..., A]
        out[..., WBAR] = x[..., W]
        F = np.zeros((*x.shape[:-1], N_SPAN_STATE, N_SPAN_STATE))
        F[..., :N_STATE, :N_STATE] = F28
        F[..., ABAR.start + _I3, A.start + _I3] = 1.0
        F[..., WBAR.start + _I3, W.start + _I3] = 1.0
        return out, F

    def process_noise_factor(self, x: Array, dt: float, u: object = None) -> Array:
        """G (34, 31) with Q_d = G Gᵀ: the paper model's G on the first 28 rows; on ā the
        specific-force chain's ∫W row over T (column 3i + j of axis i), on ω̄ the rate chain's
        ∫W row over T (column 9 + 2i + j): the same draws as the increments of v, r and Q."""
        x = np.asarray(x, dtype=float)
        G = np.zeros((*x.shape[:-1], N_SPAN_STATE, N_NOISE))
        G[..., :N_STATE, :] = super().process_noise_factor(x[..., :N_STATE], dt, u)
        t = abs(float(dt))
        if t > 0.0:
            la, lw = self._chain_factors(dt)
            for i in range(3):
                G[..., ABAR.start + i, 3 * i:3 * i + 3] = la[1] / t
                G[..., WBAR.start + i, 9 + 2 * i:9 + 2 * i + 2] = lw[1] / t
        return G


def extend_state(x: Array, P: Array, rel_sd: float = 1e-3) -> tuple[Array, Array]:
    """A 28-state paper belief (x, P) as a :class:`SpanSinsModel` belief at an instant (a
    span of zero length): ā = a and ω̄ = ω, with their blocks' covariance and correlation,
    plus an independent part of ``rel_sd`` × their SDs that keeps P positive definite. A
    reading observed before the first predict then informs a and ω themselves."""
    x34 = np.concatenate([x, x[A], x[W]])
    P34 = np.zeros((N_SPAN_STATE, N_SPAN_STATE))
    P34[:N_STATE, :N_STATE] = P
    for src, dst in ((A, ABAR), (W, WBAR)):
        P34[dst, :N_STATE] = P[src, :]
        P34[:N_STATE, dst] = P[:, src]
    means = np.r_[A.start:A.stop, W.start:W.stop]
    bar = np.r_[ABAR.start:WBAR.stop]
    P34[np.ix_(bar, bar)] = P[np.ix_(means, means)]
    P34[bar, bar] += (rel_sd**2) * np.diagonal(P)[means]
    return x34, P34


def sample_mean_cov(q_accel: float, q_gyro: float, t: Array, t0: float, t_end: float
                    ) -> Array:
    """Covariance (6 × 6, diagonal) of the mean of instantaneous readings at the times
    ``t`` (s) about the continuous mean over (t0, t_end], under the random-walk prior (PSDs
    q): with W(0) = 0 at t0, sᵢ = tᵢ − t0 and T = t_end − t0,

        Var(mean W(sᵢ) − (1/T) ∫₀ᵀ W) = q [ (1/n²) Σᵢⱼ min(sᵢ, sⱼ)
                                             − (2/(n T)) Σᵢ (sᵢ T − sᵢ²/2) + T/3 ],

    about q T / (3 n²) for n evenly spaced readings ending at t_end. Zero for readings that
    are each the mean over their own sample interval (they tile the span's mean exactly)."""
    s = np.sort(np.clip(np.asarray(t, float) - t0, 0.0, None))
    n = s.size
    T = float(t_end - t0)
    if n == 0 or T <= 0.0:
        return np.zeros((6, 6))
    k = np.arange(n)
    # Σᵢⱼ min(sᵢ, sⱼ) with s ascending: each s_(k) is the min of 2 (n − 1 − k) + 1 pairs.
    mm = float(np.dot(s, 2 * (n - 1 - k) + 1)) / n**2
    cross = float(np.sum(s * T - 0.5 * s * s)) * 2.0 / (n * T)
    v = max(mm - cross + T / 3.0, 0.0)
    return np.diag([q_accel * v] * 3 + [q_gyro * v] * 3)

