"""Benchmarks of the sweep engine (figures in docs/sweep.md)::

    python -m sinsd.study.sweep_bench rates     [--runs 10] [--duration 60]
    python -m sinsd.study.sweep_bench overhead  [--tasks 400]
    python -m sinsd.study.sweep_bench scaling   [--cells 20] [--runs 100] [--duration 5]
                                                [--chunk 10]

* ``rates``: runs per second on one core for each filter on one cell (``circle``, the
  default study configuration): one process, the sweep's task function, per wall second
  and per CPU second;
* ``overhead``: engine cost per task: empty tasks through a local cluster of one worker,
  wall / tasks, and the client's (scheduler included) and the worker's CPU per task;
* ``scaling``: a sweep of cells × runs EKF runs on a local cluster of 1 and of 2 workers
  (cluster start excluded): runs/s each and their ratio, the workers' CPU seconds and the
  cores they got (CPU / wall: below the worker count on a host shared with other work).

Each prints one JSON line with the host's load average before and after.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
import tempfile
import time

from sinsd.blas import default_single_thread


def _load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def rates(runs: int, duration: float) -> dict:
    from sinsd.study.config import StudyConfig
    from sinsd.study.runner import resolve_filters
    from sinsd.study.sweep import runs_task

    base = dataclasses.replace(StudyConfig(), scenarios=("circle",), runs=runs,
                               duration_s=duration)
    out = {}
    for spec in resolve_filters(base.filters, base.particles, None):
        runs_task(base, (spec,), None, (0,))  # warm-up: imports, model, kernels
        t0, c0 = time.perf_counter(), time.process_time()
        rows = runs_task(base, (spec,), None, tuple(range(runs)))
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        out[spec.label] = {"runs_per_s_wall": runs / dt, "runs_per_cpu_s": runs / dc,
                           "cpu_s_per_run": dc / runs,
                           "failures": sum(r["failure"] != "" for r in rows)}
    return out


def _noop(i: int) -> int:
    return i


def overhead(tasks: int) -> dict:
    from sinsd.study.engine import Engine

    with Engine(workers=1, progress=False) as eng:
        list(eng.run(_noop, range(20), total=20, units=lambda t, r: 1))  # warm-up
        w0 = eng.client.run(time.process_time)
        t0, c0 = time.perf_counter(), time.process_time()
        n = sum(1 for _ in eng.run(_noop, range(tasks), total=tasks, units=lambda t, r: 1))
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        w1 = eng.client.run(time.process_time)
    wc = sum(w1[k] - w0[k] for k in w1)
    return {"tasks": n, "wall_s": dt, "ms_per_task": 1e3 * dt / n,
            "parent_cpu_ms_per_task": 1e3 * dc / n, "worker_cpu_ms_per_task": 1e3 * wc / n}


def scaling(cells: int, runs: int, duration: float, chunk: int = 10) -> dict:
    import numpy as np

    from sinsd.study.config import StudyConfig
    from sinsd.study.engine import Engine
    from sinsd.study.sweep import SweepSpec, run_sweep
    from sinsd.study.sweep_grid import parse_grid

    base = dataclasses.replace(StudyConfig(), runs=runs, duration_s=duration,
                               filters=("ekf",), scenarios=("circle",))
    grid = parse_grid({"gyro_bias_sd": [float(v) for v in np.geomspace(1e-5, 3e-3, cells)]})
    spec = SweepSpec(base, (grid,), chunk=chunk)
    out: dict = {"filter_runs": cells * runs, "chunk": chunk}
    tables = {}
    for w in (1, 2):
        d = tempfile.mkdtemp(prefix=f"sweep_bench_{w}_")
        try:
            with Engine(workers=w, progress=False) as eng:
                load0 = _load()
                cpu0 = eng.client.run(time.process_time)
                p0 = time.process_time()
                t0 = time.perf_counter()
                doc = run_sweep(spec, d, engine=eng, plots=False)
                dt = time.perf_counter() - t0
                p1 = time.process_time()
                cpu1 = eng.client.run(time.process_time)
            import pyarrow.parquet as pq

            t = pq.read_table(os.path.join(d, "runs.parquet"))
            tables[w] = t.column("err_m").to_pylist()
            wcpu = sum(cpu1[k] - cpu0[k] for k in cpu1)
            out[f"workers_{w}"] = {"wall_s": dt, "runs_per_s": cells * runs / dt,
                                   "worker_cpu_s": wcpu, "parent_cpu_s": p1 - p0,
                                   "cpu_ms_per_run": 1e3 * wcpu / (cells * runs),
                                   "cores_used": wcpu / dt,
                                   "load_before": load0, "load_after": _load(),
                                   "engine": doc["engine"]["workers"]}
        finally:
            shutil.rmtree(d, ignore_errors=True)
    out["speedup"] = out["workers_2"]["runs_per_s"] / out["workers_1"]["runs_per_s"]
    out["identical"] = tables[1] == tables[2]
    return out


def main(argv: list[str] | None = None) -> int:
    default_single_thread()
    p = argparse.ArgumentParser(prog="python -m sinsd.study.sweep_bench")
    p.add_argument("what", choices=("rates", "overhead", "scaling"))
    p.add_argument("--runs", type=int, default=None)
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--tasks", type=int, default=400)
    p.add_argument("--cells", type=int, default=20)
    p.add_argument("--chunk", type=int, default=10, help="scaling: runs per task")
    a = p.parse_args(argv)
    load0 = _load()
    if a.what == "rates":
        res = rates(a.runs or 10, a.duration or 60.0)
    elif a.what == "overhead":
        res = overhead(a.tasks)
    else:
        res = scaling(a.cells, a.runs or 100, a.duration or 5.0, a.chunk)
    print(json.dumps({"bench": a.what, "result": res, "load_before": load0,
                      "load_after": _load(), "cpus": os.cpu_count()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
