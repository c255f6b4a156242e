"""`sinsd sweep`: bad grids rejected before any work, seeds, an interrupted sweep resumed to
the same table, and sweep.json against its schema."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from sinsd.cli import main
from sinsd.publish.schemas import validate
from sinsd.study.config import StudyConfig
from sinsd.study.engine import Engine
from sinsd.study.runner import run_seeds
from sinsd.study.sweep import TIMING_COLUMNS, SweepSpec, make_plan, run_seed, run_sweep
from sinsd.study.sweep_config import build_spec
from sinsd.study.sweep_grid import parse_grid

SCHEMA = Path(__file__).resolve().parents[2] / "sinsd" / "study" / "sweep.schema.json"


@pytest.mark.parametrize(("grid", "words"), [
    (["gyro_bias_sd_typo=1e-4"], ["gyro_bias_sd_typo", "allowed keys", "gyro_bias_sd"]),
    (["gyro_bias_sd="], ["gyro_bias_sd", "empty"]),
    (["gyro_bias_sd=1e-4,-1e-3"], ["gyro_bias_sd", "-1e-3", "out of range", "(0, 1]"]),
    (["scenario=accel,moon"], ["scenario", "moon", "accel", "circle"]),
    (["filters=ekf+kalman"], ["filters", "ekf+kalman", "sckf"]),
    (["model=paper,nav2"], ["model", "nav2", "paper, nav"]),
    (["gnss=maybe"], ["gnss", "on, off"]),
])
def test_bad_grid_is_rejected_naming_key_and_allowed_values(tmp_path, capsys, grid, words):
    out = tmp_path / "sweep"
    args = ["sweep", "--out", str(out), "--runs", "2"]
    for g in grid:
        args += ["--grid", g]
    assert main(args) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, (w, err)
    assert not out.exists()  # rejected before any work started


def test_toml_grid_errors_and_cross_checks(tmp_path):
    with pytest.raises(ValueError, match=r"particles.*\[2, 100000\]"):
        parse_grid({"particles": [1]})
    with pytest.raises(ValueError, match="empty list"):
        parse_grid({"att_sd_deg": []})
    bad = tmp_path / "bad.toml"
    bad.write_text("[sweep]\nrunz = 3\n[[grid]]\ngyro_bias_sd = [1e-4]\n")
    with pytest.raises(ValueError, match=r"runz.*allowed"):
        build_spec(bad)
    spec = SweepSpec(StudyConfig(runs=2), (parse_grid({"gnss_rate_hz": [1.0]}),))
    with pytest.raises(ValueError, match="gnss=on"):
        make_plan(spec)
    spec = SweepSpec(StudyConfig(runs=2), (parse_grid({"gnss": ["on"]}),))
    with pytest.raises(ValueError, match="model=nav"):
        make_plan(spec)


def test_run_seed_is_the_study_seed():
    c = StudyConfig(runs=7, seed=3)
    for j, ss in enumerate(run_seeds(c, "circle")):
        a = np.random.default_rng(ss.spawn(1)[0]).standard_normal(4)
        b = np.random.default_rng(run_seed(c, "circle", j).spawn(1)[0]).standard_normal(4)
        assert np.array_equal(a, b)


def small_spec(**kw) -> SweepSpec:
    base = dataclasses.replace(StudyConfig(), runs=6, duration_s=4.0, filters=("ekf",),
                               seed=11)
    grid = parse_grid({"gyro_bias_sd": [1e-4, 1e-3], "scenario": ["accel"]})
    bounds = parse_grid({"gyro_bias_sd": [3e-4], "scenario": ["accel"]})
    return dataclasses.replace(SweepSpec(base, (grid,), (bounds,), chunk=2), **kw)


def numbers(table) -> dict:
    """Every column of runs.parquet except wall-clock step times."""
    return {k: table.column(k).to_pylist() for k in table.column_names
            if k not in TIMING_COLUMNS}


@pytest.fixture(scope="module")
def engine1():
    with Engine(workers=1, progress=False) as e:
        yield e


class Interrupt(Exception):
    pass


def test_interrupted_sweep_resumes_to_the_same_table(engine1, tmp_path):
    """Stop after 2 of 6 chunk tasks; the second call runs only the 4 missing chunks and the
    CRBs not stored yet, and its table equals an uninterrupted sweep's."""
    import pyarrow.parquet as pq

    spec = small_spec()
    seen: list = []

    def stop(kind, task):
        seen.append(kind)
        if seen.count("runs") == 2:
            raise Interrupt

    with pytest.raises(Interrupt):
        run_sweep(spec, tmp_path / "a", engine=engine1, on_task=stop)
    assert not (tmp_path / "a" / "runs.parquet").exists()
    doc = run_sweep(spec, tmp_path / "a", engine=engine1)
    inv = doc["invocation"]
    assert inv["runs_done_before"] == 4 and inv["run_tasks"] == 4
    assert inv["bounds_done_before"] + inv["bound_tasks"] == 3
    full = run_sweep(spec, tmp_path / "b", engine=engine1, plots=False)
    a = pq.read_table(tmp_path / "a" / "runs.parquet")
    b = pq.read_table(tmp_path / "b" / "runs.parquet")
    assert a.num_rows == 12 and numbers(a) == numbers(b)
    assert [c["crb_m"] for c in doc["cells"]] == [c["crb_m"] for c in full["cells"]]
    # Outputs: the contract and the plots.
    assert validate(json.loads((tmp_path / "a" / "sweep.json").read_text()),
                    json.loads(SCHEMA.read_text())) == []
    cells = {c["params"]["gyro_bias_sd"]: c for c in doc["cells"]}
    assert cells[3e-4]["bound_only"] and cells[3e-4]["filters"] == {}
    row = cells[1e-3]["filters"]["ekf"]
    assert row["ci95_m"][0] <= row["rmse_m"] <= row["ci95_m"][1]
    assert row["failures"] == 0 and row["step_ms_median"] > 0
    for name in ("sweep.md", "rmse_gyro_bias_sd.png", "front.png"):
        assert (tmp_path / "a" / name).stat().st_size > 0
    # A different sweep into the same directory is refused, not mixed in.
    other = small_spec(base=dataclasses.replace(spec.base, seed=12))
    with pytest.raises(ValueError, match="different sweep"):
        run_sweep(other, tmp_path / "a", engine=engine1)
