"""The Monte Carlo study: runs, baseline, CRB and observability in the parent (batched over
runs), the filters over runs in worker processes.

Workers are always separate processes (``spawn``), also for ``workers=1``, and use
single-threaded BLAS, so every number is computed in the same environment whatever the
worker count: results are bit-identical for any ``workers``.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sinsd.blas import single_threaded
from sinsd.models.nav import NavModel
from sinsd.models.paper import SinsModel
from sinsd.sim.scenario import MonteCarloRun
from sinsd.study import bounds
from sinsd.study.config import StudyConfig
from sinsd.study.runner import (
    FilterSpec,
    FilterTask,
    NavTask,
    RunResult,
    make_nav_runs,
    make_runs,
    nav_input_refusal,
    nav_label,
    run_nav_task,
    run_task,
)

Array = NDArray[np.float64]


@dataclass
class NavResult:
    """The nav model's references in one scenario (its rows sit in ScenarioResult.filters
    under ``<label>/nav``)."""

    t: Array  # epoch times, s (K,)
    crb: Array  # (K,), m
    crb_info: dict
    skipped: dict[str, str] = field(default_factory=dict)  # row → why it did not run


@dataclass
class ScenarioResult:
    """One scenario: the paper model's references (None when only "nav" ran), the nav
    model's (None when it did not run), and every row's runs."""

    name: str
    t: Array | None  # paper epoch times, s (K,)
    baseline_err: Array | None  # (M, K, 3), m
    baseline_step_s: Array | None  # (K−1,)
    crb: Array | None  # (K,), m
    crb_info: dict | None
    observability: dict | None
    filters: dict[str, list[RunResult]] = field(default_factory=dict)
    filter_cpu_s: dict[str, float] = field(default_factory=dict)  # worker CPU per row
    nav: NavResult | None = None


def _tasks(config: StudyConfig, specs: list[FilterSpec], scenario: str,
           runs: list[MonteCarloRun], chunk: int) -> list[FilterTask]:
    out = []
    for spec in specs:
        for lo in range(0, len(runs), chunk):
            idx = tuple(range(lo, min(lo + chunk, len(runs))))
            out.append(FilterTask(config, spec, scenario, idx, tuple(runs[i] for i in idx)))
    return out


def run_study(config: StudyConfig, specs: list[FilterSpec], *, workers: int = 2,
              progress: bool | None = None) -> dict[str, ScenarioResult]:
    """Run everything; returns per-scenario results (filters' runs in run order). With
    ``"nav"`` in ``config.models`` every spec also runs on the nav model (rows
    ``<label>/nav``) unless it refuses the model's input (then it is listed in
    ``NavResult.skipped`` with the reason)."""
    if workers < 1:
        raise ValueError("workers must be >= 1")
    if progress is None:
        progress = sys.stderr.isatty()
    use_paper = "paper" in config.models
    use_nav = "nav" in config.models
    model = SinsModel(config.model_params())
    nav = NavModel(config.nav_params()) if use_nav else None
    results: dict[str, ScenarioResult] = {}
    chunk = max(1, min(10, math.ceil(config.runs / (2 * workers))))
    tasks: list = []
    paper_runs: dict[str, list[MonteCarloRun]] = {}
    nav_runs: dict[str, list] = {}
    nav_specs: list[FilterSpec] = []
    skipped: dict[str, str] = {}
    if nav is not None:
        for spec in specs:
            why = nav_input_refusal(spec, nav)
            if why is None:
                nav_specs.append(spec)
            else:
                skipped[nav_label(spec.label)] = why
                print(f"sinsd study: skipping {nav_label(spec.label)}: {why}", file=sys.stderr)
    for scen in config.scenarios:
        if use_paper:
            paper_runs[scen] = make_runs(config, model, scen)
            tasks += _tasks(config, specs, scen, paper_runs[scen], chunk)
        if nav is not None:
            nav_runs[scen] = runs = make_nav_runs(config, nav, scen)
            if nav_specs:
                for lo in range(0, len(runs), chunk):
                    idx = tuple(range(lo, min(lo + chunk, len(runs))))
                    tasks.append(NavTask(config, tuple(nav_specs), scen, idx,
                                         tuple(runs[i] for i in idx)))
    # Particle filters first: they are the long tasks, so the pool ends balanced.
    tasks.sort(key=lambda t: not isinstance(t, NavTask) and t.spec.particles is None)
    collected: dict[tuple[str, str], list[RunResult]] = {}
    cpu: dict[tuple[str, str], float] = {}
    total = sum(len(t.run_indices) * (len(t.specs) if isinstance(t, NavTask) else 1)
                for t in tasks)

    from tqdm import tqdm

    bar = tqdm(total=total, unit="run", desc="study", disable=not progress, file=sys.stderr)
    # Children inherit the environment at spawn: one BLAS thread per worker process.
    with single_threaded(), ProcessPoolExecutor(
            max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        futures = {pool.submit(run_nav_task if isinstance(t, NavTask) else run_task, t): t
                   for t in tasks}
        # The batched references run in the parent while the workers start and run.
        for scen in config.scenarios:
            res = ScenarioResult(scen, None, None, None, None, None, None)
            if use_paper:
                runs = paper_runs[scen]
                res.t = runs[0].t
                res.baseline_err, res.baseline_step_s = bounds.baseline(model, runs)
                res.crb, res.crb_info = bounds.crb(bounds.truth_model(model), runs)
                res.observability = bounds.observability(model, runs[0], config.obs_rank_rtol)
            if nav is not None:
                crb, info = bounds.nav_crb(nav, nav_runs[scen])
                res.nav = NavResult(runs[0].t, crb, info, dict(skipped))
            results[scen] = res
        for fut in as_completed(futures):
            task = futures[fut]
            if isinstance(task, NavTask):
                scen, rows, cpus = fut.result()
                for label, rs in rows.items():
                    collected.setdefault((scen, label), []).extend(rs)
                    cpu[(scen, label)] = cpu.get((scen, label), 0.0) + cpus[label]
                    bar.update(len(rs))
                continue
            scen, label, rs, cpu_s = fut.result()
            collected.setdefault((scen, label), []).extend(rs)
            cpu[(scen, label)] = cpu.get((scen, label), 0.0) + cpu_s
            bar.update(len(rs))
    bar.close()
    labels = ([s.label for s in specs] if use_paper else []) + \
        [nav_label(s.label) for s in nav_specs]
    for scen in config.scenarios:
        for label in labels:
            rs = sorted(collected[(scen, label)], key=lambda r: r.run)
            results[scen].filters[label] = rs
            results[scen].filter_cpu_s[label] = cpu[(scen, label)]
    return results
