"""The structure of the 28-state paper model that the MPF exploits (docs/model.md).

With the partition xⁿ = (Q, s_a, s_ω), xˡ = (r, v, a, ω, b_a, b_ω) (:data:`SINS_PARTITION`):

* J = ∂f/∂xˡ in blocks over xˡ = (rv, aω, b): J_ℓ = [[T, 0], [0, I, 0], [0, 0, Φ_b]],
  J_Q = J_Qω in the ω columns, J_s = 0, with T = ∂(r, v)⁺/∂(r, v, a, ω) (N, 6, 12) and
  J_Qω = ∂Q⁺/∂ω (N, 4, 3) from the tangent-linear RK4 (:func:`tangent_blocks`);
* G Gᵀ from the chain factors (the a-chain rotated by C(Q), the ω-chain by ½Ξ(Q)), the
  Gauss–Markov SDs and the quaternion-norm term (:func:`sinsd.filters.pf_kernels.noise_terms`);
* the predicted joint covariance [[Σ_QQ, 0, Σ_Qℓ], [0, diag(σ²_s), 0], [Σ_ℓQ, 0, Σ_ℓℓ]]
  (:class:`SinsJoint`): in one epoch s is touched only by its own noise;
* C = ∂h/∂xˡ diagonal in a, ω (with 1 + s), identity in b_a, b_ω; in xⁿ, ∂h/∂s is diagonal
  (a, ω_ib) and Q enters the gyro rows only (:func:`observe_blocks`).

:class:`PaperStructure` runs the MPF's predict and proposal on these blocks; it equals the
general path (full F, G, H, LU solves) to rounding (tests/filters/test_mpf_paper.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinsd import quat
from sinsd.filters.base import Array
from sinsd.filters.linalg import batched_factor, batched_symmetrize, forward_solve
from sinsd.filters.mpf.moves import AttitudeJitter, antithetic_normal, to_tangent
from sinsd.filters.mpf.partition import Partition, indices
from sinsd.filters.pf_kernels import noise_terms
from sinsd.models.paper import SinsModel, _d_rotate_dq, _d_rotate_t_dq
from sinsd.state import BA, BW, SA, SW, A, Q, R, V, W

SINS_PARTITION = Partition(nonlinear=indices(Q, SA, SW), linear=indices(R, V, A, W, BA, BW),
                           static=indices(SA, SW), unit_norm=(indices(Q),))

# Positions inside xˡ = (r, v, a, ω, b_a, b_ω) of SINS_PARTITION.
_LA, _LW, _LBA, _LBW = slice(6, 9), slice(9, 12), slice(12, 15), slice(15, 18)


def tangent_blocks(model: SinsModel, X: Array, dt: float) -> tuple[Array, Array, Array]:
    """The blocks of F = ∂f/∂x that are neither identity, zero nor diagonal, without forming
    F: X (N, 28) → (X⁺, T (N, 6, 12), J_Qω (N, 4, 3)).

    T = ∂(r, v)⁺/∂(r, v, a, ω), J_Qω = ∂Q⁺/∂ω. The rest of F is structure: ∂Q⁺/∂(r, v, a)
    = 0 (Q̇ depends on Q and ω only), a and ω are held (identity), the Gauss–Markov states
    decay by φ (diagonal); the Q columns ∂(r, v, Q)⁺/∂Q are not needed. The model's
    tangent-linear RK4 along the same stages, written on the blocks, so X⁺ equals
    ``model.propagate`` and the blocks equal F's to rounding.
    """
    X = np.atleast_2d(np.asarray(X, dtype=float))
    n = X.shape[0]
    a, w = X[:, A], X[:, W]
    half_omega = 0.5 * quat.omega_matrix(w)  # ∂Q̇/∂Q, constant over the epoch
    w_ie = model.earth_rate
    wn, wd = float(w_ie[0]), float(w_ie[2])
    _, c1, c2 = model._g_poly
    lo, hi = model._rd_range
    a_col = a[:, :, None]
    i6 = np.arange(6)

    def stage(zs: Array, T: Array, SQ: Array) -> tuple[Array, Array, Array]:
        q = zs[:, 6:10]
        nq = np.sum(q * q, axis=-1)[:, None, None]
        C = quat.dcm(q)
        Mq = _d_rotate_dq(q, a) / nq - 2.0 * (C @ a_col) * q[:, None, :] / nq**2
        rd = zs[:, 2]
        dg = np.where((rd > lo) & (rd < hi), c1 + 2.0 * c2 * rd, 0.0)
        Sv = T[:, 3:6]
        dT = np.empty_like(T)
        dT[:, 0:3] = Sv
        dT[:, 3] = (2.0 * wd) * Sv[:, 1]
        dT[:, 4] = (-2.0 * wd) * Sv[:, 0] + (2.0 * wn) * Sv[:, 2]
        dT[:, 5] = (-2.0 * wn) * Sv[:, 1] + dg[:, None] * T[:, 2]
        dT[:, 3:6, 6:9] += C / nq
        dT[:, 3:6, 9:12] += Mq @ SQ
        dSQ = half_omega @ SQ + 0.5 * quat.xi_matrix(q)
        return model._f(zs, a, w), dT, dSQ

    z = X[:, :10]
    T = np.zeros((n, 6, 12))
    T[:, i6, i6] = 1.0
    SQ = np.zeros((n, 4, 3))
    m = model.substeps(X, dt)
    h = dt / m
    for _ in range(m):
        k1, d1, e1 = stage(z, T, SQ)
        k2, d2, e2 = stage(z + 0.5 * h * k1, T + 0.5 * h * d1, SQ + 0.5 * h * e1)
        k3, d3, e3 = stage(z + 0.5 * h * k2, T + 0.5 * h * d2, SQ + 0.5 * h * e2)
        k4, d4, e4 = stage(z + h * k3, T + h * d3, SQ + h * e3)
        z = z + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        T = T + (h / 6.0) * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
        SQ = SQ + (h / 6.0) * (e1 + 2.0 * e2 + 2.0 * e3 + e4)
    out = X.copy()
    out[:, :10] = z
    sensor = model.params.sensor
    mean = sensor.mean_vector()
    out[:, 16:] = mean + noise_terms(model, dt).phi * (X[:, 16:] - mean)
    return out, T, SQ


def observe_blocks(model: SinsModel, X: Array) -> tuple[Array, Array, Array, Array, Array]:
    """The non-zero entries of H = ∂h/∂x for a batch X (N, 28): (1 + s_a, a, 1 + s_ω, ω_ib,
    ∂y_ω/∂Q (N, 3, 4)), each (N, 3) but the last. H is diagonal in a, s_a, ω, s_ω, identity
    in b_a, b_ω, and Q enters the gyro rows only, through ω_ib = ω + C(Q)ᵀ ω_ie."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    dw = 1.0 + X[:, SW]
    if model.params.earth_rate_in_obs:
        u = np.broadcast_to(model.earth_rate, (X.shape[0], 3))
        Hq = dw[:, :, None] * _d_rotate_t_dq(X[:, Q], u)
    else:
        Hq = np.zeros((X.shape[0], 3, 4))
    return 1.0 + X[:, SA], X[:, A], dw, model._w_ib(X), Hq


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


