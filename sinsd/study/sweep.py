"""``sinsd sweep``: the study's filters over a grid of configurations, on the Dask engine.

A sweep is a list of cells (:mod:`sinsd.study.sweep_grid`), each one study configuration with
one scenario and one model. The work is cut into tasks, each a chunk of one cell's runs with
every filter of the cell (a run is drawn once in the task and shared by the filters), plus
one CRB task per cell. Tasks run on an :class:`~sinsd.study.engine.Engine`.

Seeds: run j of a cell uses ``SeedSequence([seed, crc32(scenario)], spawn_key=(j,))``, the
study's seed of run j (:func:`sinsd.study.runner.run_seeds`), and a particle filter's
generator is the study's (:func:`sinsd.study.runner.filter_rng`). A cell's numbers therefore
depend on its parameters, its scenario and j only — not on the chunking, the number of
workers or the cluster — and cells share random numbers: two cells that differ in one
parameter see the same standard-normal draws, so their difference is a paired one. A cell
with ``gnss=on`` runs through :func:`sinsd.study.aided.run_sweep_chunk` with the same run
seeds (its nav run is the ``gnss=off`` cell's; the fixes come from the seed's second child).

Storage (``out``): each finished task is written at once to ``parts/`` (a Parquet file per
chunk of runs, a JSON file per CRB, written to a temporary name and renamed), and the plan
to ``plan.json``. Started again on the same directory with the same plan, the sweep reads
``parts/`` and runs only the missing (cell, run) pairs and CRBs. When every task is done the
parts are gathered into ``runs.parquet`` (one row per run and filter, columns:
:data:`RUN_COLUMNS` and one per swept key) and the summary is written
(:mod:`sinsd.study.sweep_report`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sinsd.study.config import StudyConfig
from sinsd.study.engine import Engine
from sinsd.study.runner import FilterSpec, RunResult, resolve_filters
from sinsd.study.sweep_grid import KEYS, Cell, cell_config, check_cells, expand, swept_keys

# Fixed columns of runs.parquet (the swept keys are added as columns of their own).
RUN_COLUMNS: dict[str, str] = {
    "cell_id": "12 hex digits identifying the cell's parameters",
    "cell": "index of the cell in the sweep",
    "scenario": "truth scenario",
    "model": "paper or nav",
    "filter": "row label ('ekf', 'pf@100')",
    "run": "run index j",
    "seed": "master seed; the run's SeedSequence is ([seed, crc32(scenario)], spawn_key=(j,))",
    "t_final_s": "time of the last epoch, s",
    "err_n_m": "final position error, north, m (NaN if the run failed)",
    "err_e_m": "final position error, east, m",
    "err_d_m": "final position error, down, m",
    "err_m": "final 3-D position error, m",
    "err_any_m": "final 3-D error of the last finite estimate, failed runs included, m",
    "nees": "NEES at the last epoch (NaN if failed)",
    "nees_dof": "dimension of the NEES (27 paper, 21 nav)",
    "failure": "failure reason or empty",
    "failed_at": "epoch index of the failure, -1 if none",
    "step_ms_median": "median wall time of one predict + update, ms",
    "step_ms_mean": "mean wall time of one predict + update, ms",
    "repairs": "covariance repairs during the run",
}
TIMING_COLUMNS = ("step_ms_median", "step_ms_mean")

PLAN_FILE, PARTS_DIR, RUNS_FILE = "plan.json", "parts", "runs.parquet"


@dataclass(frozen=True)
class SweepSpec:
    """What to sweep: the base study configuration, the filter grids and the bound-only
    grids (checked mappings from :func:`sinsd.study.sweep_grid.parse_grid`), an optional
    particle-count override, the chunk size (runs per task) and plot options."""

    base: StudyConfig
    grids: tuple[dict[str, tuple], ...]
    bound_grids: tuple[dict[str, tuple], ...] = ()
    particles: tuple[int, ...] | None = None
    chunk: int = 50
    band_m: tuple[float, float] | None = None
    band_label: str = ""
    title: str = "sweep"


@dataclass
class Plan:
    """Cells with their configurations and rows, checked before any work."""

    spec: SweepSpec
    cells: list[Cell]
    configs: list[StudyConfig]
    rows: list[tuple[FilterSpec, ...]]  # per cell (empty for bound-only cells)
    skipped: list[dict[str, str]]  # per cell: row → why it did not run
    swept: list[str]

    def fingerprint(self) -> dict:
        """The plan as JSON: a directory resumes only a sweep with the same fingerprint."""
        return {
            "cells": [{"cell_id": c.cell_id, "params": _json_params(c.p),
                       "bound_only": c.bound_only, "rows": [s.label for s in r]}
                      for c, r in zip(self.cells, self.rows, strict=True)],
            "base": _json_safe(self.spec.base.to_dict()),
            "runs": self.spec.base.runs,
        }


def _json_safe(v: Any) -> Any:
    return json.loads(json.dumps(v, default=str))


def _json_params(p: dict[str, Any]) -> dict[str, Any]:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in p.items()}


def make_plan(spec: SweepSpec) -> Plan:
    """Expand and check the grids (ValueError naming the key and the allowed values)."""
    if spec.base.runs < 2:
        raise ValueError(f"sweep: runs must be >= 2, got {spec.base.runs}")
    if spec.chunk < 1:
        raise ValueError(f"sweep: chunk must be >= 1, got {spec.chunk}")
    if not spec.grids:
        raise ValueError("sweep: no grid (give --grid KEY=V1,V2,... or a [grid] table)")
    cells = expand(spec.base, spec.grids, spec.bound_grids)
    check_cells(spec.base, cells)
    configs = [cell_config(spec.base, c) for c in cells]
    rows: list[tuple[FilterSpec, ...]] = []
    skipped: list[dict[str, str]] = []
    refusal: dict[tuple, str | None] = {}
    for c, conf in zip(cells, configs, strict=True):
        if c.bound_only:
            rows.append(())
            skipped.append({})
            continue
        specs = resolve_filters(conf.filters, conf.particles, spec.particles)
        why: dict[str, str] = {}
        if c.p["model"] == "nav":
            from sinsd.models.nav import NavModel
            from sinsd.study.runner import nav_input_refusal

            keep = []
            for s in specs:
                k = (s, conf.nav_params())
                if k not in refusal:
                    refusal[k] = nav_input_refusal(s, NavModel(conf.nav_params()))
                if refusal[k] is None:
                    keep.append(s)
                else:
                    why[s.label] = str(refusal[k])
            specs = keep
        rows.append(tuple(specs))
        skipped.append(why)
    return Plan(spec, cells, configs, rows, skipped, swept_keys(cells))


# ------------------------------------------------------------------ worker tasks
def run_seed(config: StudyConfig, scenario: str, j: int) -> np.random.SeedSequence:
    """The study's SeedSequence of run j (``run_seeds(config, scenario)[j]``), built directly."""
    from sinsd.study.runner import key32

    return np.random.SeedSequence([config.seed, key32(scenario)], spawn_key=(j,))


