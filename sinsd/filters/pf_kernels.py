"""The bootstrap PF's model kernels on the component-first layout ``xt`` (n, N).

A :class:`Kernels` object gives the PF the things it does to a particle cloud: propagate it
(f) with the epoch's inputs ``u``, draw the process noise (w ~ N(0, G Gᵀ)), the two together
(:meth:`Kernels.predict`: f(x) + w for a vector state, f(x) ⊕ w on a manifold) and observe
it (h).
:class:`GeneralKernels` does all three through the model's reference methods (``propagate``,
``process_noise_factor``, ``observe``), so any model works. A model may have a fast kernel,
declared in :data:`KERNELS` by its type: :class:`PaperKernels` for the 28-state paper model
writes h and the noise draw as row arithmetic on (28, N) (one contiguous row per state
component), each equal to the reference (tests/filters/test_pf_kernels.py). :class:`NavKernels`
for the nav model propagates the whole cloud with one set of epoch increments and draws the
tangent noise G(x) ε with G's only particle-dependent part, R_jᵀ R_i, written as one batched
product.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from sinsd.filters.base import Array
from sinsd.models.base import Model
from sinsd.models.nav import DP, DTH, DV, NavModel, _dcm, increment_noise_factor
from sinsd.models.paper import SinsModel
from sinsd.models.paper_span import SpanSinsModel
from sinsd.state import BA, BW, N_OBS, N_STATE, SA, SW, A, Q, R, V, W


def per_state(fn: Callable[[Array, float], Array], X: Array, dt: float) -> Array:
    """``fn(x, dt)`` of a one-state reference evaluated at every row of X (N, n), stacked
    (N, ...)."""
    return np.stack([np.asarray(fn(x, dt)) for x in X])


class Kernels(Protocol):
    """What the PF does to its (n, N) cloud."""

    def propagate(self, xt: Array, dt: float, u: object = None) -> Array:
        """f(x) per column, a new writable (n, N) array."""
        ...

    def noise(self, xt: Array, dt: float, rng: np.random.Generator, u: object = None
              ) -> Array:
        """One draw of the process noise per column, N(0, Q_d(x)), (dim, N)."""
        ...

    def predict(self, xt: Array, dt: float, rng: np.random.Generator, u: object = None
                ) -> Array:
        """f(x) ⊕ w per column, w from :meth:`noise` at the pre-propagation x, (n, N)."""
        ...

    def observe(self, xt: Array) -> Array:
        """h(x) per column, (p, N)."""
        ...


@dataclass(frozen=True)
class GeneralKernels:
    """Kernels through the model's reference methods (any model)."""

    model: Model

    def propagate(self, xt: Array, dt: float, u: object = None) -> Array:
        X = self.model.propagate(xt.T, dt) if u is None else self.model.propagate(xt.T, dt, u)
        return np.ascontiguousarray(np.asarray(X).T)

    def noise(self, xt: Array, dt: float, rng: np.random.Generator, u: object = None
              ) -> Array:
        """G(xᵢ) εᵢ with εᵢ ~ N(0, I_m), G from ``process_noise_factor`` at each particle (one
        batched call: the protocol's functions take a batch of states)."""
        X = xt.T
        G = np.asarray(self.model.process_noise_factor(X, dt) if u is None
                       else self.model.process_noise_factor(X, dt, u))
        if G.ndim == 2:  # a model whose factor does not depend on the state
            G = np.broadcast_to(G, (X.shape[0], *G.shape))
        eps = rng.standard_normal((X.shape[0], G.shape[-1]))
        return np.einsum("nij,nj->in", G, eps)

    def predict(self, xt: Array, dt: float, rng: np.random.Generator, u: object = None
                ) -> Array:
        out = self.propagate(xt, dt, u)
        if self.model.dim == self.model.n:
            out += self.noise(xt, dt, rng, u)
            return out
        w = self.noise(xt, dt, rng, u)
        return np.ascontiguousarray(self.model.retract(out.T, w.T).T)

    def observe(self, xt: Array) -> Array:
        return np.ascontiguousarray(np.asarray(self.model.observe(xt.T)).T)


@dataclass(frozen=True)
class NoiseTerms:
    """The pieces of the paper model's G over one epoch of ``dt`` s (docs/model.md):
    ``la`` (3, 3) and ``lw`` (2, 2) the Cholesky factors of the integrated random-walk
    chains of a and ω (one axis), ``phi`` (12,) the Gauss–Markov decay e^(−|dt|/τ) and
    ``gm`` (12,) its discrete SD σ √(1 − e^(−2|dt|/τ)) for x[16:28], ``qn`` the quaternion-
    norm SD q_norm_sd √|dt|."""

    la: Array
    lw: Array
    phi: Array
    gm: Array
    qn: float


