"""The Monte Carlo study: runs, baseline, CRB and observability in the parent (batched over
runs), the filters over chunks of runs on the Dask engine (:mod:`sinsd.study.engine`).

Filters always run in worker processes with single-threaded BLAS, also for ``workers=1``, so
every number is computed in the same environment whatever the worker count or cluster:
results are bit-identical for any ``workers`` and for a remote ``scheduler``.
"""

from __future__ import annotations

import contextlib
import math
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sinsd.models.nav import NavModel
from sinsd.models.paper import SinsModel
from sinsd.sim.scenario import MonteCarloRun
from sinsd.study import bounds
from sinsd.study.config import StudyConfig
from sinsd.study.engine import STUDY_PRELOAD, Engine, shared_engine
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

# Modules the local cluster's workers import while they start.
PRELOAD = STUDY_PRELOAD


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


def _paper_chunk(config: StudyConfig, spec: FilterSpec, scenario: str,
                 run_indices: tuple[int, ...], runs: list[MonteCarloRun]
                 ) -> tuple[str, str, list[RunResult], float]:
    """Engine task: one filter over a chunk of runs (the runs arrive scattered)."""
    return run_task(FilterTask(config, spec, scenario, run_indices, tuple(runs)))


def _nav_chunk(config: StudyConfig, specs: tuple[FilterSpec, ...], scenario: str,
               run_indices: tuple[int, ...], runs: list
               ) -> tuple[str, dict[str, list[RunResult]], dict[str, float]]:
    """Engine task: every nav filter over a chunk of nav runs."""
    return run_nav_task(NavTask(config, specs, scenario, run_indices, tuple(runs)))


def run_study(config: StudyConfig, specs: list[FilterSpec], *, workers: int = 2,
              progress: bool | None = None, engine: Engine | None = None,
              scheduler: str | None = None, shared: bool = True
              ) -> dict[str, ScenarioResult]:
    """Run everything; returns per-scenario results (filters' runs in run order). With
    ``"nav"`` in ``config.models`` every spec also runs on the nav model (rows
    ``<label>/nav``) unless it refuses the model's input (then it is listed in
    ``NavResult.skipped`` with the reason).

    The filters run on ``engine`` if given (left open); else, with ``scheduler``, on that
    cluster (connected here, disconnected on return); else on a local cluster of
    ``workers`` processes: with ``shared`` this process's shared one
    (:func:`sinsd.study.engine.shared_engine`, closed at exit), otherwise one started here
    and closed on return (the command line's). A cluster that has to start starts in a
    thread while the parent draws the runs, as does a given engine still starting
    (:meth:`Engine.start_in_background`)."""
    if workers < 1:
        raise ValueError("workers must be >= 1")
    if progress is None:
        progress = sys.stderr.isatty()
    own = engine is None and (scheduler is not None or not shared)
    starter = None
    if own:
        engine = Engine(scheduler, workers, progress=progress, preload=PRELOAD)
        started = engine.start_in_background()
    elif engine is None:  # the shared engine has no object before it starts
        starter = ThreadPoolExecutor(1)
        started = starter.submit(shared_engine, workers, PRELOAD)
    else:  # given, perhaps still starting in the background: draw the runs meanwhile
        started = engine.pending_start
    try:
        return _run_study(config, specs, engine, started, workers, progress)
    finally:
        if starter is not None:
            with contextlib.suppress(BaseException):
                started.result()
            starter.shutdown()
        if own:
            engine.close()


