"""Statistics, plots and the summary.md section of the GNSS-aided cases (docs/study.md,
"GNSS-aided cases"); the runs come from :func:`sinsd.study.aided.run_gnss`.

Per row over its usable runs (no failure): the horizontal RMSE √(mean_j (δN² + δE²)) at each
epoch; the 21-dim NEES; the final error of each sensor-error estimate as an RMSE over runs
divided by its prior SD (1: nothing learnt, → 0: learnt); horizontal error percentiles at
times into the outage; the alignment time, the first epoch from which the heading error
stays below the tolerance to the end of the run.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sinsd.models.nav import TANGENT_BLOCKS, NavModel
from sinsd.study.aided import LIN, UNAIDED, AidedResult, CaseResult
from sinsd.study.metrics import chi2_band

Array = NDArray[np.float64]

SENSOR_NAMES = tuple(f"{b}_{a}" for b in ("s_a", "s_g", "b_a", "b_g") for a in "xyz")


def _usable(rs: list[AidedResult]) -> list[AidedResult]:
    return [r for r in rs if r.failure is None]


def _h2(rs: list[AidedResult]) -> Array:
    """(M, K) squared horizontal errors."""
    return np.stack([np.sum(r.pos_err[:, :2] ** 2, axis=1) for r in rs])


def align_time(r: AidedResult, t: Array, tol_rad: float) -> float:
    """First epoch time from which |heading error| < ``tol_rad`` to the end (NaN: never)."""
    bad = ~(np.abs(r.yaw_err) < tol_rad)
    if bad[-1]:
        return math.nan
    last_bad = np.flatnonzero(bad)
    return float(t[0] if last_bad.size == 0 else t[last_bad[-1] + 1])


def _f(x: float | None, nd: int = 2) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd + 4)


def summarize_case(res: CaseResult, config, model: NavModel) -> tuple[dict, dict]:
    """(JSON of one case on one trajectory, per-row curves for the plots)."""
    gc = config.gnss
    t = res.t
    half = t >= t[-1] / 2
    out: dict = {"t_end_s": float(t[-1]), "rows": {}}
    curves: dict[str, Array] = {}
    if res.crb_h is not None:
        out["crb_h_final_m"] = float(res.crb_h[-1])
        out["crb3_final_m"] = float(res.crb3[-1])
        out["crb_h_mean_second_half_m"] = float(np.sqrt(np.mean(res.crb_h[half] ** 2)))
    sd = model.sensor_error_sd
    if res.crb_final_cov is not None:
        out["sensor_crb_over_prior"] = dict(zip(
            SENSOR_NAMES, (float(v) for v in np.sqrt(np.diag(res.crb_final_cov)[9:21]) / sd),
            strict=True))
    lin = _usable(res.rows.get(LIN, []))
    for label, rs in res.rows.items():
        ok = _usable(rs)
        row: dict = {"runs": len(rs), "runs_used": len(ok), "failures": len(rs) - len(ok),
                     "failure_reasons": _reasons(rs)}
        if label not in (LIN, UNAIDED):
            st = np.concatenate([r.step_s for r in rs])
            st = st[np.isfinite(st)]
            row["step_ms_median"] = float(np.median(st) * 1e3) if st.size else None
            row["cpu_s"] = float(res.cpu_s.get(label, 0.0))
        ess = [r.ess for r in rs if r.ess is not None]
        if ess:
            e = np.concatenate(ess)
            row["ess"] = {"median": float(np.median(e)), "p05": float(np.quantile(e, 0.05)),
                          "min": float(e.min()), "updates": int(e.size)}
        if not ok:
            out["rows"][label] = row
            continue
        h2 = _h2(ok)
        hr = np.sqrt(np.mean(h2, axis=0))
        tr = t[:hr.size]  # the unaided row covers the outage's length only
        curves[label] = (tr, hr)
        if res.case == "aided":
            row["hrmse_final_m"] = float(hr[-1])
            row["hrmse_second_half_m"] = float(np.sqrt(np.mean(h2[:, half])))
            if res.crb_h is not None:
                row["crb_ratio_final"] = float(hr[-1] / res.crb_h[-1])
                row["crb_ratio_second_half"] = row["hrmse_second_half_m"] / \
                    out["crb_h_mean_second_half_m"]
            if lin and label != LIN:
                runs = {r.run for r in ok} & {r.run for r in lin}
                a = _h2([r for r in ok if r.run in runs])[:, half]
                b = _h2([r for r in lin if r.run in runs])[:, half]
                row["vs_linearised_second_half"] = float(np.sqrt(a.mean() / b.mean()))
        if res.case == "outage":
            t_out = gc.outage_start_s if label != UNAIDED else 0.0
            row["probes"] = {}
            for pr in gc.outage_probe_s:
                k = int(np.argmin(np.abs(tr - (t_out + pr))))
                hk = np.sqrt(h2[:, k])
                row["probes"][f"{pr:g}"] = {"t_s": float(tr[k]),
                                            "median_m": float(np.median(hk)),
                                            "p95_m": float(np.quantile(hk, 0.95))}
            if label != UNAIDED:
                k0 = int(np.argmin(np.abs(t - gc.outage_start_s)))
                row["hrmse_at_outage_start_m"] = float(hr[k0])
        if res.case == "align":
            tol = math.radians(gc.align_tol_deg)
            ta = np.array([align_time(r, t, tol) for r in ok])
            fin = ta[np.isfinite(ta)]
            dec = np.array([r.decided_at_s for r in ok if r.decided_at_s is not None])
            row["align_time_s"] = {
                "median": float(np.median(ta)) if fin.size == ta.size else
                (float(np.median(fin)) if fin.size > ta.size / 2 else None),
                "p95": float(np.quantile(fin, 0.95)) if fin.size == ta.size else None,
                "never": int(ta.size - fin.size)}
            row["decided_s_median"] = float(np.median(dec)) if dec.size else None
            row["yaw_err_final_rms_deg"] = float(np.degrees(np.sqrt(np.mean(
                [r.yaw_err[-1] ** 2 for r in ok]))))
            curves[label] = (t, np.degrees(np.median(np.abs(np.stack(
                [r.yaw_err for r in ok])), axis=0)))
        if label in (LIN, UNAIDED):
            out["rows"][label] = row
            continue
        nees = np.stack([r.nees for r in ok])
        row["anees_final"] = float(np.mean(nees[:, -1]))
        row["anees_second_half"] = float(np.mean(nees[:, half]))
        row["anees_band"] = [float(v) for v in chi2_band(21, len(ok), config.ci_level)]
        row["nees_blocks_final"] = dict(zip(TANGENT_BLOCKS, (float(v) for v in np.mean(
            np.stack([r.nees_blocks[-1] for r in ok]), axis=0)), strict=True))
        if res.case == "aided":
            se = np.stack([r.sensor_err for r in ok])
            row["sensor_rmse_over_prior"] = dict(zip(SENSOR_NAMES, (float(v) for v in np.sqrt(
                np.mean(se**2, axis=0)) / sd), strict=True))
        out["rows"][label] = row
    return out, curves


def _reasons(rs: list[AidedResult]) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in rs:
        if r.failure is not None:
            out[r.failure] = out.get(r.failure, 0) + 1
    return out


def summarize_gnss(config, results: dict[tuple[str, str], CaseResult]
                   ) -> tuple[dict, dict]:
    """({case: {trajectory: case JSON}}, {(case, trajectory): curves})."""
    model = NavModel(config.nav_params())
    js: dict = {}
    curves: dict = {}
    for (case, traj), res in results.items():
        j, c = summarize_case(res, config, model)
        js.setdefault(case, {})[traj] = j
        curves[(case, traj)] = (res.t, c, res.crb_h)
    return js, curves


def plot_gnss(out: Path, config, curves: dict) -> list[str]:
    """One figure per case (``gnss_<case>.png``), a panel per trajectory; returns the names."""
    from sinsd.study.report import _plt, _style

    plt = _plt()
    gc = config.gnss
    names = []
    for case in gc.cases:
        trajs = [tr for tr in gc.trajectories if (case, tr) in curves]
        fig, axes = plt.subplots(1, len(trajs), figsize=(5 * len(trajs), 4), squeeze=False)
        for ax, traj in zip(axes[0], trajs, strict=True):
            t, rows, crb_h = curves[(case, traj)]
            for i, (label, (tr, y)) in enumerate(rows.items()):
                if label == LIN:
                    continue
                color, ls = _style(label, i)
                x = tr - (gc.outage_start_s if case == "outage" and label != UNAIDED else 0)
                ax.plot(x, y, color=color, ls=ls, lw=1.2, label=label)
            if crb_h is not None and case == "aided":
                ax.plot(t, crb_h, "k--", lw=1.0, label="CRB (horizontal)")
            if case == "outage":
                ax.axvline(0.0, color="0.6", lw=0.8)
                ax.set_xlabel("time from the outage's start, s")
                ax.set_ylabel("horizontal RMSE, m")
                ax.set_yscale("log")
            elif case == "align":
                ax.axhline(gc.align_tol_deg, color="0.6", lw=0.8)
                ax.set_xlabel("t, s")
                ax.set_ylabel("median |heading error|, deg")
                ax.set_yscale("log")
            else:
                ax.set_xlabel("t, s")
                ax.set_ylabel("horizontal RMSE, m")
                ax.set_yscale("log")
            ax.set_title(f"{case}: {traj}")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
        fig.tight_layout()
        name = f"gnss_{case}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        names.append(name)
    return names


def _n(x: float | None, fmt: str = ".2f") -> str:
    return "—" if x is None or not math.isfinite(x) else format(x, fmt)


def markdown_gnss(js: dict, config) -> list[str]:
    """The summary.md section of the GNSS cases: tables computed from ``js``."""
    gc = config.gnss
    models = " and ".join(f"`{m}`" for m in gc.models)
    paper = ("; rows `<filter>/paper` are the paper model (process noise "
             f"q_a = {gc.paper_q_accel:g} (m/s²)²/s, q_ω = {gc.paper_q_gyro:g} (rad/s)²/s, "
             f"spans of at most {gc.paper_max_span_s:g} s), "
             "scored on the 21 components the models share" if "paper" in gc.models else "")
    L = ["", f"## GNSS-aided cases ({models} model{'s' if len(gc.models) > 1 else ''})", "",
         f"Fixes at {gc.rate_hz:g} Hz, σ = {gc.pos_sd_m:g} m per axis and {gc.vel_sd_mps:g} "
         f"m/s, fused by the runtime's GNSS fusion; {gc.runs or config.runs} runs per case "
         "and trajectory; sensor table "
         f"`{config.sensor}`{paper}. Method: docs/study.md."]
    if "aided" in js:
        L += ["", f"### `aided` ({gc.aided_s:g} s)", "",
              "Horizontal RMSE over the second half of the run and at its end against the "
              "aided CRB; `vs lin.` is the paired ratio to the bound's own linear estimator on "
              "the same runs (Monte Carlo error of the runs cancelled); ANEES over the second "
              "half and at the end (21 dof, 95 % band).", "",
              "| trajectory | row | hRMSE ½, m | CRB ½, m | ratio | vs lin. | hRMSE end, m "
              "| ratio end | ANEES ½ | ANEES end (band) | ESS median (p5) | failures |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for traj, c in js["aided"].items():
            for label, r in c["rows"].items():
                if label == LIN:
                    continue
                band = r.get("anees_band")
                ess = r.get("ess")
                L.append(
                    f"| {traj} | {label} | {_n(r.get('hrmse_second_half_m'), '.3f')} | "
                    f"{_n(c.get('crb_h_mean_second_half_m'), '.3f')} | "
                    f"{_n(r.get('crb_ratio_second_half'), '.3f')} | "
                    f"{_n(r.get('vs_linearised_second_half'), '.3f')} | "
                    f"{_n(r.get('hrmse_final_m'), '.3f')} | {_n(r.get('crb_ratio_final'), '.3f')}"
                    f" | {_n(r.get('anees_second_half'), '.1f')} | "
                    f"{_n(r.get('anees_final'), '.1f')}"
                    + (f" ({band[0]:.1f}–{band[1]:.1f})" if band else "") + " | "
                    + (f"{ess['median']:.0f} ({ess['p05']:.0f})" if ess else "—")
                    + f" | {r['failures']} |")
        L += ["", "Sensor errors at the end: RMSE over runs / prior SD (1 = nothing learnt); "
              "the CRB row is the bound's SD / prior SD.", "",
              "| trajectory | row | " + " | ".join(SENSOR_NAMES) + " |",
              "|---|---|" + "---|" * len(SENSOR_NAMES)]
        for traj, c in js["aided"].items():
            if "sensor_crb_over_prior" in c:
                L.append(f"| {traj} | CRB | " + " | ".join(
                    _n(c["sensor_crb_over_prior"][k]) for k in SENSOR_NAMES) + " |")
            for label, r in c["rows"].items():
                s = r.get("sensor_rmse_over_prior")
                if s:
                    L.append(f"| {traj} | {label} | " + " | ".join(
                        _n(s[k]) for k in SENSOR_NAMES) + " |")
    if "outage" in js:
        pr = [f"{p:g}" for p in gc.outage_probe_s]
        L += ["", f"### `outage` ({gc.outage_start_s:g} s aided, then {gc.outage_s:g} s "
              "without fixes)", "",
              "Horizontal error at times into the outage, median / 95th percentile over runs, "
              "m; `unaided` is the EKF from the prior without any fix, at the same times from "
              "its start.", "",
              "| trajectory | row | hRMSE at the outage's start | "
              + " | ".join(f"{p} s: median / p95" for p in pr) + " |",
              "|---|---|---|" + "---|" * len(pr)]
        for traj, c in js["outage"].items():
            for label, r in c["rows"].items():
                probes = r.get("probes", {})
                L.append(f"| {traj} | {label} | {_n(r.get('hrmse_at_outage_start_m'), '.2f')}"
                         " | " + " | ".join(
                             f"{_n(probes[p]['median_m'], '.1f')} / "
                             f"{_n(probes[p]['p95_m'], '.1f')}" if p in probes else "—"
                             for p in pr) + " |")
    if "align" in js:
        L += ["", f"### `align` (uniform initial heading, {gc.align_s:g} s)", "",
              f"Time from which the heading error stays below {gc.align_tol_deg:g}°: the yaw "
              "bank until it decides, then the row's filter from its most probable member.", "",
              "| trajectory | row | decided (median), s | aligned: median, s | p95, s | "
              "never | final heading error RMS, deg |", "|---|---|---|---|---|---|---|"]
        for traj, c in js["align"].items():
            for label, r in c["rows"].items():
                a = r.get("align_time_s", {})
                L.append(f"| {traj} | {label} | {_n(r.get('decided_s_median'), '.1f')} | "
                         f"{_n(a.get('median'), '.1f')} | {_n(a.get('p95'), '.1f')} | "
                         f"{a.get('never', '—')} | {_n(r.get('yaw_err_final_rms_deg'), '.2f')} |")
    L += ["", "Plots: " + ", ".join(f"`gnss_{c}.png`" for c in gc.cases) + "."]
    return L
