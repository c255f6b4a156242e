"""Files of a study: rmse.csv, the plots, summary.md (numbers and generated interpretation).

Every sentence of summary.md that makes a claim is computed from the summary's numbers;
nothing is canned except definitions.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import IO

import numpy as np

from sinsd.study.config import StudyConfig
from sinsd.study.summary import BASELINE, Series, is_nav

G_NOMINAL = 9.81  # m/s², only for the order-of-magnitude dead-reckoning estimate in the text


# ------------------------------------------------------------------ csv
def write_csv(path: Path, t: dict[str, np.ndarray], series: dict[str, dict[str, Series]],
              crb: dict[str, np.ndarray], nav: dict[str, tuple[np.ndarray, np.ndarray]]
              | None = None) -> None:
    """One line per row and epoch; a nav row (``<label>/nav``) carries its own epoch times
    and the nav model's CRB (``nav[scenario] = (t, crb)``)."""
    nav = nav or {}
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "scenario", "filter", "rmse_m", "crb_m"])
        for scen, rows in series.items():
            for label, s in rows.items():
                tt, cc = nav[scen] if is_nav(label) else (t[scen], crb[scen])
                for k, tk in enumerate(tt):
                    w.writerow([f"{tk:g}", scen, label, f"{s.rmse[k]:.6g}",
                                f"{cc[k]:.6g}"])


# ------------------------------------------------------------------ plots
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


_LINE_STYLES = {"ekf": ("C0", "-"), "ukf": ("C1", "-"), "ckf": ("C2", "-"), "sckf": ("C3", "--"),
           BASELINE: ("0.35", "-.")}


def _style(label: str, i: int) -> tuple[str, str]:
    """(colour, line style) of a row; a nav row ("ekf/nav") takes its filter's colour."""
    return _LINE_STYLES.get(label.removesuffix("/nav"), (f"C{4 + i % 6}", "-"))


