"""The outputs of ``sinsd sweep`` from runs.parquet and the CRBs: sweep.json (the contract in
docs/sweep.md, schema ``sinsd/schemas/sweep.schema.json``), sweep.md and the plots.

Per cell and filter row, over the runs that did not fail (M of them):

* ``rmse_m`` = √(mean_j |r̂_j − r_j|²) at the last epoch, m; ``ci95_m`` its percentile
  bootstrap interval over runs (``bootstrap_samples`` resamples, generator keyed by the seed,
  the cell and M, so rows with the same runs resample alike);
* ``anees`` = mean_j NEES_j at the last epoch, with its two-sided χ² band ``anees_band``;
* ``failures``: runs that failed (any reason); ``step_ms_median``: median over runs of each
  run's median predict + update time.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sinsd import __version__
from sinsd.study.engine import EngineInfo
from sinsd.study.metrics import chi2_band
from sinsd.study.runner import key32

SWEEP_FILES = ("sweep.json", "sweep.md", "runs.parquet", "front.png")


def _col(table: Any, name: str) -> np.ndarray:
    return np.asarray(table.column(name).to_numpy(zero_copy_only=False))


def _finite(v: float) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def row_stats(err: np.ndarray, nees: np.ndarray, failed: np.ndarray, step_ms: np.ndarray,
              dof: int, rng: np.random.Generator, samples: int, level: float) -> dict:
    """The statistics of one (cell, filter) row from its runs' final errors (module doc)."""
    use = ~failed & np.isfinite(err)
    m = int(use.sum())
    st = step_ms[np.isfinite(step_ms)]
    row: dict[str, Any] = {"rmse_m": None, "ci95_m": None, "anees": None, "anees_band": None,
                           "failures": int(failed.sum()), "runs_used": m,
                           "runs": int(err.size),
                           "step_ms_median": float(np.median(st)) if st.size else None}
    if m == 0:
        return row
    sq = err[use] ** 2
    row["rmse_m"] = math.sqrt(float(sq.mean()))
    idx = rng.integers(0, m, size=(samples, m))
    boot = np.sqrt(sq[idx].mean(axis=1))
    a = (1.0 - level) / 2.0
    row["ci95_m"] = [float(np.quantile(boot, a)), float(np.quantile(boot, 1.0 - a))]
    n = nees[use]
    row["anees"] = _finite(float(np.mean(n))) if np.all(np.isfinite(n)) else None
    row["anees_band"] = list(chi2_band(dof, m, level))
    return row


def summarize(plan: Any, table: Any, bounds: dict[str, dict]) -> list[dict]:
    """sweep.json's ``cells``, in plan order."""
    base = plan.spec.base
    cid, lab = _col(table, "cell_id"), _col(table, "filter")
    err, nees = _col(table, "err_m"), _col(table, "nees")
    fail = _col(table, "failure") != ""
    step, dof = _col(table, "step_ms_median"), _col(table, "nees_dof")
    cells = []
    for c, rows, why in zip(plan.cells, plan.rows, plan.skipped, strict=True):
        p = c.p
        b = bounds.get(c.cell_id, {})
        entry: dict[str, Any] = {
            "cell_id": c.cell_id,
            "params": {k: (list(v) if isinstance(v, tuple) else v) for k, v in p.items()
                       if k != "scenario"},
            "scenario": p["scenario"], "model": p["model"], "bound_only": c.bound_only,
            "crb_m": _finite(b.get("crb_m", math.nan)), "t_final_s": b.get("t_final_s"),
            "filters": {},
        }
        in_cell = cid == c.cell_id
        for s in rows:
            mask = in_cell & (lab == s.label)
            d = int(dof[mask][0]) if mask.any() else (27 if p["model"] == "paper" else 21)
            m = int((mask & ~fail & np.isfinite(err)).sum())
            rng = np.random.default_rng(np.random.SeedSequence(
                [base.seed, key32(c.cell_id), m, key32("bootstrap")]))
            entry["filters"][s.label] = row_stats(err[mask], nees[mask], fail[mask],
                                                  step[mask], d, rng,
                                                  base.bootstrap_samples, base.ci_level)
        if why:
            entry["skipped"] = dict(why)
        cells.append(entry)
    return cells


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list | tuple):
        return "+".join(str(x) for x in v)
    if isinstance(v, bool):
        return "on" if v else "off"
    return str(v)


