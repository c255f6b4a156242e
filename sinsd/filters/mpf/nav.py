"""The MPF on the nav model (docs/mpf.md): particles on the attitude, a Kalman filter per
particle on position, velocity and all the sensor errors.

Partition (:data:`NAV_PARTITION`, tangent blocks of :mod:`sinsd.models.nav`)::

    xⁿ = q                              tangent δθ, 3
    xˡ = (p, v, s_a, s_g, b_a, b_g)     18, a vector space (tangent = parameters)

Given R_i, p_j and v_j are affine in (p_i, v_i, δa, δg) (Δv + J^v δe, Δp + J^p δe rotated by
R_i; gravity linearised in p_D, exact to γ'' T² δp_D²), and the attitude depends on the gyro
errors through Exp(J^R_g δg), linear to first order over an interval between fixes (the
"full" case: the attitude's dynamics depend on xˡ). The KF runs on xˡ itself (NED p and v), so
the model's left-invariant Jacobians are carried to the NED errors (δp, δv, δθ, δe) by
T = :func:`ned_transform` (orthogonal): F_NED = T(x⁺) F Tᵀ(x), G_NED = T(x⁺) G, H_NED = H Tᵀ(x).
Per particle, with J = F_NED[:, xˡ] the xˡ columns, the predicted joint over (δxⁿ, xˡ) is

    N(f(xᵢ), Σᵢ),   Σᵢ = Jᵢ Pᵢ Jᵢᵀ + G_NED,ᵢ G_NED,ᵢᵀ + σ_j² |T| I_δθ

(the last term the attitude jitter, a rotation-vector random walk of σ_j rad/√s on the δθ
block). The KF on xˡ given the drawn xⁿ is the Schur complement of Σᵢ (which carries the
attitude's dependence on the gyro errors and the increments' noise): with L its Cholesky
factor ordered [n, l] and δn = L_nn ε,

    xⁿ = f(xᵢ)ⁿ ⊕ δn,   x̂ˡ = f(xᵢ)ˡ + L_ln ε,   P = L_ll L_llᵀ.

**Update** with an observation y = h(x) + e, e ~ N(0, R) (the model's ``observe``, or a
:class:`~sinsd.models.base.Measurement` such as a GNSS fix, with
Jacobian H = ∂h/∂δx in the tangent space): the proposal is Σᵢ conditioned on y with h
linearised at f(xᵢ), δn drawn from it (antithetic normals), weight factor N(δn; 0, Σ_nn)/q(δn);
then log wᵢ += log N(y; h(xᵢ), Cᵢ Pᵢ Cᵢᵀ + R), C = H[:, xˡ], and the per-particle KF update.
A model without an observation (``n_obs = 0``) is only predicted; two predicts in a row draw
xⁿ from the prior (the weights are then unchanged).

**Resample-move** (ESS < N/2, ``roughening`` h > 0): at an update of a predicted belief the
survivors are moved to the Gaussian update of the predicted mixture (:meth:`NavEngine._target`,
:meth:`NavEngine._match`): the equal-weight mixture gets its mean and covariance exactly, the
attitudes z' = √(1 − h²) z + h ε, the KF means the target's regression on δθ plus a draw of the
target's conditional covariance less the mean KF covariance. Otherwise the Liu–West kernel on
the tangent of xⁿ at the weighted mean x̄ⁿ, δ' = √(1 − h²) δ + h Lₙ ε, each KF mean moved along
the mixture's regression of xˡ on δ, x̂ˡ += B (δ' − δ), B = Π_ln Π_nn⁺.

Output: the mixture's mean (``model.mean``) and covariance in the model's tangent at it,
Σ wᵢ [(xᵢ ⊖ x̄)(xᵢ ⊖ x̄)ᵀ + Aᵢ blkdiag(0, Pᵢ) Aᵢᵀ] (Σᵢ instead of Pᵢ for a predicted belief),
Aᵢ = ∂(x ⊖ x̄)/∂(δp, δv) at xᵢ = J_l(φᵢ)⁻¹ R̄ᵀ on p and v (φᵢ = Log(R̄ᵀ Rᵢ)), I elsewhere.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sinsd import quat
from sinsd.filters.base import Array, FilterError, StepDiagnostics
from sinsd.filters.linalg import batched_factor, batched_symmetrize, batched_whiten
from sinsd.filters.mpf.belief import mixture_innovation, whitened_kf_update
from sinsd.filters.mpf.moves import MOVE_REL_FLOOR, antithetic_normal
from sinsd.filters.mpf.partition import Partition, indices
from sinsd.filters.pf import WeightedBelief, factor_min_diag, resample_due
from sinsd.filters.resampling import effective_sample_size, normalize_log_weights
from sinsd.models.base import Measurement
from sinsd.models.nav import (
    BA,
    BG,
    DBA,
    DBG,
    DP,
    DSA,
    DSG,
    DTH,
    DV,
    SA,
    SG,
    NavModel,
    P,
    Q,
    V,
    _require_epoch,
    increment_noise_factor,
    ned_transform,
    so3_left_jacobian_inv,
)

NAV_PARTITION = Partition(nonlinear=indices(Q), linear=indices(P, V, SA, SG, BA, BG),
                          unit_norm=(indices(Q),))

# Tangent indices of xⁿ (δθ) and xˡ (p, v, s_a, s_g, b_a, b_g), the parameter indices of xˡ
# and of the vector part of xⁿ (none: the particle part is the attitude alone).
NT = np.array(indices(DTH), dtype=np.intp)
LT = np.array(indices(DP, DV, DSA, DSG, DBA, DBG), dtype=np.intp)
LX = np.array(indices(P, V, SA, SG, BA, BG), dtype=np.intp)
EX = np.array((), dtype=np.intp)
PERM = np.concatenate([NT, LT])


@dataclass(frozen=True, eq=False)
class NavMixture(WeightedBelief):
    """N particles of the nav model. Drawn (``pending`` False): ``X`` (N, 22) holds xⁿ and
    the KF means x̂ˡ, ``P`` (N, 12, 12) the KF covariances over xˡ. Predicted (``pending``):
    particle i is N(X[i], P[i]) with P (N, 21, 21) over the whole tangent space."""

    X: Array
    P: Array
    log_weights: Array
    model: NavModel
    pending: bool = False
    estimate: tuple[Array, Array] | None = field(default=None, repr=False)
    normalize: None = field(default=None, repr=False)

    def _sample_moments(self) -> tuple[Array, Array]:
        return nav_mixture_moments(self.model, self.X, self.P, self.weights, self.pending)


def nav_mixture_moments(model: NavModel, X: Array, P: Array, w: Array, pending: bool
                        ) -> tuple[Array, Array]:
    """(x̄, Σ wᵢ [(xᵢ ⊖ x̄)(xᵢ ⊖ x̄)ᵀ + Aᵢ Pᵢ Aᵢᵀ]) with Pᵢ over the whole NED tangent
    (``pending``) or xˡ, Aᵢ as in the module docstring."""
    m = model.mean(X, w)
    D = model.difference(X, m)
    cov = (D.T * w) @ D
    A = so3_left_jacobian_inv(D[:, DTH]) @ quat.dcm(m[Q]).T  # (N, 3, 3)
    idx = np.arange(21) if pending else LT
    B = np.broadcast_to(np.eye(idx.size), (X.shape[0], idx.size, idx.size)).copy()
    for blk in (DP, DV):
        B[:, blk, blk] = A  # p and v lead both orderings
    cov[np.ix_(idx, idx)] += np.tensordot(w, B @ P @ np.swapaxes(B, -1, -2), axes=1)
    return m, 0.5 * (cov + cov.T)


class NavEngine:
    """The MPF's initialise, predict and update on the nav model (module docstring)."""

    def __init__(self, model: NavModel, *, particles: int, resample, roughening: float,
                 attitude_jitter: float, resample_threshold: float = 1.0) -> None:
        self.model = model
        self.particles = particles
        self.resample_threshold = resample_threshold
        self._resample = resample
        self.roughening = roughening
        self.jitter = attitude_jitter

    def _belief(self, X: Array, P: Array, lw: Array, *, pending: bool = False,
                estimate: tuple[Array, Array] | None = None) -> NavMixture:
        return NavMixture(X, P, lw, self.model, pending, estimate)

    def _retract_n(self, X: Array, dn: Array) -> Array:
        """X with its xⁿ moved by the tangent δn (N, 9): q ⊗ Exp(δθ), s_g, b_g added."""
        out = X.copy()
        out[:, Q] = quat.multiply(X[:, Q], quat.from_rotvec(dn[:, 0:3]))
        out[:, EX] += dn[:, 3:]
        self.model.normalize(out)
        return out

    def _draw(self, m: Array, L: Array, eps: Array) -> tuple[Array, Array]:
        """xⁿ = mⁿ ⊕ L_nn ε, x̂ˡ = mˡ + L_ln ε, P = L_ll L_llᵀ (L ordered [n, l])."""
        k = NT.size
        X = self._retract_n(m, np.einsum("nij,nj->ni", L[:, :k, :k], eps))
        X[:, LX] += np.einsum("nij,nj->ni", L[:, k:, :k], eps)
        Ll = L[:, k:, k:]
        return X, Ll @ np.swapaxes(Ll, -1, -2)

    def resolve(self, belief: NavMixture, rng: np.random.Generator) -> NavMixture:
        """Draw the particle part of a predicted belief from its prior (no observation)."""
        if not belief.pending:
            return belief
        L = batched_factor(belief.P[:, PERM][:, :, PERM], {})
        X, P_ = self._draw(belief.X, L, antithetic_normal(rng, belief.X.shape[0], NT.size))
        return self._belief(X, P_, belief.log_weights)

    def initialize(self, x0: Array, P0: Array, rng: np.random.Generator) -> NavMixture:
        n = self.particles
        X = np.broadcast_to(self.model.normalize(np.asarray(x0, float).copy()),
                            (n, self.model.n)).copy()
        T0 = ned_transform(X[0])
        P0 = T0 @ np.asarray(P0, float) @ T0.T  # the KF's NED errors
        P0 = 0.5 * (P0 + P0.T)
        pred = self._belief(X, np.broadcast_to(P0, (n, *P0.shape)), np.full(n, -np.log(n)),
                            pending=True)
        return self.resolve(pred, rng)

    def predict(self, belief: NavMixture, dt: float, u: object, rng: np.random.Generator
                ) -> NavMixture:
        b = self.resolve(belief, rng)
        m = self.model
        epoch = _require_epoch(u, dt)
        inc = m.increments(epoch, m._lin_point(b.X))  # one set for the cloud
        Xp, k = m._propagate(b.X, inc)
        # F_NED = T(x⁺) F Tᵀ(x) is the model's NED transition itself; G_NED = T(x⁺) G has the
        # rows L_θ, R_i L_v, R_i L_p (R_j R_jᵀ = I) and the Gauss–Markov SDs.
        J = m._transition(b.X, inc, k)[:, :, LT]  # (N, 21, 12)
        L = increment_noise_factor(epoch, inc)
        GL = np.empty((b.X.shape[0], m.dim, 9))
        GL[:, DP] = k["R_i"] @ L[6:9]
        GL[:, DV] = k["R_i"] @ L[3:6]
        GL[:, DTH] = L[0:3]
        GL[:, 9:] = 0.0
        Sig = (J @ b.P) @ np.swapaxes(J, -1, -2) + GL @ np.swapaxes(GL, -1, -2)
        ie = np.arange(9, m.dim)
        Sig[:, ie, ie] += m.markov_noise_sd(inc.dt) ** 2
        if self.jitter > 0.0:
            i = np.arange(DTH.start, DTH.stop)  # Σ is in the model's tangent order
            Sig[:, i, i] += self.jitter**2 * abs(dt)
        return self._belief(Xp, batched_symmetrize(Sig), b.log_weights, pending=True)

    def _h(self, X: Array, measurement: Measurement | None) -> Array:
        """h of every particle (N, p): the model's observation or ``measurement``'s."""
        return (self.model if measurement is None else measurement).observe(X)

    def _H(self, X: Array, measurement: Measurement | None) -> Array:
        """∂h/∂(δp, δv, δθ, δe) in NED of every particle (N, p, 21): H Tᵀ(x)."""
        if measurement is None:
            H = self.model.observe_jacobian(X)
        else:
            batch = getattr(measurement, "jacobian_batch", None)
            H = batch(X) if batch is not None else np.stack([measurement.jacobian(x)
                                                             for x in X])
        return H @ np.swapaxes(ned_transform(X), -1, -2)

    def update(self, belief: NavMixture, y: Array, R: Array, rng: np.random.Generator,
               measurement: Measurement | None = None) -> tuple[NavMixture, StepDiagnostics]:
        repairs: dict[str, int] = {}
        y, R = np.asarray(y, float), np.asarray(R, float)
        lw = belief.log_weights
        w0 = np.exp(lw)
        target = (self._target(belief, y, R, w0, measurement)
                  if belief.pending and self.roughening > 0.0 else None)
        if belief.pending:
            X, P_, log_ratio, Yh0, S0 = self._propose(belief, y, R, rng, repairs, measurement)
        else:
            X, P_, log_ratio, Yh0, S0 = belief.X, belief.P, 0.0, None, None
        Yh = self._h(X, measurement)
        nu = y - Yh
        C = self._H(X, measurement)[:, :, LT]  # (N, p, 12)
        S, LS, Wt = whitened_kf_update(P_, C, nu, R)
        e, Ut = Wt[:, :, 0], Wt[:, :, 1:]
        loglik = -0.5 * np.einsum("ni,ni->n", e, e) - np.log(
            np.diagonal(LS, axis1=-2, axis2=-1)).sum(axis=-1)
        if Yh0 is None or S0 is None:
            Yh0, S0 = Yh, S
        _, _, Smix, innov, nis = mixture_innovation(w0, Yh0, S0, y)
        Xu = X.copy()
        Xu[:, LX] += np.einsum("npl,np->nl", Ut, e)
        Pu = batched_symmetrize(P_ - np.swapaxes(Ut, -1, -2) @ Ut)
        try:
            lw, w = normalize_log_weights(lw + loglik + log_ratio)
        except ValueError as exc:
            raise FilterError(f"mpf: {exc}") from None
        ess = effective_sample_size(w)
        estimate = nav_mixture_moments(self.model, Xu, Pu, w, False)
        if resample_due(ess, self.particles, self.resample_threshold):
            idx = self._resample(w, rng)
            Xs, Pu = Xu[idx], Pu[idx]
            if target is not None:
                Xs = self._match(Xs, Pu, target, rng)
            elif self.roughening > 0.0:
                Xs = self._move(Xu, w, idx, rng)
            Xu, lw = Xs, np.full(self.particles, -np.log(self.particles))
        diag = StepDiagnostics(innov, Smix, nis, factor_min_diag(estimate[1]), repairs, ess)
        return self._belief(Xu, Pu, lw, estimate=estimate), diag

    def _propose(self, belief: NavMixture, y: Array, R: Array, rng: np.random.Generator,
                 repairs: dict[str, int], measurement: Measurement | None = None
                 ) -> tuple[Array, Array, Array, Array, Array]:
        """Draw δn from N(f(xᵢ), Σᵢ) conditioned on y (h linearised at f(xᵢ)); returns
        (X, P, log N(δn; 0, Σ_nn) − log q(δn), ŷ, S) of the joint's predictive."""
        k = NT.size
        m = belief.X
        Sig = belief.P[:, PERM][:, :, PERM]
        L = batched_factor(Sig, repairs)
        H = self._H(m, measurement)[:, :, PERM]  # (N, p, 21)
        Yh = self._h(m, measurement)
        SHt = Sig @ np.swapaxes(H, -1, -2)
        S = H @ SHt + R
        LS = np.linalg.cholesky(S)
        Bt = np.linalg.solve(LS, np.concatenate([(y - Yh)[:, :, None],
                                                 np.swapaxes(SHt[:, :k], -1, -2)], axis=2))
        e, Bn = Bt[:, :, 0], Bt[:, :, 1:]
        mq = np.einsum("npk,np->nk", Bn, e)  # the conditional's mean of δn
        Sq = Sig[:, :k, :k] - np.swapaxes(Bn, -1, -2) @ Bn
        Lq = batched_factor(batched_symmetrize(Sq), repairs)
        eps = antithetic_normal(rng, m.shape[0], k)
        dn = mq + np.einsum("nij,nj->ni", Lq, eps)
        zq, logdet_q = batched_whiten(Lq, dn - mq)
        z, logdet_p = batched_whiten(L[:, :k, :k], dn)
        log_ratio = (-0.5 * np.einsum("ni,ni->n", z, z) - logdet_p
                     + 0.5 * np.einsum("ni,ni->n", zq, zq) + logdet_q)
        X, P_ = self._draw(m, L, z)
        return X, P_, log_ratio, Yh, S

    def _target(self, belief: NavMixture, y: Array, R: Array, w: Array,
                measurement: Measurement | None) -> tuple[Array, Array, Array]:
        """The Gaussian (linear-MMSE) update of the predicted mixture: (x̄, μ, Π⁺) with x̄ its
        manifold mean, μ (21,) the updated mean and Π⁺ (21, 21) the updated covariance, both
        as NED errors about x̄ (δθ the body rotation vector at x̄). With Dᵢ = mᵢ ⊖ x̄ and
        the particles' predicted Σᵢ, ŷᵢ, Hᵢ:

            Π = Σ wᵢ (Σᵢ + D̃ᵢ D̃ᵢᵀ),   C = Σ wᵢ (Σᵢ Hᵢᵀ + D̃ᵢ δŷᵢᵀ),
            S = Σ wᵢ (Hᵢ Σᵢ Hᵢᵀ + δŷᵢ δŷᵢᵀ) + R,   K = C S⁻¹,
            μ = D̄ + K (y − ŷ),   Π⁺ = Π − K Cᵀ     (D̃ = D − D̄, δŷ = ŷᵢ − ŷ)."""
        X, Sig = belief.X, belief.P
        xbar = self.model.mean(X, w)
        D = np.zeros((X.shape[0], 21))
        D[:, NT] = self.model.difference(X, xbar)[:, NT]
        D[:, LT] = X[:, LX] - xbar[LX]
        Dm = w @ D
        Dc = D - Dm
        H = self._H(X, measurement)
        Yh = self._h(X, measurement)
        yhat = w @ Yh
        dy = Yh - yhat
        SHt = Sig @ np.swapaxes(H, -1, -2)
        Pi = np.tensordot(w, Sig, axes=1) + (Dc.T * w) @ Dc
        C = np.tensordot(w, SHt, axes=1) + (Dc.T * w) @ dy
        S = np.tensordot(w, H @ SHt, axes=1) + (dy.T * w) @ dy + R
        K = np.linalg.solve(0.5 * (S + S.T), C.T).T
        mu = Dm + K @ (y - yhat)
        Pp = Pi - K @ C.T
        return xbar, mu, 0.5 * (Pp + Pp.T)

    def _match(self, Xs: Array, Ps: Array, target: tuple[Array, Array, Array],
               rng: np.random.Generator) -> Array:
        """The resampled particles moved so that the equal-weight mixture has exactly the
        target's mean and covariance (module docstring, "Resample-move"): the attitudes
        z' = √(1 − h²) z + h ε (z the survivors' whitened δθ), the KF means the target's
        regression on δθ plus a draw of the target's conditional covariance less the mean
        KF covariance (clamped PSD), the joint draw whitened exactly; Pᵢ kept."""
        xbar, mu, Pi = target
        N, k = Xs.shape[0], NT.size
        h = min(self.roughening, 1.0)
        d = self.model.difference(Xs, xbar)[:, NT]
        z = _whiten_rows(d) if h < 1.0 else None
        E = antithetic_normal(rng, N, 21)
        if z is not None:
            E[:, :k] = np.sqrt(1.0 - h * h) * z + h * E[:, :k]
        E = _whiten_rows(E)
        if E is None:
            return Xs
        Ptt, Plt = Pi[np.ix_(NT, NT)], Pi[np.ix_(LT, NT)]
        Lt = _psd_factor(Ptt)
        B = Plt @ np.linalg.pinv(Ptt)
        Lq = _psd_factor(Pi[np.ix_(LT, LT)] - B @ Plt.T - Ps.mean(axis=0))
        dth = mu[NT] + E[:, :k] @ Lt.T
        out = np.broadcast_to(xbar, Xs.shape).copy()
        out[:, LX] = xbar[LX] + mu[LT] + (dth - mu[NT]) @ B.T + E[:, k:] @ Lq.T
        out[:, Q] = quat.multiply(np.broadcast_to(xbar[Q], (N, 4)), quat.from_rotvec(dth))
        return self.model.normalize(out)

    def _move(self, X: Array, w: Array, idx: Array, rng: np.random.Generator) -> Array:
        """The Liu–West move of the resampled particles X[idx] (module docstring)."""
        xbar = self.model.mean(X, w)
        Dn = self.model.difference(X, xbar)[:, NT]  # (N, 9)
        Dl = X[:, LX] - xbar[LX]  # xˡ in its own (NED) coordinates
        Pnn = (Dn.T * w) @ Dn
        Pln = (Dl.T * w) @ Dn
        lam, V = np.linalg.eigh(0.5 * (Pnn + Pnn.T))
        top = float(lam[-1])
        keep = lam > MOVE_REL_FLOOR * max(top, 0.0)
        if top <= 0.0 or not keep.any():
            return X[idx]
        Vr, sr = V[:, keep], np.sqrt(lam[keep])
        h = min(self.roughening, 1.0)
        d = Dn[idx]
        d1 = np.sqrt(1.0 - h * h) * d + h * (rng.standard_normal((idx.size, sr.size)) * sr) @ Vr.T
        B = (Pln @ Vr / lam[keep]) @ Vr.T  # (12, 9)
        xn = np.broadcast_to(xbar, X[idx].shape).copy()
        xn = self._retract_n(xn, d1)
        xn[:, LX] = X[idx][:, LX] + (d1 - d) @ B.T
        return xn


def _whiten_rows(Z: Array) -> Array | None:
    """Z (N, m) affinely mapped to exactly zero mean and unit sample covariance (1/N), or
    None when its sample covariance is singular."""
    Zc = Z - Z.mean(axis=0)
    C = Zc.T @ Zc / Z.shape[0]
    try:
        L = np.linalg.cholesky(0.5 * (C + C.T))
    except np.linalg.LinAlgError:
        return None
    return np.linalg.solve(L, Zc.T).T


def _psd_factor(A: Array) -> Array:
    """L with L Lᵀ = A clamped to its non-negative eigenvalues."""
    lam, V = np.linalg.eigh(0.5 * (A + A.T))
    return V * np.sqrt(np.clip(lam, 0.0, None))