def _row(res: RunResult, t_final: float, dof: int) -> dict[str, Any]:
    e = res.pos_err[-1]
    any_e = res.pos_err_any[-1] if res.pos_err_any is not None else np.full(3, np.nan)
    steps = res.step_s[np.isfinite(res.step_s)] * 1e3
    return {
        "run": int(res.run), "t_final_s": float(t_final),
        "err_n_m": float(e[0]), "err_e_m": float(e[1]), "err_d_m": float(e[2]),
        "err_m": float(np.linalg.norm(e)), "err_any_m": float(np.linalg.norm(any_e)),
        "nees": float(res.nees[-1]), "nees_dof": dof,
        "failure": res.failure or "", "failed_at": -1 if res.failed_at is None
        else int(res.failed_at),
        "step_ms_median": float(np.median(steps)) if steps.size else math.nan,
        "step_ms_mean": float(np.mean(steps)) if steps.size else math.nan,
        "repairs": int(res.repairs),
    }


def runs_task(config: StudyConfig, specs: tuple[FilterSpec, ...], gnss: dict | None,
              run_indices: tuple[int, ...]) -> list[dict[str, Any]]:
    """Engine task: every filter of a cell over runs ``run_indices`` (each run drawn once,
    here, from its own seed); one row dict per run and filter."""
    from sinsd.sim.navrun import make_nav_run
    from sinsd.sim.scenario import make_run
    from sinsd.study.runner import (
        _model,
        _nav_model,
        build_filter,
        filter_rng,
        nav_label,
        run_filter,
        run_nav_filter,
    )

    scen, model_name = config.scenarios[0], config.models[0]
    out: list[dict[str, Any]] = []
    if gnss is not None:
        from sinsd.study.sweep_gnss import GnssCell, aided_runner

        rows = aided_runner()(config, GnssCell(**gnss), specs, scen, run_indices)
        for label, results in rows.items():
            out += [{"filter": label, **_row(r, config.duration_s, 21)} for r in results]
        return out
    with np.errstate(all="ignore"):
        if model_name == "paper":
            model = _model(config.model_params())
            filters = {s.label: build_filter(s, model) for s in specs}
            for j in run_indices:
                rng = np.random.default_rng(run_seed(config, scen, j).spawn(1)[0])
                run = make_run(model, scen, rng, duration_s=config.duration_s,
                               rate_hz=config.rate_hz, ic=config.ic)
                for s in specs:
                    r = run_filter(filters[s.label], run, j, config,
                                   filter_rng(config, scen, j, s.label))
                    out.append({"filter": s.label, **_row(r, run.t[-1], 27)})
        else:
            model = _nav_model(config.nav_params())
            filters = {s.label: build_filter(s, model) for s in specs}
            for j in run_indices:
                rng = np.random.default_rng(run_seed(config, scen, j).spawn(1)[0])
                run = make_nav_run(model, scen, rng, duration_s=config.duration_s,
                                   rate_hz=config.nav_rate_hz, kind=config.nav_sample_kind,
                                   ic=config.ic)
                for s in specs:
                    r = run_nav_filter(filters[s.label], run, j, config,
                                       filter_rng(config, scen, j, nav_label(s.label)))
                    out.append({"filter": s.label, **_row(r, run.t[-1], 21)})
    return out


