"""Statistics of a study: RMSE with bootstrap intervals, NEES, failures, paired comparisons.

RMSE at epoch k over the runs that did not fail: sqrt(mean_j |r̂_jk − r_jk|²) (3-D, m).
Each row gives it at the last epoch (``rmse_final_m`` at ``t_final_s``) and at t = 60 s, the
time of the paper's Table 3 (``rmse_60s_m``, None when the run ends earlier). The interval,
NEES, per-axis and CRB figures are at the last epoch. Key reference: docs/study.md.
Its 95 % interval is a percentile bootstrap over runs (B resamples, generator seeded from the
study seed, the scenario and the number of runs used), which needs no assumption about the
shape of the error distribution — the vertical error here is one-sided and far from Gaussian.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sinsd.models.nav import N_TANGENT, TANGENT_BLOCKS
from sinsd.state import N_ERROR
from sinsd.study.config import StudyConfig
from sinsd.study.metrics import chi2_band
from sinsd.study.runner import ERROR_BLOCKS, NAV_SUFFIX, RunResult, key32
from sinsd.study.study import ScenarioResult

Array = NDArray[np.float64]

BASELINE = "baseline"
T_TABLE3_S = 60.0  # s: the paper's Table 3 gives the position error at 60 s of operation


def epoch_at(t: Array, t_s: float) -> int | None:
    """Index of the last epoch at or before ``t_s`` (s), or None when ``t`` ends before it."""
    tol = 1e-9 * max(1.0, abs(t_s))
    if t.size == 0 or t[-1] < t_s - tol:
        return None
    return int(np.searchsorted(t, t_s + tol, side="right")) - 1


def _rmse_keys(t: Array, rmse: Array) -> dict:
    """``rmse_60s_m`` (at t = 60 s, None if the run is shorter), ``rmse_final_m`` and
    ``t_final_s`` (the last epoch) from one RMSE curve."""
    k60 = epoch_at(t, T_TABLE3_S)
    return {"rmse_60s_m": None if k60 is None else float(rmse[k60]),
            "rmse_final_m": float(rmse[-1]), "t_final_s": float(t[-1])}


@dataclass
class Series:
    """Per-epoch curves of one row (filter or baseline) for csv and plots."""

    rmse: Array  # (K,) m
    nees: Array | None  # (K,) mean over runs, 27-dim
    nees_runs: int
    rmse_all: Array | None = None  # (K,) m over every run with a finite estimate


def _boot_rng(config: StudyConfig, scenario: str, n: int) -> np.random.Generator:
    """Bootstrap generator keyed by scenario and sample size, not by filter: rows with the
    same runs get the same resamples (common random numbers extend to the intervals)."""
    return np.random.default_rng(np.random.SeedSequence(
        [config.seed, key32(scenario), n, key32("bootstrap")]))


def _rmse_ci(sq: Array, rng: np.random.Generator, config: StudyConfig) -> list[float]:
    """Percentile-bootstrap interval of sqrt(mean(sq))."""
    m = sq.size
    idx = rng.integers(0, m, size=(config.bootstrap_samples, m))
    boot = np.sqrt(sq[idx].mean(axis=1))
    a = (1.0 - config.ci_level) / 2.0
    return [float(np.quantile(boot, a)), float(np.quantile(boot, 1.0 - a))]


def _ratio_ci(sq_f: Array, sq_b: Array, rng: np.random.Generator, config: StudyConfig
              ) -> tuple[float, list[float]]:
    """Paired ratio RMSE_f / RMSE_b over the same runs, percentile-bootstrap interval."""
    m = sq_f.size
    idx = rng.integers(0, m, size=(config.bootstrap_samples, m))
    boot = np.sqrt(sq_f[idx].mean(axis=1) / sq_b[idx].mean(axis=1))
    a = (1.0 - config.ci_level) / 2.0
    ratio = math.sqrt(sq_f.mean() / sq_b.mean())
    return ratio, [float(np.quantile(boot, a)), float(np.quantile(boot, 1.0 - a))]


def is_nav(label: str) -> bool:
    """Whether study row ``label`` ran on the nav model (``"ekf/nav"``)."""
    return label.endswith(NAV_SUFFIX)


def _filter_row(config: StudyConfig, scen: ScenarioResult, label: str,
                runs: list[RunResult]) -> tuple[dict, Series]:
    """Statistics of one row. Paper rows: 27-dim NEES, the paper CRB and the baseline; nav
    rows (``<label>/nav``): 21-dim NEES on the tangent error, the nav CRB, no baseline."""
    nav = is_nav(label)
    if nav:
        assert scen.nav is not None
        t, crb, dof, blocks_names = scen.nav.t, scen.nav.crb, N_TANGENT, TANGENT_BLOCKS
    else:
        t, crb, dof, blocks_names = scen.t, scen.crb, N_ERROR, ERROR_BLOCKS
    ok = [r for r in runs if r.failure is None]
    reasons: dict[str, int] = {}
    for r in runs:
        if r.failure is not None:
            reasons[r.failure] = reasons.get(r.failure, 0) + 1
    steps = np.concatenate([r.step_s for r in runs])
    steps = steps[np.isfinite(steps)]
    row: dict = {"model": "nav" if nav else "paper",
                 "rmse_60s_m": None, "rmse_final_m": None, "t_final_s": float(t[-1]),
                 "ci95_m": None, "anees": None, "anees_band": None,
                 "step_ms_median": float(np.median(steps) * 1e3) if steps.size else None,
                 "failures": len(runs) - len(ok), "failure_reasons": reasons,
                 "runs_used": len(ok), "repairs_total": int(sum(r.repairs for r in runs))}
    K = t.size
    # RMSE over every run with a finite final estimate, failed ones included: what a
    # collapsed (non-PD) particle filter actually delivers, shown beside the strict RMSE.
    anyr = [r.pos_err_any for r in runs
            if r.pos_err_any is not None and np.all(np.isfinite(r.pos_err_any[-1]))]
    anyf = [e[-1] for e in anyr]
    rmse_all = (np.sqrt(np.mean(np.sum(np.square(np.stack(anyr)), axis=-1), axis=0))
                if anyr else None)
    row["rmse_60s_all_m"] = (float(np.sqrt(np.mean(np.sum(np.square(anyf), axis=-1))))
                             if anyf else None)
    row["runs_all"] = len(anyf)
    ess = [r.ess[1:] for r in runs if r.ess is not None]
    if ess:
        e = np.concatenate(ess)
        e = e[np.isfinite(e)]
        row["ess"] = {"median": float(np.median(e)), "mean": float(np.mean(e)),
                      "frac_below_2": float(np.mean(e < 2.0))}
    if not ok:
        return row, Series(np.full(K, np.nan), np.full(K, np.nan), 0, rmse_all)
    okidx = np.array([r.run for r in ok])
    sq = np.stack([np.sum(r.pos_err**2, axis=-1) for r in ok])  # (M_ok, K)
    rmse = np.sqrt(sq.mean(axis=0))
    nees = np.stack([r.nees for r in ok])
    blocks = np.stack([r.nees_blocks[-1] for r in ok])
    rng = _boot_rng(config, scen.name, len(ok))
    row.update(_rmse_keys(t, rmse))
    row["ci95_m"] = _rmse_ci(sq[:, -1], rng, config)
    row["anees"] = float(nees[:, -1].mean())
    row["nees_dof"] = dof
    row["anees_band"] = list(chi2_band(dof, len(ok), config.ci_level))
    row["nees_time_mean"] = float(nees.mean())
    row["nees_blocks_60s"] = {name: float(v) for name, v in
                              zip(blocks_names, blocks.mean(axis=0), strict=True)}
    row["nees_blocks_band"] = list(chi2_band(3, len(ok), config.ci_level))
    if nav:  # no direct-integration reference: without aiding the EKF's mean is just that
        row["vs_baseline"] = None
    else:
        sq_b = np.sum(scen.baseline_err[okidx, -1] ** 2, axis=-1)
        ratio, rci = _ratio_ci(sq[:, -1], sq_b, rng, config)
        row["vs_baseline"] = {"rmse_ratio": ratio, "ci95": rci, "runs": len(ok)}
    row["crb_ratio"] = float(rmse[-1] / crb[-1])
    row["crb_ratio_ci95"] = [c / float(crb[-1]) for c in row["ci95_m"]]
    e_end = np.stack([r.pos_err[-1] for r in ok])
    row.update(_axis_stats(e_end))
    return row, Series(rmse, nees.mean(axis=0), len(ok), rmse_all)


def _axis_stats(e: Array) -> dict:
    """Per-axis (N, E, D) RMSE and mean error at the last epoch: the mean shows one-sided
    errors (the vertical "fall" of a tilted level vehicle)."""
    return {"rmse_ned_60s_m": [float(v) for v in np.sqrt(np.mean(e**2, axis=0))],
            "mean_err_ned_60s_m": [float(v) for v in e.mean(axis=0)]}


def summarize(config: StudyConfig, results: dict[str, ScenarioResult]
              ) -> tuple[dict, dict[str, dict[str, Series]]]:
    """(the "scenarios" part of summary.json, per-scenario per-row series)."""
    out: dict = {}
    series: dict[str, dict[str, Series]] = {}
    for name, scen in results.items():
        rows: dict = {}
        ser: dict[str, Series] = {}
        for label, runs in scen.filters.items():
            rows[label], ser[label] = _filter_row(config, scen, label, runs)
            rows[label]["cpu_s"] = scen.filter_cpu_s.get(label)
        entry: dict = {}
        if scen.baseline_err is not None:
            sq = np.sum(scen.baseline_err**2, axis=-1)  # (M, K)
            brm = np.sqrt(sq.mean(axis=0))
            steps = scen.baseline_step_s
            rows[BASELINE] = {
                "model": "paper", **_rmse_keys(scen.t, brm),
                "ci95_m": _rmse_ci(sq[:, -1], _boot_rng(config, name, sq.shape[0]), config),
                "anees": None, "anees_band": None,  # no covariance: direct integration
                "step_ms_median": float(np.median(steps) * 1e3), "failures": 0,
                "failure_reasons": {}, "runs_used": int(sq.shape[0]),
                "crb_ratio": float(brm[-1] / scen.crb[-1]),
                **_axis_stats(scen.baseline_err[:, -1])}
            ser[BASELINE] = Series(brm, None, int(sq.shape[0]))
            obs = scen.observability
            practical = int(np.sum(np.asarray(obs["singular_values"]) >= 1.0))
            entry.update({
                "crb_60s_m": float(scen.crb[-1]),
                "observability_rank": int(obs["rank"]),
                "observability": {**obs, "rank_information_ge_prior": practical},
                "crb_info": scen.crb_info,
                "t_end_s": float(scen.t[-1])})
        if scen.nav is not None:
            entry["nav"] = {"crb_60s_m": float(scen.nav.crb[-1]),
                            "t_end_s": float(scen.nav.t[-1]),
                            "crb_info": scen.nav.crb_info,
                            "skipped_rows": dict(scen.nav.skipped)}
            entry.setdefault("t_end_s", float(scen.nav.t[-1]))
        # Paper rows and the baseline first, then the nav rows ("<label>/nav").
        order = sorted(rows, key=is_nav)
        entry["filters"] = {k: rows[k] for k in order}
        out[name] = entry
        ser = {k: ser[k] for k in order}
        series[name] = ser
    return out, series