def write_outputs(out: Path, plan: Any, table: Any, bounds: dict[str, dict],
                  info: EngineInfo, stats: Any, plots: bool = True) -> dict:
    """sweep.json, sweep.md and the plots into ``out``; returns sweep.json's content."""
    cells = summarize(plan, table, bounds)
    spec = plan.spec
    doc = {
        "cells": cells,
        "engine": {"scheduler": info.scheduler, "workers": info.workers,
                   "threads": info.threads, "dashboard": info.dashboard},
        "wall_s": stats.wall_s,
        "swept": list(plan.swept),
        "runs": spec.base.runs,
        "seed": spec.base.seed,
        "band_m": list(spec.band_m) if spec.band_m else None,
        "invocation": {"run_tasks": stats.run_tasks, "bound_tasks": stats.bound_tasks,
                       "filter_runs": stats.filter_runs,
                       "runs_done_before": stats.runs_done_before,
                       "bounds_done_before": stats.bounds_done_before,
                       "bound_cpu_s": stats.bound_cpu_s},
        "load_average": [float(v) for v in os.getloadavg()],
        "row_keys": "filter rows by label ('ekf', 'pf@100' for N particles); rmse_m at the "
                    "last epoch (t_final_s) over the runs that did not fail",
        "versions": {"sinsd": __version__, "numpy": np.__version__},
    }
    tmp = out / ".sweep.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1, allow_nan=False))
    os.replace(tmp, out / "sweep.json")
    plots = plot_all(out, doc, spec) if plots else []
    (out / "sweep.md").write_text(markdown(doc, spec, plots))
    return doc


# ------------------------------------------------------------------ markdown
def markdown(doc: dict, spec: Any, plots: Sequence[str]) -> str:
    swept = [k for k in doc["swept"] if k not in ("scenario",)]
    eng = doc["engine"]
    lines = [f"# {spec.title}", "",
             f"{len(doc['cells'])} cells, {doc['runs']} runs per cell, seed {doc['seed']}; "
             f"engine {eng['scheduler']} with {eng['workers']} workers; wall "
             f"{doc['wall_s']:.1f} s (this invocation: {doc['invocation']['run_tasks']} run "
             f"tasks, {doc['invocation']['bound_tasks']} CRB tasks; "
             f"{doc['invocation']['runs_done_before']} (cell, run) pairs found done).", "",
             "RMSE: 3-D position error at the last epoch over the runs that did not fail, "
             "[95 % bootstrap interval]; ANEES at the last epoch; failures; median step time.",
             ""]
    for scen in dict.fromkeys(c["scenario"] for c in doc["cells"]):
        cs = [c for c in doc["cells"] if c["scenario"] == scen]
        labels = list(dict.fromkeys(lbl for c in cs for lbl in c["filters"]))
        lines += [f"## {scen}", ""]
        head = [*swept, "CRB, m", *labels]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
        for c in cs:
            vals = [_fmt(c["params"].get(k)) for k in swept]
            vals.append(f"{c['crb_m']:.4g}" if c["crb_m"] is not None else "—")
            for lbl in labels:
                r = c["filters"].get(lbl)
                if r is None:
                    vals.append("")
                elif r["rmse_m"] is None:
                    vals.append(f"every run failed ({r['failures']})")
                else:
                    lo, hi = r["ci95_m"]
                    an = f"{r['anees']:.3g}" if r["anees"] is not None else "—"
                    vals.append(f"{r['rmse_m']:.4g} [{lo:.4g}, {hi:.4g}], ANEES {an}, "
                                f"{r['failures']} failed, {r['step_ms_median']:.3g} ms")
            lines.append("| " + " | ".join(vals) + " |")
        lines.append("")
        if spec.band_m:
            lo, hi = spec.band_m
            below = [c for c in cs if c["crb_m"] is not None and c["crb_m"] <= hi]
            lines.append(f"Cells whose CRB is at or below the band's top ({hi:g} m, "
                         f"{spec.band_label or 'band'}): {len(below)} of "
                         f"{sum(c['crb_m'] is not None for c in cs)}"
                         + (":" if below else "."))
            for c in below:
                desc = ", ".join(f"{k}={_fmt(c['params'].get(k))}" for k in swept)
                lines.append(f"- {desc}: CRB {c['crb_m']:.3g} m")
            lines.append("")
    if plots:
        lines += ["## Plots", ""] + [f"- `{p}`" for p in plots] + [""]
    return "\n".join(lines)


# ------------------------------------------------------------------ plots
_MARKERS = "osD^v<>ph*"


def _numeric_keys(doc: dict) -> list[str]:
    out = []
    for k in doc["swept"]:
        vals = {c["params"].get(k) for c in doc["cells"]} if k != "scenario" else set()
        if len(vals) > 1 and all(isinstance(v, int | float) and not isinstance(v, bool)
                                 for v in vals):
            out.append(k)
    return out


def plot_all(out: Path, doc: dict, spec: Any) -> list[str]:
    """rmse_<key>.png per numeric swept key and front.png; returns the file names."""
    from sinsd.study.report import _plt

    plt = _plt()
    files = []
    for key in _numeric_keys(doc):
        name = f"rmse_{key}.png"
        plot_key(plt, out / name, doc, key, spec)
        files.append(name)
    plot_front(plt, out / "front.png", doc)
    files.append("front.png")
    return files