def bound_task(config: StudyConfig, gnss: dict | None = None) -> dict[str, Any]:
    """Engine task: the cell's posterior CRB at the last epoch, over the cell's runs; with
    ``gnss`` (a cell with gnss=on) the aided bound on run 0's trajectory and fix times
    (:func:`sinsd.study.aided.sweep_bound`)."""
    from sinsd.study import bounds
    from sinsd.study.runner import _model, _nav_model, make_nav_runs, make_runs

    scen = config.scenarios[0]
    t0 = time.process_time()
    if gnss is not None:
        from sinsd.study.aided import sweep_bound
        from sinsd.study.sweep_gnss import GnssCell

        crb_m, t_final = sweep_bound(config, GnssCell(**gnss), scen)
        return {"crb_m": crb_m, "t_final_s": t_final, "cpu_s": time.process_time() - t0}
    if config.models[0] == "paper":
        model = _model(config.model_params())
        runs = make_runs(config, model, scen)
        crb, _ = bounds.crb(bounds.truth_model(model), runs)
    else:
        nav = _nav_model(config.nav_params())
        runs = make_nav_runs(config, nav, scen)
        crb, _ = bounds.nav_crb(nav, runs, check=False)
    return {"crb_m": float(crb[-1]), "t_final_s": float(runs[0].t[-1]),
            "cpu_s": time.process_time() - t0}


# ------------------------------------------------------------------ storage
def _param_type(name: str) -> Any:
    import pyarrow as pa

    kind = KEYS[name].kind if name in KEYS else "str"
    return {"float": pa.float64(), "int": pa.int64(), "bool": pa.bool_()}.get(kind,
                                                                           pa.string())


def _param_value(v: Any) -> Any:
    if isinstance(v, tuple):
        return "+".join(str(x) for x in v)
    return v


