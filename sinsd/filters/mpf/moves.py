"""The MPF's moves on the particle part: the attitude jitter and the tangent-plane projection
of the time update, antithetic standard normals for every draw, and the two resample-moves
(moment-matched regularisation, pCN on the near-static components). docs/mpf.md explains
why each is there."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sinsd.filters.base import Array

# Eigenvalues of the target's particle covariance below this fraction of the largest are
# treated as null directions by the moment-matched move.
MOVE_REL_FLOOR = 1e-10


def antithetic_normal(rng: np.random.Generator, n: int, k: int) -> Array:
    """(n, k) standard normal draws in antithetic pairs: row i + ⌈n/2⌉ is −(row i); each row
    is still N(0, I), the rows' mean cancels to first order."""
    h = (n + 1) // 2
    e = rng.standard_normal((h, k))
    return np.concatenate([e, -e])[:n]


@dataclass(frozen=True)
class AttitudeJitter:
    """A rotation-vector random walk of σ = ``sigma`` rad/√s on the particles' attitude,
    mapped into the quaternion by δq = ½ Ξ(q) δθ at the predicted quaternion q."""

    sigma: float

    @property
    def active(self) -> bool:
        return self.sigma > 0.0

    def cov(self, q: Array, dt: float) -> Array:
        """Covariance (N, 4, 4) over ``dt`` s: σ² |dt| · ¼ Ξ Ξᵀ = σ² |dt| · ¼ (|q|² I − q qᵀ)."""
        k = 0.25 * self.sigma**2 * abs(dt)
        qq = np.einsum("ni,ni->n", q, q)
        return k * (qq[:, None, None] * np.eye(q.shape[-1]) - q[:, :, None] * q[:, None, :])


def to_tangent(q: Array, Sgg: Array, Srg: Array) -> tuple[Array, Array]:
    """A unit-norm group's predicted covariance confined to the tangent plane at its
    predicted mean: with q̂ = q/|q| and T = I − q̂q̂ᵀ, Σ_gg ← T Σ_gg T + (q̂ᵀ Σ_gg q̂) q̂q̂ᵀ and
    Σ_rg ← Σ_rg T (``Srg`` holds the other states' rows). The radial variance is kept and its
    correlations, which would act as a measurement of the rate, are dropped."""
    qh = q / np.linalg.norm(q, axis=-1, keepdims=True)
    T = np.eye(q.shape[-1]) - qh[:, :, None] * qh[:, None, :]
    rad = np.einsum("ni,nij,nj->n", qh, Sgg, qh)
    Sgg = T @ Sgg @ T + rad[:, None, None] * (qh[:, :, None] * qh[:, None, :])
    return 0.5 * (Sgg + np.swapaxes(Sgg, -1, -2)), Srg @ T


def whiten_set(Z: Array) -> Array:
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


def recolour(E: Array, C: Array) -> Array:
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


