"""References the filters are judged against, batched over runs: the baseline (direct
integration of the model, ``docs/study.md``), the posterior Cramér–Rao bound and the
observability rank."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from sinsd import quat
from sinsd.models.nav import ImuEpoch, NavModel, ned_covariance
from sinsd.models.paper import SinsModel
from sinsd.sim.navrun import NavRun, clean_epochs
from sinsd.sim.scenario import MonteCarloRun
from sinsd.state import BLOCKS, A, Q, R, W

Array = NDArray[np.float64]


# ------------------------------------------------------------------ baseline
def _corrected(model: SinsModel, y: Array, q: Array) -> tuple[Array, Array]:
    """Readings corrected by the nominal (table-mean) parameters: a, ω (rel. nav), body."""
    mu = model.params.sensor.mean_vector()
    a = (y[..., :3] - mu[6:9]) / (1.0 + mu[0:3])
    w = (y[..., 3:] - mu[9:12]) / (1.0 + mu[3:6])
    if model.params.earth_rate_in_obs:
        w = w - quat.rotate_t(q, np.broadcast_to(model.earth_rate, (*q.shape[:-1], 3)))
    return a, w


def baseline(model: SinsModel, runs: list[MonteCarloRun]) -> tuple[Array, Array]:
    """Direct integration of eq. (1), no filter, all runs at once.

    Starts from each run's initial estimate x0 (the filters' start: common random numbers).
    Each epoch, a and ω are set to the reading corrected by the nominal sensor parameters,
    a = (Y_a − b̄_a)/(1 + s̄_a), ω = (Y_ω − b̄_ω)/(1 + s̄_ω) − C(Q)ᵀω_ie, and the same RK4
    ``propagate`` the filters use carries (r, v, Q) to the next epoch.

    Returns (position error (M, K, 3) m, per-step times of one unbatched run (K−1,) s).
    """
    X = np.stack([r.x0 for r in runs])
    Y = np.stack([r.y for r in runs])  # (M, K, 6)
    T = np.stack([r.x_true for r in runs])
    t = runs[0].t
    M, K = Y.shape[:2]
    err = np.empty((M, K, 3))
    for k in range(K):
        X[:, A], X[:, W] = _corrected(model, Y[:, k], X[:, Q])
        err[:, k] = X[:, R] - T[:, k, R]
        if k + 1 < K:
            X = model.normalize(model.propagate(X, float(t[k + 1] - t[k])))
    # Per-step cost of the baseline for one vehicle (compute-time figure): run 0 unbatched.
    x = runs[0].x0.copy()
    step = np.empty(K - 1)
    for k in range(1, K):
        t0 = time.perf_counter()
        x[A], x[W] = _corrected(model, runs[0].y[k - 1], x[Q])
        x = model.normalize(model.propagate(x, float(t[k] - t[k - 1])))
        step[k - 1] = time.perf_counter() - t0
    return err, step


# ------------------------------------------------------------------ Cramér–Rao bound
def _info_factor(model: SinsModel, X: Array, Rm: Array) -> Array:
    """Ht with Htᵀ Ht = E[Hᵀ R⁻¹ H] over the runs' truths X (M, 28).

    The 28 × 28 average information is factored by its eigen-decomposition (it is PSD of
    rank ≤ 28; eigenvalues below rounding are dropped), so it is never inverted.
    """
    H = model.observe_jacobian(X)  # (M, 6, 28)
    LR = np.linalg.cholesky(Rm)
    Aw = np.linalg.solve(LR[None], H).reshape(-1, H.shape[-1])  # (6M, 28), whitened
    info = Aw.T @ Aw / X.shape[0]
    w, V = np.linalg.eigh(0.5 * (info + info.T))
    keep = w > w[-1] * 1e-15
    return np.sqrt(w[keep])[:, None] * V[:, keep].T


def _info_update(P: Array, Ht: Array) -> Array:
    """Covariance form of J ← J + Htᵀ Ht (Joseph form, unit noise)."""
    S = Ht @ P @ Ht.T + np.eye(Ht.shape[0])
    K = sla.cho_solve(sla.cho_factor(S, lower=True), Ht @ P).T
    IKH = np.eye(P.shape[0]) - K @ Ht
    P = IKH @ P @ IKH.T + K @ K.T
    return 0.5 * (P + P.T)


# PSD standing in for "no random walk" in the truth's specific force and rate (exactly zero
# would make the chain factors' Cholesky undefined); 1e-30 is far below rounding.
TRUTH_WALK_PSD = 1e-30


def truth_model(model: SinsModel) -> SinsModel:
    """The data-generating system the bound is taken for: the simulator holds the specific
    force and body rate constant (no random walk) and draws the sensor errors' Gauss–Markov
    drift exactly as the model states it. The filters' random-walk tuning (q_accel, q_gyro)
    is their assumption, not the truth's: a bound computed with it is not a bound for this
    data (it came out above the filters in `circle`, RMSE/CRB ≈ 0.90)."""
    return SinsModel(dataclasses.replace(model.params, q_accel=TRUTH_WALK_PSD,
                                         q_gyro=TRUTH_WALK_PSD))


def crb(model: SinsModel, runs: list[MonteCarloRun]) -> tuple[Array, dict]:
    """Posterior CRB on the 3-D position RMSE, sqrt(trace of the r-block of J⁻¹), per epoch.

    ``model`` must describe the data-generating system (see :func:`truth_model`).

    Tichavský, Muravchik & Nehorai (1998) for additive Gaussian noise, in covariance form:
    P⁻ = F P Fᵀ + Q_d,  P = (P⁻⁻¹ + E[Hᵀ R⁻¹ H])⁻¹, with F, Q_d = G Gᵀ and H at the truth.
    The general recursion averages D11 = E[FᵀQ⁻¹F], D12 = −E[Fᵀ]Q⁻¹ over truths; here the
    truth's navigation part (r, v, Q, a, ω), on which F and G depend, is the same in every
    run (only the sensor errors differ, and they enter F only through the constant
    Gauss–Markov decay), so the expectation is exact with one F per epoch — the code checks
    that and reports the spread. H depends on each run's scale factors and is averaged.
    J₀⁻¹ is the filters' prior P0 (averaged over runs).
    """
    T = np.stack([r.x_true for r in runs])  # (M, K, 28)
    t = runs[0].t
    spread = float(np.max(np.ptp(T[:, :, :16], axis=0)))
    Rm = runs[0].R
    P = np.mean([r.P0 for r in runs], axis=0)
    K = t.size
    out = np.empty(K)
    for k in range(K):
        if k > 0:
            x = T[:, k - 1].mean(axis=0)
            dt = float(t[k] - t[k - 1])
            _, F = model.propagate_jacobian(x, dt)
            G = model.process_noise_factor(x, dt)
            P = F @ P @ F.T + G @ G.T
        P = _info_update(P, _info_factor(model, T[:, k], Rm))
        out[k] = float(np.sqrt(np.trace(P[R, R])))
    return out, {"truth_nav_spread": spread, "method": "Tichavsky 1998, covariance form",
                 "process_model": "truth: constant specific force and rate, Gauss-Markov "
                                  "sensor errors"}


# ------------------------------------------------------------------ observability
def observability(model: SinsModel, run: MonteCarloRun, rtol: float | None) -> dict:
    """Rank of O = [H₀; H₁Φ₁,₀; …; H_{K−1}Φ_{K−1,0}] at the run's truth.

    Rows are whitened by R^(−1/2) and columns scaled by the prior SD sqrt(diag P0), so O is
    dimensionless ("information per prior SD") and one relative tolerance means the same for
    every state. Rank = #{σᵢ > tol}, tol = rtol·σ_max, or numpy's matrix_rank default
    σ_max·max(rows, cols)·eps when ``rtol`` is None. The null space's weight per state block
    (Σ of squared null-vector components) shows which states are unobservable.
    """
    T, t = run.x_true, run.t
    LR = np.linalg.cholesky(run.R)
    Phi = np.eye(model.n)
    rows = []
    for k in range(t.size):
        if k > 0:
            _, F = model.propagate_jacobian(T[k - 1], float(t[k] - t[k - 1]))
            Phi = F @ Phi
        rows.append(sla.solve_triangular(LR, model.observe_jacobian(T[k]) @ Phi, lower=True))
    O = np.vstack(rows) * np.sqrt(np.diagonal(run.P0))[None, :]
    _, s, Vt = np.linalg.svd(O)
    tol = (rtol * s[0]) if rtol is not None else s[0] * max(O.shape) * np.finfo(float).eps
    rank = int(np.sum(s > tol))
    null = Vt[rank:]
    weights = {name: round(float(np.sum(null[:, sl] ** 2)), 3) for name, sl in BLOCKS.items()}
    return {"rank": rank, "n_states": model.n, "tol": float(tol),
            "tol_rule": (f"sigma_i > {rtol:g} * sigma_max" if rtol is not None
                         else "sigma_i > sigma_max * max(rows, cols) * eps (numpy)"),
            "singular_values": [float(v) for v in s],
            "null_space_by_block": weights}



# ------------------------------------------------------------------ nav model bound
def _nav_covariance(model: NavModel, X: Array, epochs: tuple[ImuEpoch, ...], P0: Array
                    ) -> Array:
    """P_k (K, 21, 21) of P_k = F P_{k−1} Fᵀ + G Gᵀ, F and G of each epoch at the state X
    (K, 22) with the epochs' increments."""
    P = P0.copy()
    out = np.empty((X.shape[0], *P.shape))
    out[0] = P
    for k, u in enumerate(epochs, start=1):
        _, F = model.propagate_jacobian(X[k - 1], u.duration, u)
        G = model.process_noise_factor(X[k - 1], u.duration, u)
        P = F @ P @ F.T + G @ G.T
        out[k] = 0.5 * (P + P.T)
    return out