def plot_key(plt: Any, path: Path, doc: dict, key: str, spec: Any) -> None:
    """Final RMSE (95 % CI bars) and CRB against ``key``: one panel per scenario, one colour
    per combination of the other swept keys, one marker per filter; log axes where the
    values span a decade or more."""
    scens = list(dict.fromkeys(c["scenario"] for c in doc["cells"]))
    others = [k for k in doc["swept"] if k not in (key, "scenario")]
    n_leg = max(len({tuple(repr(c["params"].get(k)) for k in others)
                     for c in doc["cells"] if c["scenario"] == s}) for s in scens)
    fig, axes = plt.subplots(1, len(scens), figsize=(6.5 * len(scens), 5.0 + 0.45 * n_leg),
                             squeeze=False)
    for ax, scen in zip(axes[0], scens, strict=True):
        cs = [c for c in doc["cells"] if c["scenario"] == scen]
        groups: dict[tuple, list[dict]] = {}
        for c in cs:
            g = tuple((k, repr(c["params"].get(k))) for k in others)
            groups.setdefault(g, []).append(c)
        ys: list[float] = []
        xs = [c["params"][key] for c in cs]
        for gi, (g, members) in enumerate(groups.items()):
            color = f"C{gi % 10}"
            glabel = ", ".join(f"{k}={_fmt(members[0]['params'].get(k))}" for k, _ in g)
            members = sorted(members, key=lambda c: c["params"][key])
            bx = [c["params"][key] for c in members if c["crb_m"] is not None]
            by = [c["crb_m"] for c in members if c["crb_m"] is not None]
            if bx:
                ax.plot(bx, by, "-", color=color, lw=1.2, alpha=0.8,
                        label=f"CRB {glabel}".strip())
                ys += by
            labels = list(dict.fromkeys(lbl for c in members for lbl in c["filters"]))
            for li, lbl in enumerate(labels):
                pts = [(c["params"][key], c["filters"][lbl]) for c in members
                       if lbl in c["filters"] and c["filters"][lbl]["rmse_m"] is not None]
                if not pts:
                    continue
                x = np.array([p[0] for p in pts])
                y = np.array([p[1]["rmse_m"] for p in pts])
                lo = np.array([p[1]["ci95_m"][0] for p in pts])
                hi = np.array([p[1]["ci95_m"][1] for p in pts])
                ax.errorbar(x, y, yerr=[y - lo, hi - y], fmt=_MARKERS[li % len(_MARKERS)],
                            ls=":", color=color, mfc="none", capsize=2, ms=6,
                            label=f"{lbl} {glabel}".strip())
                ys += list(y)
        if spec.band_m:
            ax.axhspan(*spec.band_m, color="0.5", alpha=0.3, label=spec.band_label or "band")
            ys += list(spec.band_m)
        pos = [v for v in xs if v > 0]
        if pos and max(pos) / min(pos) >= 10 and len(pos) == len(xs):
            ax.set_xscale("log")
        if ys and min(ys) > 0 and max(ys) / min(ys) >= 10:
            ax.set_yscale("log")
        ax.set_xlabel(key)
        ax.set_ylabel("position RMSE at the last epoch, m")
        ax.set_title(f"'{scen}': RMSE (markers, 95% CI) and CRB (lines) vs {key}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=1,
                  frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _front(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Pareto front (least RMSE at a given step time): sorted by time, strictly improving."""
    best = math.inf
    out = []
    for x, y in sorted(points):
        if y < best:
            out.append((x, y))
            best = y
    return out


def plot_front(plt: Any, path: Path, doc: dict) -> None:
    """Accuracy–compute front per cell: final RMSE against median step time, a marker per
    filter, each cell's Pareto-optimal filters joined by a line."""
    scens = list(dict.fromkeys(c["scenario"] for c in doc["cells"]))
    fig, axes = plt.subplots(1, len(scens), figsize=(6 * len(scens), 4.8), squeeze=False)
    for ax, scen in zip(axes[0], scens, strict=True):
        colors: dict[str, str] = {}
        any_pt = False
        for c in doc["cells"]:
            if c["scenario"] != scen or not c["filters"]:
                continue
            pts = []
            for lbl, r in c["filters"].items():
                if r["rmse_m"] is None or r["step_ms_median"] is None:
                    continue
                col = colors.setdefault(lbl, f"C{len(colors) % 10}")
                ax.plot(r["step_ms_median"], r["rmse_m"], "o", color=col,
                        label=lbl if not any_pt or lbl not in
                        ax.get_legend_handles_labels()[1] else None)
                any_pt = True
                pts.append((r["step_ms_median"], r["rmse_m"]))
            f = _front(pts)
            if len(f) > 1:
                ax.plot(*zip(*f, strict=True), "-", color="0.6", lw=0.8, zorder=0)
        if any_pt:
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.legend(fontsize=8)
        ax.set_xlabel("median step time, ms")
        ax.set_ylabel("position RMSE at the last epoch, m")
        ax.set_title(f"'{scen}': accuracy vs compute (lines: each cell's front)")
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