def _run_study(config: StudyConfig, specs: list[FilterSpec], engine: Engine | None,
               started, workers: int, progress: bool) -> dict[str, ScenarioResult]:
    use_paper = "paper" in config.models
    use_nav = "nav" in config.models
    model = SinsModel(config.model_params())
    nav = NavModel(config.nav_params()) if use_nav else None
    results: dict[str, ScenarioResult] = {}
    chunk = max(1, min(10, math.ceil(config.runs / (2 * workers))))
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
        if nav is not None:
            nav_runs[scen] = make_nav_runs(config, nav, scen)

    def references(scen: str) -> ScenarioResult:
        """The scenario's batched references (baseline, CRB, observability; the nav CRB)."""
        res = ScenarioResult(scen, None, None, None, None, None, None)
        if use_paper:
            runs = paper_runs[scen]
            res.t = runs[0].t
            res.baseline_err, res.baseline_step_s = bounds.baseline(model, runs)
            res.crb, res.crb_info = bounds.crb(bounds.truth_model(model), runs)
            res.observability = bounds.observability(model, runs[0], config.obs_rank_rtol)
        if nav is not None:
            crb, info = bounds.nav_crb(nav, nav_runs[scen])
            res.nav = NavResult(nav_runs[scen][0].t, crb, info, dict(skipped))
        return res

    # The references run in the parent: one scenario after another while the local cluster
    # starts, the rest while the workers run the filters.
    pending = list(config.scenarios)
    if started is not None:
        while pending and not started.done():
            scen = pending.pop(0)
            results[scen] = references(scen)
        up = started.result()  # the engine is up
        engine = engine if engine is not None else up
    # Tasks: (kind, row spec(s), scenario, run indices, scattered runs). Each chunk of runs
    # is sent to the cluster once and shared by the filters that run over it.
    conf = engine.scatter(config)
    tasks: list[tuple] = []
    for scen in config.scenarios:
        for kind, runs in (("paper", paper_runs.get(scen)), ("nav", nav_runs.get(scen))):
            if runs is None or (kind == "nav" and not nav_specs):
                continue
            for lo in range(0, len(runs), chunk):
                idx = tuple(range(lo, min(lo + chunk, len(runs))))
                data = engine.scatter([runs[i] for i in idx])
                if kind == "nav":
                    tasks.append(("nav", tuple(nav_specs), scen, idx, data))
                else:
                    tasks += [("paper", spec, scen, idx, data) for spec in specs]
    # Particle filters first: they are the long tasks, so the cluster ends balanced.
    tasks.sort(key=lambda t: not (t[0] == "paper" and t[1].particles is not None))
    collected: dict[tuple[str, str], list[RunResult]] = {}
    cpu: dict[tuple[str, str], float] = {}
    total = sum(len(t[3]) * (len(t[1]) if t[0] == "nav" else 1) for t in tasks)

    def units(task: tuple, res: tuple) -> int:
        return len(task[3]) * (len(task[1]) if task[0] == "nav" else 1)

    def fn_args(task: tuple) -> tuple:
        return (_nav_chunk if task[0] == "nav" else _paper_chunk, conf, *task[1:])

    done = engine.run(_call, tasks, total=total, units=units, desc="study", args=fn_args,
                      progress=progress)
    for scen in pending:
        results[scen] = references(scen)
    for task, out in done:
        if task[0] == "nav":
            scen, rows, cpus = out
            for label, rs in rows.items():
                collected.setdefault((scen, label), []).extend(rs)
                cpu[(scen, label)] = cpu.get((scen, label), 0.0) + cpus[label]
            continue
        scen, label, rs, cpu_s = out
        collected.setdefault((scen, label), []).extend(rs)
        cpu[(scen, label)] = cpu.get((scen, label), 0.0) + cpu_s
    labels = ([s.label for s in specs] if use_paper else []) + \
        [nav_label(s.label) for s in nav_specs]
    for scen in config.scenarios:
        for label in labels:
            rs = sorted(collected[(scen, label)], key=lambda r: r.run)
            results[scen].filters[label] = rs
            results[scen].filter_cpu_s[label] = cpu[(scen, label)]
    return results


def _call(fn, *args):
    """Engine task: ``fn(*args)`` (lets one submission carry the function to run)."""
    return fn(*args)
