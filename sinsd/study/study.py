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
from sinsd.models.paper import SinsModel
from sinsd.sim.scenario import MonteCarloRun
from sinsd.study import bounds
from sinsd.study.config import StudyConfig
from sinsd.study.runner import FilterSpec, FilterTask, RunResult, make_runs, run_task

Array = NDArray[np.float64]


@dataclass
class ScenarioResult:
    name: str
    t: Array  # epoch times, s (K,)
    baseline_err: Array  # (M, K, 3), m
    baseline_step_s: Array  # (K−1,)
    crb: Array  # (K,), m
    crb_info: dict
    observability: dict
    filters: dict[str, list[RunResult]] = field(default_factory=dict)
    filter_cpu_s: dict[str, float] = field(default_factory=dict)  # worker CPU per row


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
    """Run everything; returns per-scenario results (filters' runs in run order)."""
    if workers < 1:
        raise ValueError("workers must be >= 1")
    if progress is None:
        progress = sys.stderr.isatty()
    model = SinsModel(config.model_params())
    results: dict[str, ScenarioResult] = {}
    all_runs: dict[str, list[MonteCarloRun]] = {}
    for scen in config.scenarios:
        all_runs[scen] = make_runs(config, model, scen)

    chunk = max(1, min(10, math.ceil(config.runs / (2 * workers))))
    tasks = [t for scen in config.scenarios
             for t in _tasks(config, specs, scen, all_runs[scen], chunk)]
    # Particle filters first: they are the long tasks, so the pool ends balanced.
    tasks.sort(key=lambda t: t.spec.particles is None)
    collected: dict[tuple[str, str], list[RunResult]] = {}
    cpu: dict[tuple[str, str], float] = {}
    total = sum(len(t.run_indices) for t in tasks)

    from tqdm import tqdm

    bar = tqdm(total=total, unit="run", desc="study", disable=not progress, file=sys.stderr)
    # Children inherit the environment at spawn: one BLAS thread per worker process.
    with single_threaded(), ProcessPoolExecutor(
            max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        futures = {pool.submit(run_task, t): t for t in tasks}
        # The batched references run in the parent while the workers start and run.
        for scen in config.scenarios:
            runs = all_runs[scen]
            err, step = bounds.baseline(model, runs)
            crb, info = bounds.crb(bounds.truth_model(model), runs)
            obs = bounds.observability(model, runs[0], config.obs_rank_rtol)
            results[scen] = ScenarioResult(scen, runs[0].t, err, step, crb, info, obs)
        for fut in as_completed(futures):
            scen, label, res, cpu_s = fut.result()
            collected.setdefault((scen, label), []).extend(res)
            cpu[(scen, label)] = cpu.get((scen, label), 0.0) + cpu_s
            bar.update(len(res))
    bar.close()
    for scen in config.scenarios:
        for spec in specs:
            rs = sorted(collected[(scen, spec.label)], key=lambda r: r.run)
            results[scen].filters[spec.label] = rs
            results[scen].filter_cpu_s[spec.label] = cpu[(scen, spec.label)]
    return results