def plot_rmse(path: Path | IO[bytes], scen: str, t: np.ndarray, rows: dict[str, Series],
              crb: np.ndarray, meta: dict) -> None:
    """Top: RMSE vs time (log). Bottom: RMSE / CRB, where filters that overlap on a log
    axis can be told apart."""
    plt = _plt()
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8, 7), sharex=True,
                                  gridspec_kw={"height_ratios": [2.2, 1]})
    for i, (label, s) in enumerate(rows.items()):
        c, ls = _style(label, i)
        f = meta["filters"][label]["failures"]
        tag = f"{label} (runs {s.nees_runs}, failures {f})" if label != BASELINE else \
            "baseline: direct integration"
        if s.nees_runs == 0 and s.rmse_all is not None:
            # Every run "failed" (e.g. a collapsed particle filter's degenerate covariance),
            # yet each has an estimate: show what it delivers, marked as such.
            ax.plot(t, s.rmse_all, color=c, ls=(0, (1, 1)), lw=1.6,
                    label=f"{label} (all {f} runs failed; their RMSE)")
            ax2.plot(t, s.rmse_all / crb, color=c, ls=(0, (1, 1)), lw=1.4)
            continue
        ax.plot(t, s.rmse, color=c, ls=ls, lw=1.6, label=tag)
        ax2.plot(t, s.rmse / crb, color=c, ls=ls, lw=1.4)
    ax.plot(t, crb, color="k", ls=":", lw=2.0, label="posterior CRB")
    ax2.axhline(1.0, color="k", ls=":", lw=1.5)
    ax.set_yscale("log")
    ax.set_ylabel("3-D position RMSE, m (log)")
    ax.set_title(f"Position RMSE vs time, scenario '{scen}', {meta['runs']} runs")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax2.set_xlabel("time, s")
    ax2.set_ylabel("RMSE / CRB")
    ax2.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_nees(path: Path | IO[bytes], scen: str, t: np.ndarray, rows: dict[str, Series],
              band: tuple[float, float] | None, meta: dict, dof: int = 27) -> None:
    """Top: ``dof``-dim NEES (mean over runs) vs time with the chi² band (27 for the paper
    model, 21 for the nav model). Bottom: per-block NEES at the last epoch (3 dof each),
    which shows where an excess sits."""
    plt = _plt()
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8, 8), gridspec_kw={"height_ratios": [1.4, 1]})
    vals = []
    for i, (label, s) in enumerate(rows.items()):
        if s.nees is None:
            continue
        c, ls = _style(label, i)
        ax.plot(t, s.nees, color=c, ls=ls, lw=1.6, label=f"{label} (runs {s.nees_runs})")
        vals.append(s.nees[np.isfinite(s.nees)])
    if band is not None:
        ax.axhspan(band[0], band[1], color="g", alpha=0.2,
                   label=f"95% chi² band, {dof} dof, {meta['runs']} runs")
    ax.axhline(dof, color="g", lw=0.8)
    v = np.concatenate(vals) if vals else np.array([float(dof)])
    wide = v.size and np.nanmax(v) / max(np.nanmin(v), 1e-9) > 20
    if wide:
        ax.set_yscale("log")
    ax.set_xlabel("time, s")
    ax.set_ylabel(f"NEES ({dof}-dim), mean over runs" + (" (log)" if wide else ""))
    ax.set_title(f"Filter consistency, scenario '{scen}'")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    blocks = [(k, r["nees_blocks_60s"]) for k, r in meta["filters"].items()
              if r.get("nees_blocks_60s") and k in rows]
    if blocks:
        names = list(blocks[0][1])
        x = np.arange(len(names))
        w = 0.8 / len(blocks)
        top = 0.0
        for i, (label, nb) in enumerate(blocks):
            y = [nb[n] for n in names]
            top = max(top, max(y))
            ax2.bar(x + (i - (len(blocks) - 1) / 2) * w, y, width=w,
                    color=_style(label, i)[0], label=label, zorder=2)
        lo, hi = meta["filters"][blocks[0][0]]["nees_blocks_band"]
        ax2.axhspan(lo, hi, color="g", alpha=0.2, label="95% band, 3 dof", zorder=0)
        ax2.set_xticks(x, names)
        if top > 30:
            ax2.set_yscale("log")
        ax2.set_xlabel("error block (att: attitude as rotation vector)")
        ax2.set_ylabel(f"NEES per block at {t[-1]:g} s")
        ax2.grid(True, axis="y", which="both", alpha=0.3)
        ax2.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _step_ms(scen_json: dict) -> dict[str, float]:
    """Median step time per row, pooled over scenarios (median of the scenario medians)."""
    out: dict[str, list[float]] = {}
    for s in scen_json.values():
        for label, row in s["filters"].items():
            if row["step_ms_median"] is not None:
                out.setdefault(label, []).append(row["step_ms_median"])
    return {k: float(np.median(v)) for k, v in out.items()}


