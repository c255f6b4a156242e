"""References the filters are judged against, batched over runs: the baseline (direct
integration of the model, ``docs/study.md``), the posterior Cramér–Rao bound and the
observability rank."""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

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


# ------------------------------------------------------------------ aided nav bound
@dataclass(frozen=True)
class AidedStep:
    """One step of the aided bound's recursion: a prediction over (t_a, t_b] of epoch
    ``epoch`` (its samples cut at the fix times) with F at the truth, or an update with the
    fix ``fix`` at t_b with gain K (21 × 6) and H (6 × 21) at the truth."""

    epoch: int
    t_a: float
    t_b: float
    F: Array | None = None
    K: Array | None = None
    H: Array | None = None
    fix: int | None = None


def _true_state(run: NavRun, traj, k_epoch: int, i: int | None, E: Array | None = None
                ) -> Array:
    """The true state (22,) at fix i (the trajectory's p, v, q at its time) or at the start of
    epoch ``k_epoch`` (i None), with the sensor errors ``E`` (default the run's) held over
    epoch ``k_epoch``."""
    x = run.x_true[k_epoch].copy()
    if E is not None:
        x[10:] = E
    if i is not None:
        x[0:3], x[3:6], x[6:10] = traj.r_ned[i], traj.v_ned[i], traj.q[i]
    return x


def _fix_traj(model: NavModel, scenario: str, fix_times: Array):
    from sinsd.sim.truth import trajectory

    p = model.params
    return trajectory(scenario, fix_times, lat0_rad=p.lat0_rad, h0_m=p.h0_m)


def _intervals(u: ImuEpoch, fix_times: Array, nxt: int, kind: str, tol: float = 1e-9):
    """The epoch ``u`` cut at the fix times inside it, as the fusion cuts it: a list of
    (part, fix index or None) — the fix fused at the part's end — and the next fix index.
    A fix at u.t0 comes first with part None."""
    from sinsd.aiding.timing import cut_epoch

    out: list[tuple[ImuEpoch | None, int | None]] = []
    rest: ImuEpoch | None = u
    while nxt < fix_times.size and fix_times[nxt] <= u.t[-1] + tol:
        t_m = float(fix_times[nxt])
        if t_m < u.t0 - tol:
            nxt += 1
            continue
        if rest is None:
            break
        if abs(t_m - rest.t0) <= tol:
            out.append((None, nxt))
        elif t_m < rest.t[-1] - tol:
            part, rest = cut_epoch(rest, t_m, kind)
            out.append((part, nxt))
        else:
            out.append((rest, nxt))
            rest = None
        nxt += 1
    if rest is not None:
        out.append((rest, None))
    return out, nxt