def nav_crb(model: NavModel, runs: list[NavRun], check: bool = True) -> tuple[Array, dict]:
    """Cramér–Rao bound on the 3-D position RMSE of the nav model, per epoch (K,), m.

    The model has no observation, so the posterior bound's information recursion reduces to
    the covariance of the linearisation at the truth: P_k = F P_{k−1} Fᵀ + G Gᵀ, P₀ the
    filters' prior, with F = ``propagate_jacobian`` and G = ``process_noise_factor`` at the
    true state and the true increments (the noise-free samples with the true sensor errors,
    pre-integrated at those errors). The truth's navigation part is the same in every run;
    F depends on a run only through its sensor errors (the 1/(1 + s) of the corrections), so
    one F per epoch at the runs' mean errors stands for all; the bound is
    √trace of the NED position covariance R P_ρρ Rᵀ (``ned_covariance``). The first and last
    ``check_runs`` // 2 … runs are also propagated with their own F and G, and the largest
    relative difference of their bound from the shared one is reported
    (``per_run_max_rel_diff``).
    """
    X = np.stack([r.x_true for r in runs]).mean(axis=0)
    X[:, 6:10] = runs[0].x_true[:, 6:10]
    P0 = np.mean([r.P0 for r in runs], axis=0)
    P = ned_covariance(X, _nav_covariance(model, X, clean_epochs(model, runs[0], X[:, 10:]), P0))
    out = np.sqrt(np.trace(P[:, 0:3, 0:3], axis1=-2, axis2=-1))
    diffs = []
    picks = sorted({0, len(runs) - 1}) if check else []
    for r in (runs[j] for j in picks):
        Pj = ned_covariance(r.x_true, _nav_covariance(model, r.x_true, clean_epochs(model, r),
                                                      r.P0))
        cj = np.sqrt(np.trace(Pj[:, 0:3, 0:3], axis1=-2, axis2=-1))
        diffs.append(float(np.max(np.abs(cj / out - 1.0))))
    return out, {"method": "covariance of the linearisation at the truth (no measurements)",
                 "process_model": "true increments: noise-free samples with the true sensor "
                                  "errors; Gauss-Markov sensor errors",
                 "sample_rate_hz": runs[0].rate_hz, "sample_kind": runs[0].kind,
                 "per_run_max_rel_diff": max(diffs) if diffs else None}


__all__ = ["baseline", "crb", "nav_crb", "observability"]