def plot_compute_time(path: Path | IO[bytes], scen_json: dict) -> None:
    plt = _plt()
    ms = _step_ms(scen_json)
    labels = list(ms)
    ref = max(ms[k] for k in labels if k != BASELINE) if len(labels) > 1 else max(ms.values())
    fig, ax = plt.subplots(figsize=(8, 4.5))
    vals = [ms[k] / ref for k in labels]
    bars = ax.bar(labels, vals, color=[_style(k, i)[0] for i, k in enumerate(labels)])
    for b, k in zip(bars, labels, strict=True):
        ax.text(b.get_x() + b.get_width() / 2, b.get_height(), f"{ms[k]:.2f} ms",
                ha="center", va="bottom", fontsize=8)
    top = max((k for k in labels if k != BASELINE), key=ms.get, default=labels[0])
    ax.set_ylabel(f"per-step time / {top} (most expensive)")
    ax.set_xlabel("filter (label: median ms per predict+update)")
    ax.set_title("Compute time per 1-s step, normalised like the paper's Fig. 1")
    ax.set_ylim(0, max(vals) * 1.15)
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_pareto(path: Path | IO[bytes], scen_json: dict) -> None:
    """RMSE at the end (95 % CI bars) against per-step time, one panel per scenario; the
    paper's criterion is the least RMSE at a given compute time."""
    plt = _plt()
    from matplotlib import ticker

    n = len(scen_json)
    fig, axes = plt.subplots(1, n, figsize=(6 * n, 4.8), squeeze=False)
    for ax, (scen, s) in zip(axes[0], scen_json.items(), strict=True):
        for i, (label, row) in enumerate(s["filters"].items()):
            if row["step_ms_median"] is None:
                continue
            if row["rmse_final_m"] is None:
                if row.get("rmse_60s_all_m") is not None:  # every run failed: hollow marker
                    ax.plot(row["step_ms_median"], row["rmse_60s_all_m"], "o", mfc="none",
                            color=_style(label, i)[0],
                            label=f"{label} (all {row['failures']} failed; their RMSE)")
                continue
            lo, hi = row["ci95_m"]
            y = row["rmse_final_m"]
            ax.errorbar(row["step_ms_median"], y, yerr=[[y - lo], [hi - y]], fmt="o",
                        color=_style(label, i)[0], capsize=3,
                        label=f"{label} ({row['failures']} failed)")
        if "crb_60s_m" in s:
            ax.axhline(s["crb_60s_m"], color="k", ls=":", lw=1.5, label="CRB")
        if "nav" in s:
            ax.axhline(s["nav"]["crb_60s_m"], color="k", ls="--", lw=1.2, label="CRB/nav")
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(ticker.FormatStrFormatter("%g"))
        ax.xaxis.set_minor_formatter(ticker.NullFormatter())
        if any(r.get("rmse_final_m") is None and r.get("rmse_60s_all_m") for r in
               s["filters"].values()):
            ax.set_yscale("log")
        ax.set_xlabel("per-step compute time, ms (median, log)")
        ax.set_ylabel(f"position RMSE at {s['t_end_s']:g} s, m (bars: 95% CI)")
        ax.set_title(f"Accuracy vs cost, '{scen}'")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ markdown
def _f(x: float | None, nd: int = 1) -> str:
    return "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else \
        f"{x:.{nd}f}"


def _pct(r: float) -> str:
    return f"{(r - 1.0) * 100:+.1f} %"