def noise_terms(model: SinsModel, dt: float) -> NoiseTerms:
    """:class:`NoiseTerms` of ``model`` over ``dt`` (the same expressions as its G)."""
    la, lw = model._chain_factors(dt)
    sensor = model.params.sensor
    tau, sd = sensor.tau_vector(), sensor.sd_vector()
    return NoiseTerms(la, lw, np.exp(-abs(dt) / tau),
                      sd * np.sqrt(-np.expm1(-2.0 * abs(dt) / tau)),
                      model.params.q_norm_sd * math.sqrt(abs(dt)))


@dataclass(frozen=True)
class PaperKernels:
    """Row-arithmetic kernels of the 28-state paper model, (28, N) → (·, N).

    ``propagate`` is the model's own (its batched RK4 already runs component-first);
    ``observe`` writes h = [(1 + s_a) a + b_a, (1 + s_ω)(ω + C(Q)ᵀ ω_ie) + b_ω] out per row;
    ``noise`` draws G(x) ε with the 3 × 3 rotations written out, 28 standard normals per
    particle (column order below, see :meth:`noise_from_normals`).
    """

    model: SinsModel

    def propagate(self, xt: Array, dt: float, u: object = None) -> Array:
        if u is not None:
            raise ValueError("pf: the paper model takes no epoch input u (its IMU reading is "
                             "the observation)")
        return GeneralKernels(self.model).propagate(xt, dt)

    def predict(self, xt: Array, dt: float, rng: np.random.Generator, u: object = None
                ) -> Array:
        out = self.propagate(xt, dt, u)
        out += self.noise(xt, dt, rng, u)  # Q_d evaluated at the pre-propagation particle
        return out

    def observe(self, xt: Array) -> Array:
        xt = np.asarray(xt, dtype=float)
        out = np.empty((N_OBS, xt.shape[1]))
        out[:3] = (1.0 + xt[SA]) * xt[A] + xt[BA]
        w_ib = xt[W]
        if self.model.params.earth_rate_in_obs:
            q0, q1, q2, q3 = xt[Q]
            un, ue, ud = (float(c) for c in self.model.earth_rate)
            # C(Q)ᵀ u, written out (rows of C(Q) become columns).
            w_ib = w_ib + np.stack([
                (q0*q0 + q1*q1 - q2*q2 - q3*q3)*un + 2*(q1*q2 + q0*q3)*ue + 2*(q1*q3 - q0*q2)*ud,
                2*(q1*q2 - q0*q3)*un + (q0*q0 - q1*q1 + q2*q2 - q3*q3)*ue + 2*(q2*q3 + q0*q1)*ud,
                2*(q1*q3 + q0*q2)*un + 2*(q2*q3 - q0*q1)*ue + (q0*q0 - q1*q1 - q2*q2 + q3*q3)*ud,
            ])
        out[3:] = (1.0 + xt[SW]) * w_ib + xt[BW]
        return out

    def noise(self, xt: Array, dt: float, rng: np.random.Generator, u: object = None
              ) -> Array:
        return self.noise_from_normals(xt, dt, rng.standard_normal((N_STATE, xt.shape[1])))

    def noise_from_normals(self, xt: Array, dt: float, e: Array) -> Array:
        """G(x) ε from standard normals ``e`` (28, N): rows 0–8 drive the a-chain (axis i,
        chain row j in e[3i + j]), 9–14 the ω-chain (e[9 + 2i + j]), 15 the quaternion norm,
        16–27 the Gauss–Markov states; i.e. G's columns 0–14, 27, 15–26."""
        xt = np.asarray(xt, dtype=float)
        n = xt.shape[1]
        t = noise_terms(self.model, dt)
        la, lw = t.la, t.lw
        out = np.empty((N_STATE, n))
        # a-chain, per axis i: (ΔW, ∫W, ∫∫W) = la @ e[3i:3i+3] (la lower triangular).
        ea = e[0:9].reshape(3, 3, n)
        x0 = la[0, 0] * ea[:, 0]
        x1 = la[1, 0] * ea[:, 0] + la[1, 1] * ea[:, 1]
        x2 = la[2, 0] * ea[:, 0] + la[2, 1] * ea[:, 1] + la[2, 2] * ea[:, 2]
        q0, q1, q2, q3 = xt[Q]
        c = ((q0*q0 + q1*q1 - q2*q2 - q3*q3, 2*(q1*q2 - q0*q3), 2*(q1*q3 + q0*q2)),
             (2*(q1*q2 + q0*q3), q0*q0 - q1*q1 + q2*q2 - q3*q3, 2*(q2*q3 - q0*q1)),
             (2*(q1*q3 - q0*q2), 2*(q2*q3 + q0*q1), q0*q0 - q1*q1 - q2*q2 + q3*q3))
        out[A] = x0
        for i in range(3):
            out[V.start + i] = c[i][0] * x1[0] + c[i][1] * x1[1] + c[i][2] * x1[2]
            out[R.start + i] = c[i][0] * x2[0] + c[i][1] * x2[1] + c[i][2] * x2[2]
        # ω-chain, per axis: (ΔW, ∫W) = lw @ e[9+2i : 11+2i].
        ew = e[9:15].reshape(3, 2, n)
        out[W] = lw[0, 0] * ew[:, 0]
        u1, u2, u3 = lw[1, 0] * ew[:, 0] + lw[1, 1] * ew[:, 1]
        # ½ Ξ(Q) u + norm-direction term along Q/|Q|.
        k = t.qn * e[15] / np.sqrt(q0*q0 + q1*q1 + q2*q2 + q3*q3)
        out[6] = 0.5 * (-q1*u1 - q2*u2 - q3*u3) + k * q0
        out[7] = 0.5 * (q0*u1 - q3*u2 + q2*u3) + k * q1
        out[8] = 0.5 * (q3*u1 + q0*u2 - q1*u3) + k * q2
        out[9] = 0.5 * (-q2*u1 + q1*u2 + q0*u3) + k * q3
        out[16:] = t.gm[:, None] * e[16:28]
        return out


