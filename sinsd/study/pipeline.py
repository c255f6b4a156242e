"""One call from a configuration to the study's files (summary.json, summary.md, rmse.csv,
plots; their keys are listed in docs/study.md). The CLI and the tests both go through
:func:`run_pipeline`."""

from __future__ import annotations

import contextlib
import io
import json
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sinsd import __version__
from sinsd.study import report
from sinsd.study.config import StudyConfig
from sinsd.study.engine import Engine, engine_for, shared_engine
from sinsd.study.metrics import chi2_band
from sinsd.study.runner import resolve_filters
from sinsd.study.study import PRELOAD, run_study
from sinsd.study.summary import is_nav, summarize

OUTPUT_FILES = ("summary.json", "summary.md", "rmse.csv", "compute_time.png", "pareto.png")


def output_files(scenarios: tuple[str, ...], models: tuple[str, ...] = ("paper",)
                 ) -> list[str]:
    """Files a study writes: per scenario ``rmse_<s>.png``/``nees_<s>.png`` for the paper
    model and ``rmse_<s>_nav.png``/``nees_<s>_nav.png`` for the nav model."""
    out = list(OUTPUT_FILES) if scenarios else ["summary.json", "summary.md", "rmse.csv"]
    for suffix, m in (("", "paper"), ("_nav", "nav")):
        if m in models:
            out += [f"rmse_{s}{suffix}.png" for s in scenarios]
            out += [f"nees_{s}{suffix}.png" for s in scenarios]
    return out


def run_gnss_cases(config: StudyConfig, specs: list, out: Path, *, workers: int,
                   progress: bool, engine: Engine | None = None) -> dict | None:
    """The GNSS-aided cases (``config.gnss.cases``; none: None) with every row of ``specs``
    that runs the nav model: their JSON (summary.json's ``gnss``) and plots in ``out``."""
    if not config.gnss.cases:
        return None
    from sinsd.models.nav import NavModel
    from sinsd.study.aided import run_gnss
    from sinsd.study.aided_report import plot_gnss, summarize_gnss
    from sinsd.study.runner import nav_input_refusal

    nav = NavModel(config.nav_params())
    ok = [s for s in specs if nav_input_refusal(s, nav) is None]
    results = run_gnss(config, ok, workers=workers, progress=progress, engine=engine)
    js, curves = summarize_gnss(config, results)
    plot_gnss(out, config, curves)
    return js


def _png(fn: Callable[..., None], args: tuple, kwargs: dict) -> bytes:
    """Engine task: one plot, drawn into memory; returns the PNG file's bytes."""
    buf = io.BytesIO()
    fn(buf, *args, **kwargs)
    return buf.getvalue()


def _draw(out: Path, jobs: list[tuple], engine: Engine | None) -> None:
    """Write each job's plot ``out/<file>``: drawn by the engine's workers side by side
    when an engine is given (the files are written here, so a remote cluster needs no
    shared disk), else one after another in this process."""
    if engine is None:
        for name, fn, args, kwargs in jobs:
            fn(out / name, *args, **kwargs)
        return
    done = engine.run(_png, jobs, total=len(jobs), units=lambda task, res: 1,
                      desc="plots", args=lambda j: j[1:], progress=False)
    for (name, *_), png in done:
        (out / name).write_bytes(png)