def write_markdown(path: Path, summary: dict, config: StudyConfig) -> None:
    sc = summary["scenarios"]
    paper = summary["paper_table3_m"]
    T = config.duration_s
    L: list[str] = []
    L.append("# sinsd study — Monte Carlo comparison of the paper's filters\n")
    L.append(f"{config.runs} runs per scenario, {T:g} s at {config.rate_hz:g} Hz, sensor "
             f"`{config.sensor}`, seed {config.seed}, workers {summary['workers']}; "
             f"wall time {summary['wall_s']:.1f} s (machine load average "
             f"{summary['load_average'][0]:.1f} at the start: the host is shared, so timings "
             f"are medians and ratios; CPU: filters {summary['cpu_s']['workers_filters']:.1f} s "
             f"in the workers, parent {summary['cpu_s']['parent']:.1f} s). Every filter and "
             "the baseline see the same truths, sensor errors, noises and initial "
             "conditions in a run (common random numbers).\n")
    L.append("**Definitions.** RMSE = sqrt(mean over the runs of |r̂ − r|²), 3-D, at the "
             f"last epoch (t = {T:g} s; JSON keys `rmse_final_m` at `t_final_s`; "
             "`rmse_60s_m` is the RMSE at t = 60 s, the time of the paper's Table 3, and "
             "null for shorter runs). The paper's Table 3 "
             "reports the *experiment* (Table 2 sensor, 50 runs), not its simulation. "
             f"95 % intervals: percentile bootstrap over runs ({config.bootstrap_samples} "
             "resamples, generator seeded from the study seed); ratios vs the baseline are "
             "paired (same runs resampled). A run *fails* on a FilterError, a non-finite "
             f"estimate, a covariance that is not PD, or divergence (27-dim NEES > "
             f"{config.divergence_nees:g} or position error > {config.divergence_pos_m:g} m "
             "at any epoch); failed runs are left out of that filter's RMSE and NEES and "
             "counted in the `fail` column. ANEES = mean over runs of the 27-dim NEES at the "
             "last epoch; band = two-sided 95 % chi² band for that mean. CRB = posterior "
             "Cramér–Rao bound (Tichavský et al. 1998) on the 3-D position RMSE for the "
             "data-generating system — constant specific force and rate, Gauss–Markov sensor "
             "errors — with Jacobians at the truth, averaged over runs; the filters' own "
             "random-walk tuning is not part of the truth, so it is not in the bound.\n")
    if "nav" in config.models:
        L.append("**Nav rows** (`<filter>/nav`): the same filters on the navigation model, "
                 f"whose input is the IMU sampled at {config.nav_rate_hz:g} Hz "
                 f"(`{config.nav_sample_kind}` samples) from the same truth, with the run's "
                 "sensor errors (the same draw as the paper row's run) and white noise of the "
                 "table's density; no aiding, so each epoch is a prediction. Their NEES is "
                 "21-dim (tangent error x̂ ⊖ x in the left-invariant coordinates: body-frame "
                 "position and velocity errors, attitude as a body rotation vector), their "
                 "CRB (`CRB/nav`) the covariance of the linearisation at the truth with the "
                 "true increments; `vs baseline` does not apply (without aiding the EKF's "
                 "mean is direct integration).\n")
    for name, s in sc.items():
        L.append(f"## Scenario `{name}`\n")
        L.append(f"| filter | RMSE at {s['t_end_s']:g} s, m | 95 % CI, m | fail | "
                 "paper Table 3, m | vs baseline (paired 95 % CI) | RMSE / CRB | "
                 "ANEES [band] | step, ms |")
        L.append("|---|---|---|---|---|---|---|---|---|")
        for label, row in s["filters"].items():
            base = label.split("@")[0]
            pap = None if is_nav(label) else paper.get(base)
            if base == "pf" and pap is None and not is_nav(label):
                pap = paper.get("mpf")
            ci = row["ci95_m"]
            vb = row.get("vs_baseline")
            vbs = "—" if not vb else (f"{_pct(vb['rmse_ratio'])} "
                                      f"[{_pct(vb['ci95'][0])}, {_pct(vb['ci95'][1])}]")
            an = "—" if row["anees"] is None else \
                f"{row['anees']:.1f} [{row['anees_band'][0]:.1f}, {row['anees_band'][1]:.1f}]"
            rm = _f(row["rmse_final_m"])
            if row["failures"] and row.get("rmse_60s_all_m") is not None:
                rm += f" (all runs: {row['rmse_60s_all_m']:.1f})"
            L.append(f"| {label} | {rm} | "
                     f"{'—' if ci is None else f'{ci[0]:.1f} – {ci[1]:.1f}'} | "
                     f"{row['failures']}/{row['failures'] + row['runs_used']} | "
                     f"{_f(pap)} | {vbs} | {_f(row.get('crb_ratio'), 3)} | {an} | "
                     f"{_f(row['step_ms_median'], 3)} |")
        if "crb_60s_m" in s:
            L.append(f"| CRB | {s['crb_60s_m']:.1f} | | | | | 1 | | |")
        if "nav" in s:
            L.append(f"| CRB/nav | {s['nav']['crb_60s_m']:.1f} | | | | | 1 | | |")
        L.append("")
        if "nav" in s:
            L.extend(_interpret_nav(name, s))
        if "observability" not in s:
            continue
        obs = s["observability"]
        L.append(f"Observability (linearised, at the truth, over the run): rank "
                 f"**{s['observability_rank']} of {obs['n_states']}** (SVD of the "
                 "R-whitened, prior-SD-scaled observability matrix; tolerance "
                 f"{obs['tol_rule']} = {obs['tol']:.2g}). Only "
                 f"{obs['rank_information_ge_prior']} directions carry at least as much "
                 "information as the prior (σ ≥ 1). Null space by block (dimensions): "
                 + ", ".join(f"{k} {v:g}" for k, v in obs["null_space_by_block"].items()
                             if v >= 0.05) + ".\n")
        L.extend(_interpret(name, s, config))
    if "paper" in config.models:
        L.extend(_interpret_global(sc, paper, config))
    L.append("## What the paper does not state, and what we chose\n")
    L.append("Initial-condition SDs, process-noise tuning, Gauss–Markov time constants "
             "(\"several hours\"), the origin and the seed are ours; each value is marked in "
             "`sinsd/data/study/paper.toml`. The paper's Table 3 comes from its experiment "
             "(Table 2 sensor, 50 runs); its simulation results are only in its Fig. 1b, which the "
             "source text does not reproduce, so Table 3 is the only number to compare "
             "with. Compute times are medians on a shared 2-core host; Fig. 1 of the paper "
             "normalises to its particle filter, ours to the most expensive row run.\n")
    path.write_text("\n".join(L) + "\n")


