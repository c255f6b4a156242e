"""`sinsd sweep` with gnss=off,on: the aided cell runs through the aided study's runner, its
final horizontal error is far below the unaided cell's, its CRB is the aided bound, and the
numbers computed in a worker equal those computed here (seeds per (cell, run) only)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from sinsd.publish.schemas import validate
from sinsd.study.aided import run_sweep_chunk, sweep_run
from sinsd.study.config import StudyConfig
from sinsd.study.engine import shared_engine
from sinsd.study.sweep import SweepSpec, make_plan, run_sweep, runs_task
from sinsd.study.sweep_gnss import GnssCell
from sinsd.study.sweep_grid import parse_grid

SCHEMA = Path(__file__).resolve().parents[2] / "sinsd" / "study" / "sweep.schema.json"


def spec() -> SweepSpec:
    base = dataclasses.replace(StudyConfig(), runs=2, duration_s=10.0, filters=("ekf",),
                               seed=7)
    grid = parse_grid({"gnss": ["off", "on"], "scenario": ["copter"], "model": ["nav"]})
    return SweepSpec(base, (grid,), chunk=1)


def test_gnss_on_cell_runs_aided_and_beats_the_unaided_cell(tmp_path):
    import pyarrow.parquet as pq

    doc = run_sweep(spec(), tmp_path / "s", engine=shared_engine(1), plots=False)
    assert validate(json.loads((tmp_path / "s" / "sweep.json").read_text()),
                    json.loads(SCHEMA.read_text())) == []
    t = pq.read_table(tmp_path / "s" / "runs.parquet").to_pylist()
    assert len(t) == 4 and all(r["failure"] == "" for r in t)
    horiz = {(r["p_gnss"], r["run"]): math.hypot(r["err_n_m"], r["err_e_m"]) for r in t}
    for j in range(2):
        # 10 s unaided on the nav model drifts metres; 5-Hz fixes of σ 1.5 m hold it < 2 m.
        assert horiz[(True, j)] < 2.0 < horiz[(False, j)]
        assert horiz[(True, j)] < 0.1 * horiz[(False, j)]
    crb = {c["params"]["gnss"]: c["crb_m"] for c in doc["cells"]}
    assert crb[True] < 2.0 < crb[False]  # the aided bound, not the unaided one
    # The worker's numbers equal an in-process run of the same cell (seeds per cell and run).
    plan = make_plan(spec())
    i = [c.p["gnss"] for c in plan.cells].index(True)
    here = runs_task(plan.configs[i], plan.rows[i], dataclasses.asdict(GnssCell()), (1, 0))
    for r in here:
        assert r["err_n_m"] == next(x["err_n_m"] for x in t
                                    if x["p_gnss"] and x["run"] == r["run"])


def test_outage_drops_the_last_fixes_and_keeps_the_rest():
    conf = dataclasses.replace(StudyConfig(), duration_s=10.0, seed=7, runs=2)
    from sinsd.models.nav import NavModel

    model = NavModel(conf.nav_params())
    full = sweep_run(model, conf, GnssCell(2.0, 0.0), "circle", 1)
    cut = sweep_run(model, conf, GnssCell(2.0, 4.0), "circle", 1)
    t_full = np.array([f.t_s for f in full.fixes])
    t_cut = np.array([f.t_s for f in cut.fixes])
    assert t_cut.max() < 6.0 <= t_full.max()
    assert np.array_equal(t_cut, t_full[t_full < 6.0])  # same fixes before the outage
    assert np.array_equal(cut.nav.x_true, full.nav.x_true)
    specs = make_plan(spec()).rows[0]
    rows = run_sweep_chunk(conf, GnssCell(2.0, 4.0), specs, "circle", (1,))
    assert list(rows) == ["ekf"] and rows["ekf"][0].run == 1
    assert np.isfinite(rows["ekf"][0].pos_err[-1]).all()