def run_pipeline(config: StudyConfig, out: str | Path, *, workers: int = 2,
                 particles: tuple[int, ...] | None = None,
                 progress: bool | None = None, t_start: float | None = None,
                 scheduler: str | None = None, engine: Engine | None = None,
                 shared: bool = True) -> dict:
    """Run the study and write every output into ``out``; returns summary.json's content.
    The filters run on ``engine``, else on the cluster at ``scheduler``, else on a local
    cluster of ``workers`` processes, this process's shared one unless ``shared=False``
    (:func:`sinsd.study.study.run_study`)."""
    t0 = time.perf_counter() if t_start is None else t_start
    cpu0 = time.process_time()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    specs = resolve_filters(config.filters, config.particles, particles)
    if not specs:
        raise ValueError("no filter to run")
    t1 = time.perf_counter()
    # One engine for the scenarios and the GNSS cases: the one given, else (the command
    # line: a scheduler, or a cluster of its own) one started here, else the shared one.
    # (Without GNSS cases run_study picks its engine itself, starting one while it draws the
    # runs.)
    with contextlib.ExitStack() as stack:
        if config.gnss.cases:
            engine = stack.enter_context(engine_for(
                engine, scheduler=scheduler, workers=workers, shared=shared,
                progress=progress, preload=PRELOAD))
        results = run_study(config, specs, workers=workers, progress=progress,
                            engine=engine, scheduler=scheduler,
                            shared=shared) if config.scenarios else {}
        gnss = run_gnss_cases(config, specs, out, workers=workers, progress=bool(progress),
                              engine=engine)
        t2 = time.perf_counter()
        scen_json, series = summarize(config, results)
        t = {k: r.t for k, r in results.items()}
        crb = {k: r.crb for k, r in results.items()}
        nav = {k: (r.nav.t, r.nav.crb) for k, r in results.items() if r.nav is not None}
        report.write_csv(out / "rmse.csv", t, series, crb, nav)
        jobs: list[tuple] = []  # (file name, plot function, its arguments after the file)
        for name, rows in series.items():
            meta = {"filters": scen_json[name]["filters"], "runs": config.runs}
            if "paper" in config.models:
                prow = {k: v for k, v in rows.items() if not is_nav(k)}
                jobs.append((f"rmse_{name}.png", report.plot_rmse,
                             (name, t[name], prow, crb[name], meta), {}))
                jobs.append((f"nees_{name}.png", report.plot_nees,
                             (name, t[name], prow, chi2_band(27, config.runs, config.ci_level),
                              meta), {}))
            if name in nav:
                nrow = {k: v for k, v in rows.items() if is_nav(k)}
                tn, cn = nav[name]
                jobs.append((f"rmse_{name}_nav.png", report.plot_rmse,
                             (f"{name}, nav model", tn, nrow, cn, meta), {}))
                jobs.append((f"nees_{name}_nav.png", report.plot_nees,
                             (f"{name}, nav model", tn, nrow,
                              chi2_band(21, config.runs, config.ci_level), meta), {"dof": 21}))
        if scen_json:
            jobs.append(("compute_time.png", report.plot_compute_time, (scen_json,), {}))
            jobs.append(("pareto.png", report.plot_pareto, (scen_json,), {}))
        # The plots on the engine that ran the study if it is still open (given, or this
        # call's), else on the shared one if that ran it, else here.
        plot_engine = engine if engine is not None else (
            shared_engine(workers, PRELOAD) if shared and scheduler is None and results
            else None)
        _draw(out, jobs, plot_engine)
    t3 = time.perf_counter()
    summary = {
        "config": config.to_dict(),
        "wall_s": 0.0,
        "paper_table3_m": dict(config.paper_table3_m),
        "scenarios": scen_json,
        "filters_run": [s.label for s in specs],
        "particles_override": list(particles) if particles else None,
        "workers": workers,
        "scheduler": scheduler or (engine.scheduler if engine is not None else None)
        or "local",
        "load_average": [float(v) for v in load0],
        "timing_s": {"setup": t1 - t0, "runs_filters_references": t2 - t1,
                     "summary_and_plots": t3 - t2},
        # CPU seconds: the parent (runs, baseline, CRB, summary, plots) and the workers'
        # filter runs. On an idle host wall_s ≈ parent + workers/number of workers.
        "cpu_s": {"parent": time.process_time() - cpu0,
                  "workers_filters": float(sum(r.filter_cpu_s.get(s.label, 0.0)
                                               for r in results.values() for s in specs))},
        "ci_method": (f"percentile bootstrap over runs, {config.bootstrap_samples} resamples,"
                      f" level {config.ci_level}"),
        "anees_definition": ("mean over runs of the NEES at the last epoch: 27-dim for the "
                             "paper model, 21-dim (tangent error) for the nav rows"),
        "row_keys": ("paper-model rows by filter label ('ekf', 'pf@100', 'baseline'); "
                     "nav-model rows '<label>/nav' in the same scenario ('ekf/nav'), "
                     "each row's 'model' says which"),
        "failure_definition": (f"FilterError, non-finite estimate, non-PD covariance, or "
                               f"NEES > {config.divergence_nees:g} or position error > "
                               f"{config.divergence_pos_m:g} m at any epoch"),
        "versions": {"sinsd": __version__, "numpy": np.__version__,
                     "python": platform.python_version()},
    }
    if gnss is not None:
        summary["gnss"] = gnss
    summary["wall_s"] = time.perf_counter() - t0
    if scen_json:
        report.write_markdown(out / "summary.md", summary, config)
    else:  # the GNSS cases alone (--scenarios none)
        with open(out / "summary.md", "w") as fh:
            fh.write(f"# sinsd study — GNSS-aided cases\n\nSeed {config.seed}, workers "
                     f"{workers}; wall time {summary['wall_s']:.1f} s (load average "
                     f"{load0[0]:.1f} at the start: the host is shared).\n")
    if gnss is not None:
        from sinsd.study.aided_report import markdown_gnss

        with open(out / "summary.md", "a") as fh:
            fh.write("\n".join(markdown_gnss(gnss, config)) + "\n")
    with open(out / "summary.json", "w") as fh:
        json.dump(summary, fh, indent=2, allow_nan=False)
    return summary