def _kf_rows(s: dict) -> dict[str, dict]:
    """The paper model's filter rows with a usable run."""
    return {k: v for k, v in s["filters"].items()
            if k != BASELINE and not is_nav(k) and v["rmse_final_m"] is not None}


def _interpret_nav(name: str, s: dict) -> list[str]:
    """Lines on the nav rows: RMSE against the nav CRB and consistency (21-dim ANEES)."""
    nav = s["nav"]
    out = [f"*Nav model ({name}).* IMU samples at {nav['crb_info']['sample_rate_hz']:g} Hz "
           f"({nav['crb_info']['sample_kind']} samples) as the input, no aiding; CRB "
           f"{nav['crb_60s_m']:.0f} m at {nav['t_end_s']:g} s."]
    rows = {k: v for k, v in s["filters"].items() if is_nav(k)}
    for k, v in rows.items():
        if v["rmse_final_m"] is None:
            out.append(f" {k}: no usable run ({v['failures']} failed).")
            continue
        lo, hi = v["anees_band"]
        verdict = ("inside" if lo <= v["anees"] <= hi else
                   "above (covariance too small)" if v["anees"] > hi else
                   "below (conservative)")
        out.append(f" {k}: RMSE {v['rmse_final_m']:.0f} m = {v['crb_ratio']:.3f}× the bound "
                   f"(95 % CI {v['crb_ratio_ci95'][0]:.3f}–{v['crb_ratio_ci95'][1]:.3f}); "
                   f"ANEES {v['anees']:.1f}, {verdict} the 95 % band [{lo:.1f}, {hi:.1f}] "
                   f"of {v['nees_dof']} dof.")
    for k, why in nav["skipped_rows"].items():
        out.append(f" {k} not run: {why}.")
    out.append("\n")
    return out