def aided_crb(model: NavModel, runs: list[NavRun], fix_times: Array, R: Array,
              errors: Array | None = None) -> tuple[Array, Array, dict]:
    """Posterior Cramér–Rao bound of the nav model aided by GNSS position and velocity fixes
    (zero lever arm) measured at ``fix_times`` (s) with white noise of covariance ``R``
    (6 × 6, NED position then velocity; the data's). Returns (3-D position bound (K,) m,
    horizontal bound (K,) m, info) at the runs' epoch ends; info carries ``final_cov`` (the
    21 × 21 tangent covariance at the last epoch: the sensor errors' bounds) and ``steps``
    (the recursion, :class:`AidedStep`, for :func:`aided_linearised_errors`).

    Tichavský, Muravchik & Nehorai (1998) in covariance form for additive Gaussian noise,
    the Jacobians at the truth:

        P⁻ = F P Fᵀ + G Gᵀ          (each interval between fixes; F, G at the true state
                                     with the true increments of that interval)
        P  = P⁻ − K H P⁻,   K = P⁻Hᵀ (H P⁻ Hᵀ + R)⁻¹,   H = ∂(p, v)/∂ξ at the truth

    from P₀ the filters' prior (the runs' mean). As in :func:`nav_crb` the truth's navigation
    part is common to the runs and F depends on a run only through the 1/(1 + s) of its
    sensor errors, so one F per interval at the runs' mean errors (or ``errors`` (K, 12),
    held per epoch) is used. The epochs are cut
    at the fix times as the fusion cuts them (:func:`sinsd.aiding.timing.cut_epoch`); a fix
    at an epoch's start is fused with that epoch. The bound on the NED position is
    √trace R P_ρρ Rᵀ (``ned_covariance``), the horizontal one √(P_NN + P_EE)."""
    from sinsd.aiding.gnss import NavGnssMeasurement, StackedMeasurement
    from sinsd.earth import earth_rate_ned

    run0 = runs[0]
    p = model.params
    X = np.stack([r.x_true for r in runs]).mean(axis=0)
    X[:, 6:10] = run0.x_true[:, 6:10]
    if errors is not None:
        X[:, 10:] = errors
    epochs = clean_epochs(model, run0, X[:, 10:])
    P = np.mean([r.P0 for r in runs], axis=0)
    w_ie = earth_rate_ned(p.lat0_rad)
    Rm = np.asarray(R, float)
    fix_times = np.sort(np.asarray(fix_times, float))
    traj = _fix_traj(model, run0.scenario, fix_times) if fix_times.size else None
    K_ep = run0.t.size
    Ps = np.empty((K_ep, *P.shape))
    Ps[0] = P
    steps: list[AidedStep] = []
    nxt = 0
    for k, u in enumerate(epochs[:K_ep - 1], start=1):
        x = X[k - 1]
        t_a = float(u.t0)
        parts, nxt = _intervals(u, fix_times, nxt, p.sample_kind)
        for part, i in parts:
            if part is not None:
                _, F = model.propagate_jacobian(x, part.duration, part)
                G = model.process_noise_factor(x, part.duration, part)
                P = F @ P @ F.T + G @ G.T
                steps.append(AidedStep(k - 1, t_a, float(part.t[-1]), F=F))
                t_a = float(part.t[-1])
            if i is None:
                continue
            x = _true_state(run0, traj, k - 1, i, X[k - 1, 10:])
            g = u.gyro0 if part is None else part.gyro[-1]
            h = StackedMeasurement(tuple(NavGnssMeasurement(kd, np.zeros(3), g, w_ie)
                                         for kd in ("position", "velocity")))
            H = h.jacobian(x)
            S = H @ P @ H.T + Rm
            Kg = sla.cho_solve(sla.cho_factor(S, lower=True), H @ P).T
            IKH = np.eye(P.shape[0]) - Kg @ H
            P = IKH @ P @ IKH.T + Kg @ Rm @ Kg.T
            P = 0.5 * (P + P.T)
            steps.append(AidedStep(k - 1, t_a, t_a, K=Kg, H=H, fix=i))
        Ps[k] = P
    C = ned_covariance(X, Ps)
    pos3 = np.sqrt(np.trace(C[:, 0:3, 0:3], axis1=-2, axis2=-1))
    hor = np.sqrt(C[:, 0, 0] + C[:, 1, 1])
    return pos3, hor, {"method": "posterior CRB (covariance form) with GNSS position and "
                                 "velocity at the fix times, Jacobians at the truth",
                       "fixes": int(fix_times.size), "final_cov": Ps[-1], "steps": steps,
                       "ned_cov": C}


def aided_linearised_errors(model: NavModel, run: NavRun, fixes_ned: Array,
                            fix_times: Array, steps: list[AidedStep]) -> Array:
    """(K, 3) NED position error, at the run's epoch ends, of the bound's own linear
    estimator on this run's noise: e ← F e + d over each interval and e ← (I − K H) e + K n
    at each fix, with e₀ = x₀ ⊖ x_true, d = f(x(t_a), u_(t_a, t_b]) ⊖ x(t_b) the step's
    noise as it fell in the run (its increments, white noise and Gauss–Markov innovation;
    f with the epoch's increments corrected to first order) and n = the fix's noise
    (``fixes_ned`` (F, 6): the fixes' NED position and velocity minus the truth). Its mean
    square is the bound's to first order, and its run-to-run scatter is that of the
    filters' errors on the same runs: the ratio of the two RMSEs measures a filter against
    the bound without the Monte Carlo error of either (docs/study.md)."""
    from sinsd.models.nav import NavModel as _NM

    lin = _NM(dataclasses.replace(model.params, relinearize_sd=math.inf))
    fix_times = np.asarray(fix_times, float)
    traj = _fix_traj(model, run.scenario, fix_times) if fix_times.size else None
    e = model.difference(run.x0, run.x_true[0])
    out = np.empty((run.t.size, 3))
    out[0] = _ned_pos(run.x_true[0], e)
    nxt = 0
    si = 0
    for k, u in enumerate(run.epochs, start=1):
        parts, nxt = _intervals(u, fix_times, nxt, model.params.sample_kind)
        x_a = run.x_true[k - 1]
        for part, i in parts:
            if part is not None:
                st = steps[si]
                si += 1
                at_end = i is None or part.t[-1] >= u.t[-1]
                x_b = run.x_true[k] if at_end else _true_state(run, traj, k - 1, i)
                d = lin.difference(lin.propagate(x_a, part.duration, part), x_b)
                e = st.F @ e + d
                x_a = x_b
            if i is None:
                continue
            st = steps[si]
            si += 1
            n = fixes_ned[i]
            e = e + st.K @ (n - st.H @ e)
        out[k] = _ned_pos(run.x_true[k], e)
    return out


def _ned_pos(x: Array, e: Array) -> Array:
    """The NED position error of the tangent error e (21,) at state x: R ρ_p."""
    return quat.dcm(x[6:10]) @ e[0:3]


__all__ = ["AidedStep", "aided_crb", "aided_linearised_errors", "baseline", "crb",
           "nav_crb", "observability"]