@dataclass(frozen=True)
class NavKernels:
    """Kernels of the nav model on (22, N): the cloud is propagated as one batch (one set of
    increments for the epoch, at the cloud's mean sensor errors, each particle corrected to
    first order by the increments' Jacobians), and the tangent noise (21, N) at the
    propagated particle is

        δθ = L_θ ε₉,   ρ_v = R_jᵀ R_i L_v ε₉,   ρ_p = R_jᵀ R_i L_p ε₉,   δe = σ_GM ε₁₂

    with L the factor of the increments' covariance (rows θ, v, p, body frame at t_i), R_i and
    R_j the particle's attitude before and after the epoch: G(x) ε of
    ``process_noise_factor``, 21 normals per particle (rows 0–8 the increments', 9–20 the
    Gauss–Markov states'). The draw is retracted onto the propagated particle, f(x) ⊕ δ."""

    model: NavModel

    def propagate(self, xt: Array, dt: float, u: object = None) -> Array:
        return np.ascontiguousarray(np.asarray(self.model.propagate(xt.T, dt, u)).T)

    def observe(self, xt: Array) -> Array:
        return np.ascontiguousarray(np.asarray(self.model.observe(xt.T)).T)

    def noise(self, xt: Array, dt: float, rng: np.random.Generator, u: object = None
              ) -> Array:
        return self.noise_from_normals(xt, dt, u, rng.standard_normal((21, xt.shape[1])))

    def noise_from_normals(self, xt: Array, dt: float, u: object, e: Array,
                           xpt: Array | None = None) -> Array:
        """G(x) ε (21, N) from standard normals ``e`` (21, N) (class docstring); ``xpt``
        (22, N) the propagated cloud when known (else propagated here)."""
        m = self.model
        X = np.asarray(xt, dtype=float).T
        inc = m.increments(u, m._lin_point(X))  # type: ignore[arg-type]
        L = increment_noise_factor(u, inc)  # type: ignore[arg-type]
        if xpt is None:
            xpt = self.propagate(xt, dt, u)
        A = np.swapaxes(_dcm(np.asarray(xpt, float)[6:10].T), -1, -2) @ _dcm(
            X[:, 6:10])  # R_jᵀ R_i (N, 3, 3)
        LE = L @ e[:9]  # (9, N) in the body frame at t_i
        out = np.empty((21, xt.shape[1]))
        out[DTH] = LE[0:3]
        out[DV] = np.einsum("nij,jn->in", A, LE[3:6])
        out[DP] = np.einsum("nij,jn->in", A, LE[6:9])
        out[9:] = m.markov_noise_sd(inc.dt)[:, None] * e[9:]
        return out

    def predict(self, xt: Array, dt: float, rng: np.random.Generator, u: object = None
                ) -> Array:
        out = self.propagate(xt, dt, u)
        w = self.noise_from_normals(xt, dt, u, rng.standard_normal((21, xt.shape[1])), out)
        return np.ascontiguousarray(self.model.retract(out.T, w.T).T)


# Fast kernels by model type (a subclass takes its nearest declared base's); any other model
# goes through GeneralKernels. The span-mean variant subclasses the paper model but has 34
# states, which the 28-state row kernels do not know: it is declared to take the general ones.
KERNELS: dict[type, Callable[[Any], Kernels]] = {SinsModel: PaperKernels,
                                                 SpanSinsModel: GeneralKernels,
                                                 NavModel: NavKernels}


def kernels_for(model: Model) -> Kernels:
    """The model's fast kernels if :data:`KERNELS` declares them, else the general ones."""
    for cls in type(model).__mro__:
        fast = KERNELS.get(cls)
        if fast is not None:
            return fast(model)
    return GeneralKernels(model)