def _interpret(name: str, s: dict, config: StudyConfig) -> list[str]:
    out: list[str] = []
    rows = _kf_rows(s)
    base = s["filters"][BASELINE]
    if not rows:
        return ["No filter produced a usable run in this scenario.", *_ess_lines(s), "\n"]
    rm = {k: v["rmse_final_m"] for k, v in rows.items()}
    best = min(rm, key=rm.get)
    worst = max(rm, key=rm.get)
    spread = rm[worst] / rm[best] - 1.0
    overlap = max(v["ci95_m"][0] for v in rows.values()) <= \
        min(v["ci95_m"][1] for v in rows.values())
    out.append(f"*Interpretation ({name}).* The filters' RMSE at {s['t_end_s']:g} s ranges "
               f"{rm[best]:.0f} m ({best}) – {rm[worst]:.0f} m ({worst}), a spread of "
               f"{spread * 100:.1f} %; their 95 % intervals "
               + ("all overlap, so these runs do not rank them." if overlap else
                  "do not all overlap.")
               + f" The CRB is {s['crb_60s_m']:.0f} m: the best filter is at "
               f"{rows[best]['crb_ratio']:.2f}× the bound (95 % CI "
               f"{rows[best]['crb_ratio_ci95'][0]:.2f}–{rows[best]['crb_ratio_ci95'][1]:.2f}) "
               f"and direct integration at {base['crb_ratio']:.2f}×.")
    below = [k for k, v in rows.items() if v["crb_ratio_ci95"][1] < 1.0]
    if below:
        out.append(f" The 95 % interval of {', '.join(below)} lies *below* the bound. The "
                   "filters share these runs (common random numbers), so that is one "
                   "Monte Carlo fluctuation, not several; it can also mean the bound does "
                   "not apply exactly to the simulated truth, whose a and ω are constant "
                   "while the filters' model — and the bound — give them random walks.")
    cheap = min((k for k, v in rows.items() if v["ci95_m"][0] <= rows[best]["ci95_m"][1]
                 and v["step_ms_median"] is not None),
                key=lambda k: rows[k]["step_ms_median"], default=best)
    out.append(f" By the paper's criterion (least RMSE at a given per-step time) the "
               f"cheapest filter statistically tied with the best is **{cheap}** "
               f"({rows[cheap]['step_ms_median']:.2f} ms per step).")
    dn = rows[best]["mean_err_ned_60s_m"][2]
    dr = rows[best]["rmse_ned_60s_m"][2]
    bd = base["mean_err_ned_60s_m"][2]
    m = rows[best]["runs_used"]
    tstat = dn / max(math.sqrt(max(dr**2 - dn**2, 0.0) / m), 1e-12)
    sb = config.sensor_errors().gyro_bias_sd
    fall = G_NOMINAL * sb**2 * s["t_end_s"] ** 4 / 12.0
    out.append(f" Vertical channel ({best}): mean down error {dn:+.0f} m (t = {tstat:.1f}) "
               f"against an RMSE of {dr:.0f} m; baseline mean {bd:+.0f} m. "
               + ("A positive, significant mean is the one-sided fall g(1 − cos θ) of a "
                  "tilted level vehicle. For reference, a non-rotating vehicle whose tilt "
                  "grows as σ_b·t about both level axes falls on average by "
                  f"g·σ_b²·T⁴/12 = {fall:.0f} m."
                  if tstat > 2.0 else "No significant one-sided vertical error here."))
    vb = rows[best]["vs_baseline"]
    lo, hi = vb["ci95"]
    if hi < 1.0:
        verdict = f"lower than direct integration by {(1 - vb['rmse_ratio']) * 100:.0f} %"
    elif lo > 1.0:
        verdict = f"higher than direct integration by {(vb['rmse_ratio'] - 1) * 100:.0f} %"
    else:
        verdict = "not distinguishable from direct integration"
    out.append(f" The paper's claim that filtering cuts the position RMSE by ~20 % against "
               f"direct integration: here even the best filter's RMSE is {verdict} "
               f"(ratio {vb['rmse_ratio']:.3f}, paired 95 % CI {lo:.3f}–{hi:.3f}); the claim "
               + ("is reproduced." if hi < 0.9 else "is not reproduced."))
    band = None
    bad, high, low = [], [], []
    for k, v in rows.items():
        band = v["anees_band"]
        if not (band[0] <= v["anees"] <= band[1]):
            bad.append(f"{k} {v['anees']:.0f}")
            (high if v["anees"] > band[1] else low).append(k)
    if band is not None:
        if bad:
            says = []
            if high:
                says.append(f"above it ({', '.join(high)}) the covariance understates the "
                            "error")
            if low:
                says.append(f"below it ({', '.join(low)}) it overstates the error "
                            "(conservative)")
            parts = []
            for k, v in rows.items():
                nb = v.get("nees_blocks_60s") or {}
                if nb:
                    top = max(nb, key=nb.get)
                    parts.append(f"{k}: {top} {nb[top]:.1f} (blocks sum {sum(nb.values()):.0f}"
                                 f" vs 27-dim {v['anees']:.0f})")
            out.append(f" Consistency: ANEES outside the 95 % band [{band[0]:.1f}, "
                       f"{band[1]:.1f}] for " + ", ".join(bad) + " — " + "; ".join(says)
                       + ". Largest per-block NEES (3 dof, expected 3; "
                       "band [{:.2f}, {:.2f}]): ".format(*next(iter(rows.values()))
                                                          ["nees_blocks_band"])
                       + "; ".join(parts) + ". Where the 27-dim value far exceeds the sum "
                       "of the blocks, the excess lies in cross-block correlations the "
                       "filter's covariance claims and the errors do not have.")
        else:
            out.append(" Consistency: every filter's ANEES lies inside the 95 % band.")
    fails = {k: v["failures"] for k, v in s["filters"].items() if v["failures"]}
    out.append(" Failures: " + (", ".join(f"{k} {n}" for k, n in fails.items())
                                if fails else "none") + ".")
    for k in fails:
        v = s["filters"][k]
        if v.get("rmse_60s_all_m") is not None:
            out.append(f" {k}'s failed runs still carry a finite estimate: over all "
                       f"{v['runs_all']} runs its RMSE is {v['rmse_60s_all_m']:.1f} m "
                       "(`rmse_60s_all_m`).")
    out += _ess_lines(s)
    out.append("\n")
    return out