def run_schema(param_names: Sequence[str]) -> Any:
    """Arrow schema of runs.parquet: the fixed columns and one column per swept key."""
    import pyarrow as pa

    types = {"cell_id": pa.string(), "cell": pa.int64(), "scenario": pa.string(),
             "model": pa.string(), "filter": pa.string(), "run": pa.int64(),
             "seed": pa.int64(), "nees_dof": pa.int64(), "failure": pa.string(),
             "failed_at": pa.int64(), "repairs": pa.int64()}
    fields = [pa.field(k, types.get(k, pa.float64())) for k in RUN_COLUMNS]
    fields += [pa.field(f"p_{k}", _param_type(k)) for k in param_names
               if k not in ("scenario", "model")]
    return pa.schema(fields)


class RunStore:
    """``out/parts``: one Parquet file per finished chunk, one JSON file per CRB."""

    def __init__(self, out: Path, param_names: Sequence[str]) -> None:
        self.out = out
        self.parts = out / PARTS_DIR
        self.param_names = [k for k in param_names if k not in ("scenario", "model")]
        self.schema = run_schema(param_names)

    def done_runs(self) -> dict[str, set[int]]:
        """(cell id → runs already stored): every filter of a cell is in a chunk's file."""
        import pyarrow.parquet as pq

        done: dict[str, set[int]] = {}
        for p in sorted(self.parts.glob("runs-*.parquet")):
            t = pq.read_table(p, columns=["cell_id", "run"])
            for cid, j in zip(t["cell_id"].to_pylist(), t["run"].to_pylist(), strict=True):
                done.setdefault(cid, set()).add(j)
        return done

    def done_bounds(self) -> dict[str, dict]:
        return {p.stem.removeprefix("bound-"): json.loads(p.read_text())
                for p in self.parts.glob("bound-*.json")}

    def write_runs(self, cell_index: int, cell: Cell, seed: int, rows: list[dict]) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        p = cell.p
        extra = {"cell_id": cell.cell_id, "cell": cell_index, "scenario": p["scenario"],
                 "model": p["model"], "seed": seed}
        extra |= {f"p_{k}": _param_value(p.get(k)) for k in self.param_names}
        table = pa.Table.from_pylist([r | extra for r in rows], schema=self.schema)
        runs = sorted(r["run"] for r in rows)
        name = f"runs-{cell.cell_id}-{runs[0]:06d}-{runs[-1]:06d}-{len(set(runs)):06d}"
        tmp = self.parts / f".{name}.tmp"
        pq.write_table(table, tmp)
        os.replace(tmp, self.parts / f"{name}.parquet")

    def write_bound(self, cell: Cell, d: dict) -> None:
        tmp = self.parts / f".bound-{cell.cell_id}.tmp"
        tmp.write_text(json.dumps(d))
        os.replace(tmp, self.parts / f"bound-{cell.cell_id}.json")

    def gather(self) -> Any:
        """Every stored row, sorted by (cell, filter, run), written to runs.parquet."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        files = sorted(self.parts.glob("runs-*.parquet"))
        tables = [pq.read_table(p, schema=self.schema) for p in files]
        table = pa.concat_tables(tables) if tables else self.schema.empty_table()
        table = table.sort_by([("cell", "ascending"), ("filter", "ascending"),
                               ("run", "ascending")])
        tmp = self.out / f".{RUNS_FILE}.tmp"
        pq.write_table(table, tmp)
        os.replace(tmp, self.out / RUNS_FILE)
        return table


# ------------------------------------------------------------------ the sweep
@dataclass
class SweepStats:
    """What one invocation did: tasks run now and found done, wall and task CPU seconds."""

    run_tasks: int = 0
    bound_tasks: int = 0
    runs_done_before: int = 0
    bounds_done_before: int = 0
    filter_runs: int = 0
    wall_s: float = 0.0
    bound_cpu_s: float = 0.0


def _prepare_dir(out: Path, plan: Plan, fresh: bool) -> None:
    out.mkdir(parents=True, exist_ok=True)
    fp = plan.fingerprint()
    pf = out / PLAN_FILE
    if fresh and (out / PARTS_DIR).exists():
        shutil.rmtree(out / PARTS_DIR)
    if pf.exists() and not fresh:
        old = json.loads(pf.read_text())
        if old != _json_safe(fp):
            raise ValueError(f"sweep: {out} holds results of a different sweep (its "
                             f"{PLAN_FILE} differs); use another --out or --fresh to "
                             f"discard them")
    (out / PARTS_DIR).mkdir(exist_ok=True)
    tmp = out / f".{PLAN_FILE}.tmp"
    tmp.write_text(json.dumps(fp, indent=1))
    os.replace(tmp, pf)


def run_sweep(spec: SweepSpec, out: str | Path, *, engine: Engine | None = None,
              workers: int | None = None, scheduler: str | None = None,
              progress: bool | None = None, fresh: bool = False,
              on_task: Callable[[str, Any], None] | None = None,
              plan: Plan | None = None, t_start: float | None = None,
              plots: bool = True) -> dict:
    """Run (or resume) the sweep into ``out``; returns sweep.json's content.

    ``engine``: an open engine to use (left open); otherwise one is started here (a local
    cluster of ``workers`` processes, or the cluster at ``scheduler``) and closed at the end.
    ``on_task(kind, task)`` is called after each task's result is stored (``kind`` "runs" or
    "bound"). ``fresh`` discards stored results first. ``wall_s`` counts from ``t_start``
    (a ``time.perf_counter()`` value; default: this call). ``plots=False`` skips the PNGs."""
    from sinsd.study import sweep_report

    t0 = time.perf_counter() if t_start is None else t_start
    out = Path(out)
    plan = plan or make_plan(spec)  # every check before any work
    _prepare_dir(out, plan, fresh)
    store = RunStore(out, [k for k, _ in plan.cells[0].params])
    done = store.done_runs()
    bounds_done = store.done_bounds()
    stats = SweepStats(runs_done_before=sum(len(v) for v in done.values()),
                       bounds_done_before=len(bounds_done))
    run_tasks: list[tuple[int, tuple[int, ...]]] = []
    bound_cells: list[int] = []
    for i, (c, rows) in enumerate(zip(plan.cells, plan.rows, strict=True)):
        if c.cell_id not in bounds_done:
            bound_cells.append(i)
        if not rows:
            continue
        have = done.get(c.cell_id, set())
        missing = [j for j in range(spec.base.runs) if j not in have]
        for lo in range(0, len(missing), spec.chunk):
            run_tasks.append((i, tuple(missing[lo:lo + spec.chunk])))
    total = sum(len(idx) * len(plan.rows[i]) for i, idx in run_tasks) + len(bound_cells)
    own = engine is None
    if own:
        engine = Engine(scheduler, workers, progress=progress).__enter__()
    try:
        info = engine.info()
        if run_tasks or bound_cells:
            tasks = [("runs", i, idx) for i, idx in run_tasks] + \
                [("bound", i, ()) for i in bound_cells]
            confs = {i: engine.scatter(plan.configs[i]) for i in {t[1] for t in tasks}}

            def args(t: tuple) -> tuple:
                kind, i, idx = t
                if kind == "bound":
                    return (bound_task, confs[i], _gnss_args(plan.cells[i]))
                gnss = _gnss_args(plan.cells[i])
                return (runs_task, confs[i], plan.rows[i], gnss, idx)

            def units(t: tuple, res: Any) -> int:
                return len(t[2]) * len(plan.rows[t[1]]) if t[0] == "runs" else 1

            for t, res in engine.run(_call, tasks, total=total, units=units, desc="sweep",
                                     args=args):
                kind, i, _ = t
                if kind == "runs":
                    store.write_runs(i, plan.cells[i], spec.base.seed, res)
                    stats.run_tasks += 1
                    stats.filter_runs += len(res)
                else:
                    store.write_bound(plan.cells[i], res)
                    stats.bound_tasks += 1
                    stats.bound_cpu_s += res["cpu_s"]
                if on_task is not None:
                    on_task(kind, t)
    finally:
        if own:
            engine.close()
    table = store.gather()
    stats.wall_s = time.perf_counter() - t0
    return sweep_report.write_outputs(out, plan, table, store.done_bounds(), info, stats,
                                      plots=plots)


def _gnss_args(cell: Cell) -> dict | None:
    p = cell.p
    if not p.get("gnss"):
        return None
    from sinsd.study.sweep_gnss import GnssCell

    return dataclasses.asdict(GnssCell.from_params(p))


def _call(fn: Callable[..., Any], *args: Any) -> Any:
    """Engine task: ``fn(*args)``."""
    return fn(*args)