@dataclass(frozen=True)
class MomentMatchedMove:
    """Resample-move to a target Gaussian: survivors X[idx] (N, n) with KF covariances P are
    moved so the equal-weight mixture has exactly the target mean M and covariance Π.

    xⁿ: whitened by Π_nn (in each unit-norm group's tangent plane at the normalised mean),
    z' = √(1 − h²) z + h ε with h = ``roughening``, re-whitened to zero mean and unit
    covariance. x̂ˡ: E[xˡ] + B (xⁿ' − E[xⁿ]), B = Π_ln Π_nn⁺, plus each survivor's residual
    recoloured to Π_ll − B Π_nl − mean(P) (clamped PSD). P is unchanged.
    """

    roughening: float
    nonlinear: Array  # (k,) model indices of xⁿ
    linear: Array  # (l,) model indices of xˡ
    unit_pos: tuple[Array, ...]  # each unit-norm group's positions inside xⁿ
    normalize: Callable[[Array], Array]

    def __call__(self, X: Array, P: Array, idx: Array, rng: np.random.Generator,
                 target: tuple[Array, Array]) -> Array:
        nl, li = self.nonlinear, self.linear
        n = X.shape[0]
        M, Pi = target
        Xs = X[idx]
        U, Lm = Xs[:, nl], Xs[:, li]
        # Unit-norm groups: the tangent plane at the normalised mean (the radial direction
        # carries only normalisation and would amplify noise).
        Tn = np.eye(nl.size)
        Mn = M[nl].copy()
        for g in self.unit_pos:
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
        # The jitter is drawn in this eigenbasis: fix each vector's sign (largest entry
        # positive), since LAPACK's sign is arbitrary and flips under rounding of Dnn.
        V = V * np.sign(V[np.abs(V).argmax(axis=0), np.arange(V.shape[1])])
        top = float(lam[-1]) if lam.size else 0.0
        keep = lam > MOVE_REL_FLOOR * top
        if top <= 0.0 or not keep.any():
            return Xs
        Vr, sr = V[:, keep], np.sqrt(lam[keep])
        dUs = (U - M[nl]) @ Tn
        Z = (dUs @ Vr) / sr
        h = min(self.roughening, 1.0)
        Z1 = np.sqrt(1.0 - h * h) * Z + h * rng.standard_normal((n, sr.size))
        Z1 = whiten_set(Z1)
        dU1 = (Z1 * sr) @ Vr.T + (dUs - (dUs @ Vr) @ Vr.T)
        B = (Pi[np.ix_(li, nl)] @ Vr / lam[keep]) @ Vr.T  # (l, n): regression of xˡ on xⁿ
        # KF means: regression on the moved xⁿ plus the survivors' residual, rescaled so the
        # mixture's xˡ covariance given xⁿ is the target's (less the mean KF covariance).
        res = Lm - Lm.mean(axis=0) - (dUs - dUs.mean(axis=0)) @ B.T
        C_res = Pi[np.ix_(li, li)] - B @ Pi[np.ix_(nl, li)] - P.mean(axis=0)
        res = recolour(res, 0.5 * (C_res + C_res.T))
        Xn = Xs.copy()
        Xn[:, nl] = M[nl] + dU1
        Xn[:, li] = M[li] + dU1 @ B.T + res
        self.normalize(Xn)
        return Xn


@dataclass(frozen=True)
class StaticPCNMove:
    """Preconditioned Crank–Nicolson step of the static components s toward their
    stationary prior N(s̄, σ²), reversible with respect to it:

        s' = s̄ + a (s − s̄) + β σ ε,   a = √(1 − β²),   β = ``beta``

    and each particle's KF mean shifted by the minimum-P-norm Δ with C'ᵢ Δ = h(xᵢ) − h(x'ᵢ)
    (C' = ∂h/∂xˡ at the moved particle), which keeps its predicted observation."""

    beta: float
    static: Array  # (s,) model indices
    mean: Array  # (s,) s̄
    sd: Array  # (s,) σ
    linear: Array  # (l,) model indices of xˡ
    observe: Callable[[Array], Array]
    observe_jacobian: Callable[[Array], Array]

    def __call__(self, X: Array, P: Array, rng: np.random.Generator) -> Array:
        st = self.static
        beta = min(self.beta, 1.0)
        a = np.sqrt(1.0 - beta**2)
        Xn = X.copy()
        Xn[:, st] = (self.mean + a * (X[:, st] - self.mean)
                     + beta * self.sd * rng.standard_normal((X.shape[0], st.size)))
        dy = self.observe(X) - self.observe(Xn)  # (N, p)
        C = self.observe_jacobian(Xn)[:, :, self.linear]
        PCt = P @ np.swapaxes(C, -1, -2)
        M = C @ PCt
        # Minimum-P-norm Δ with C Δ = dy (a noiseless KF step towards the old prediction).
        Xn[:, self.linear] += np.einsum("nlp,np->nl", PCt,
                                        np.linalg.solve(M, dy[:, :, None])[..., 0])
        return Xn