def _ht(M: Array, da: Array, dw: Array) -> Array:
    """M Cᵀ for M (N, k, 18) over xˡ and C = ∂h/∂xˡ (diagonal in a, ω with 1 + s, identity
    in b_a, b_ω): (N, k, 6)."""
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


@dataclass(frozen=True)
class Proposal:
    """A drawn particle part with its KFs: X (N, n), P (N, l, l), log p(xⁿ)/q(xⁿ) (N,), the
    predictive (ŷ (N, p), S (N, p, p)) of the joint, and Σ Hᵀ (N, n, p) in [n, l] order
    (None from the general path)."""

    X: Array
    P: Array
    log_ratio: Array
    Yh: Array
    S: Array
    SHt: Array | None = None


class PaperStructure:
    """The MPF's predict and proposal on the paper model's blocks (module docstring)."""

    partition = SINS_PARTITION

    def __init__(self, model: SinsModel) -> None:
        self.model = model
        self._nl = np.asarray(SINS_PARTITION.nonlinear, dtype=np.intp)
        self._li = np.asarray(SINS_PARTITION.linear, dtype=np.intp)

    def static_prior(self) -> tuple[Array, Array, Array]:
        """(indices, mean, stationary SD) of the Gauss–Markov states x[16:28] (s_a, s_ω, b_a,
        b_ω): the distribution their dynamics leave invariant."""
        sensor = self.model.params.sensor
        return np.arange(16, 28), sensor.mean_vector(), sensor.sd_vector()

    def predict(self, X: Array, P: Array, dt: float, jitter: AttitudeJitter
                ) -> tuple[Array, SinsJoint] | None:
        """Predicted means X⁺ and joint covariances Σᵢ = Jᵢ Pᵢ Jᵢᵀ + Q_dᵢ (+ the jitter, then
        confined to the attitude's tangent plane) in blocks. None if a Gauss–Markov SD is
        zero (dt = 0): the general path handles deterministic components."""
        t = noise_terms(self.model, dt)
        la, lw, phi, gm, qn = t.la, t.lw, t.phi, t.gm, t.qn
        if not np.all(gm[:6] > 0.0):
            return None
        Xp, T, Jq = tangent_blocks(self.model, X, dt)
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
        if jitter.active:
            SQQ += jitter.cov(Xp[:, Q], dt)
        SQQ, SlQ = to_tangent(Xp[:, Q], SQQ, SlQ)
        return Xp, SinsJoint(SQQ, SlQ, Sll, gm[:6] ** 2, self._nl, self._li, self.model.n)

    def propose(self, m: Array, jt: SinsJoint, y: Array, R: Array, rng: np.random.Generator,
                repairs: dict[str, int]) -> Proposal | None:
        """The MPF's proposal on the blocks of :class:`SinsJoint` and the sparse H. The
        factor of Σ_nn is blkdiag(chol Σ_QQ, σ_s), L_ℓQ = Σ_ℓQ L_QQ⁻ᵀ, and P = Σ_ℓℓ − L_ℓQ L_ℓQᵀ
        is the Schur complement formed directly (L_ℓℓ is never needed). None if Σ_QQ needs a
        repair: the general path then repairs the whole joint."""
        n, k = m.shape[0], self._nl.size
        local: dict[str, int] = {}
        LQ = batched_factor(jt.SQQ, local)
        dQ = np.diagonal(LQ, axis1=-2, axis2=-1)
        if local or np.any(dQ == 0.0):
            return None
        gs = np.sqrt(jt.s_var)
        da, a, dw, wib, Hq = observe_blocks(self.model, m)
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
        Bt = forward_solve(LS, np.concatenate([(y - Yh)[:, :, None], HS[:, :, :k]], axis=2))
        e, Bn = Bt[:, :, 0], Bt[:, :, 1:]
        mq = m[:, self._nl] + np.einsum("npk,np->nk", Bn, e)
        Sq = -(np.swapaxes(Bn, -1, -2) @ Bn)
        Sq[:, :4, :4] += jt.SQQ
        Sq[:, 4 + np.arange(6), 4 + np.arange(6)] += jt.s_var
        Lq = batched_factor(batched_symmetrize(Sq), repairs)
        eps = antithetic_normal(rng, n, k)
        xn = mq + np.einsum("nij,nj->ni", Lq, eps)
        dq = np.diagonal(Lq, axis1=-2, axis2=-1)
        zero = dq == 0.0  # deterministic components: batched_whiten's convention
        zq = np.where(zero, 0.0, eps)
        log_q = -0.5 * np.einsum("ni,ni->n", zq, zq) - np.log(np.where(zero, 1.0, dq)).sum(-1)
        dx = xn - m[:, self._nl]
        ZW = forward_solve(LQ, np.concatenate([dx[:, :4, None], SQl], axis=2))
        zQ, Wm = ZW[:, :, 0], ZW[:, :, 1:]  # Wm = L_QQ⁻¹ Σ_Qℓ = L_ℓQᵀ
        zs = dx[:, 4:] / gs
        log_p = (-0.5 * (np.einsum("ni,ni->n", zQ, zQ) + np.einsum("ni,ni->n", zs, zs))
                 - np.log(dQ).sum(-1) - np.log(gs).sum())
        X = m.copy()
        X[:, self._nl[:4]] += np.einsum("nij,nj->ni", LQ, zQ)
        X[:, self._nl[4:]] += gs * zs
        X[:, self._li] += np.einsum("nkl,nk->nl", Wm, zQ)
        P = batched_symmetrize(jt.Sll - np.swapaxes(Wm, -1, -2) @ Wm)
        self.model.normalize(X)
        return Proposal(X, P, log_p - log_q, Yh, S, np.swapaxes(HS, -1, -2))

    def whitened_update(self, X: Array, P: Array, nu: Array, R: Array
                        ) -> tuple[Array, Array, Array]:
        """(S, L_S, L_S⁻¹ [ν, C P]) of the per-particle KF update with the sparse C,
        S = C P Cᵀ + R."""
        da, dw = 1.0 + X[:, SA], 1.0 + X[:, SW]
        CP = _h(P, da, dw)  # = (P Cᵀ)ᵀ, P symmetric
        S = _ht(CP, da, dw) + R
        LS = np.linalg.cholesky(S)
        return S, LS, forward_solve(LS, np.concatenate([nu[:, :, None], CP], axis=2))