def _ess_lines(s: dict) -> list[str]:
    """One line per particle-filter row with its ESS statistics (failed runs included)."""
    out = []
    for k, v in s["filters"].items():
        if v.get("ess"):
            e = v["ess"]
            out.append(f" {k}: ESS before resampling, median {e['median']:.1f}, mean "
                       f"{e['mean']:.1f}; below 2 at {100 * e['frac_below_2']:.0f} % of the "
                       "steps" + (" — the particle cloud collapses." if e["median"] < 2 else
                                  "."))
    return out


def _interpret_global(sc: dict, paper: dict, config: StudyConfig) -> list[str]:
    out = ["## Against the paper\n"]
    T = config.duration_s
    sens = config.sensor_errors()
    sb = sens.gyro_bias_sd
    tilt = sb * T
    # Level, non-rotating vehicle: a tilt growing as σ_b t leaks g σ_b t into each
    # horizontal channel; integrated twice, σ_r ≈ g σ_b T³/6 per axis.
    pred = math.sqrt(2.0) * G_NOMINAL * sb * T**3 / 6.0
    pap = [v for v in paper.values()]
    lo_p, hi_p = min(pap), max(pap)
    for name, s in sc.items():
        rows = _kf_rows(s)
        if not rows:
            continue
        vals = [v["rmse_final_m"] for v in rows.values()]
        out.append(f"- `{name}`: our filters' RMSE {min(vals):.0f}–{max(vals):.0f} m is "
                   f"{min(vals) / hi_p:.0f}–{max(vals) / lo_p:.0f}× the paper's Table 3 "
                   f"({lo_p:g}–{hi_p:g} m); the CRB is {s['crb_60s_m']:.0f} m.")
    needed = sb * (0.5 * (lo_p + hi_p)) / pred
    out.append(f"\nWhy: with only IMU observations the gyro bias (prior SD {sb:g} rad/s, "
               f"`{config.sensor}`) is not separable from the angular rate, so the attitude "
               f"error grows as σ_b·t ({tilt:.2f} rad after {T:g} s) and tilts gravity into "
               f"the horizontal channels. For a level, non-rotating vehicle that alone gives "
               f"≈ √2·g·σ_b·T³/6 = {pred:.0f} m of horizontal position error at {T:g} s, the "
               f"order of the `accel` RMSE; in `circle` the yaw rotation turns the body-x/y "
               f"bias around in the nav frame and partly averages it out. No estimator can "
               f"beat the CRB, which says the same. The paper's ~{0.5 * (lo_p + hi_p):.0f} m "
               f"would need a gyro-bias SD of about {needed:.1g} rad/s, i.e. a calibrated "
               f"gyro or aiding the paper does not state; we do not tune to match. Its text "
               f"itself attributes the low accuracy to the gyro not being calibrated.\n")
    hot = []
    for name, s in sc.items():
        for k, v in _kf_rows(s).items():
            nb = v.get("nees_blocks_60s") or {}
            hi = v.get("nees_blocks_band", [0, math.inf])[1]
            nav = {b: nb[b] for b in ("r", "v") if b in nb and nb[b] > hi}
            if nav:
                hot.append(f"{name}/{k}: " + ", ".join(f"{b} {x:.1f}" for b, x in
                                                       nav.items()))
    if hot:
        out.append("Where the covariance is too small: the position/velocity blocks' NEES "
                   "exceed their 3-dof band in " + "; ".join(hot) + ". Those are the "
                   "dead-reckoned channels: any tilt θ makes the level vehicle's estimate "
                   "fall by g(1 − cos θ), a one-sided, non-Gaussian error that a "
                   "mean-and-covariance filter cannot represent (the mean down errors above "
                   "show it). See "
                   "nees_<scenario>.png.\n")
    else:
        out.append("Every filter's position and velocity NEES blocks lie within their "
                   "3-dof bands.\n")
    return out
