"""End-to-end `sinsd study` on a small problem: files, JSON contract (RMSE at 60 s and at the
last epoch), workers invariance, seed reproducibility, and the packaged default config."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import sinsd
from sinsd.cli import main
from sinsd.study.config import DEFAULT_CONFIG_PATH, StudyConfig
from sinsd.study.pipeline import output_files, run_pipeline

SMALL = dict(scenarios=("accel", "circle"), filters=("ekf", "ukf", "ckf", "sckf"), runs=4,
             duration_s=6.0)
ROW_FIELDS = {"rmse_60s_m", "rmse_final_m", "t_final_s", "ci95_m", "anees", "anees_band",
              "step_ms_median", "failures"}


def _numbers(summary: dict) -> dict:
    """The summary without wall-clock quantities (timings, wall_s, worker count)."""
    s = json.loads(json.dumps(summary))
    for key in ("wall_s", "workers", "load_average", "timing_s", "cpu_s"):
        s.pop(key)
    for scen in s["scenarios"].values():
        for row in scen["filters"].values():
            row.pop("step_ms_median")
            row.pop("cpu_s", None)
    return s


@pytest.fixture(scope="module")
def cli_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study_cli")
    rc = main(["study", "--runs", "4", "--duration", "6", "--filters", "ekf,ukf,ckf,sckf",
               "--workers", "2", "--seed", "7", "--out", str(out)])
    assert rc == 0
    return out


@pytest.fixture(scope="module")
def small_config():
    return dataclasses.replace(StudyConfig(), seed=7, **SMALL)


def test_every_output_file_and_field(cli_study):
    for name in output_files(("accel", "circle")):
        p = cli_study / name
        assert p.exists() and p.stat().st_size > 0, name
    s = json.loads((cli_study / "summary.json").read_text())
    assert {"config", "wall_s", "paper_table3_m", "scenarios"} <= set(s)
    assert s["wall_s"] > 0
    assert s["paper_table3_m"] == {"ekf": 33.9, "ukf": 32.1, "ckf": 28.0, "sckf": 32.5,
                                   "mpf": 28.5}
    assert s["config"]["runs"] == 4 and s["config"]["duration_s"] == 6.0
    assert set(s["scenarios"]) == {"accel", "circle"}
    for scen in s["scenarios"].values():
        assert isinstance(scen["crb_60s_m"], float) and scen["crb_60s_m"] > 0
        assert isinstance(scen["observability_rank"], int)
        # The 28 states are not all observable from IMU samples alone (docs/study.md).
        assert 0 < scen["observability_rank"] < 28
        assert set(scen["filters"]) == {"ekf", "ukf", "ckf", "sckf", "baseline"}
        for label, row in scen["filters"].items():
            assert ROW_FIELDS <= set(row), label
            assert row["failures"] == 0
            lo, hi = row["ci95_m"]
            # A 6-s run has no epoch at 60 s: the 60-s RMSE is null, the final one is at 6 s.
            assert row["rmse_60s_m"] is None
            assert row["t_final_s"] == 6.0
            assert lo <= row["rmse_final_m"] <= hi
            assert row["step_ms_median"] > 0
            if label == "baseline":
                assert row["anees"] is None and row["anees_band"] is None
            else:
                a, b = row["anees_band"]
                assert a < 27 < b and row["anees"] > 0
                assert set(row["nees_blocks_60s"]) == {"r", "v", "att", "a", "w", "s_a",
                                                       "s_w", "b_a", "b_w"}
    md = (cli_study / "summary.md").read_text()
    for needle in ("Table 3", "95 %", "Observability", "rank", "direct integration", "CRB",
                   "33.9"):
        assert needle in md
    with open(cli_study / "rmse.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["t_s", "scenario", "filter", "rmse_m", "crb_m"]
    assert len(rows) == 2 * 5 * 7  # scenarios × (4 filters + baseline) × epochs
    assert all(math.isfinite(float(r["rmse_m"])) for r in rows)
    # The last epoch of the csv is the summary's number.
    last = [r for r in rows if r["scenario"] == "accel" and r["filter"] == "ckf"][-1]
    assert float(last["rmse_m"]) == pytest.approx(
        s["scenarios"]["accel"]["filters"]["ckf"]["rmse_final_m"], rel=1e-5)
    assert "rmse_final_m" in md and "t = 6 s" in md


def test_workers_invariance_and_seed_reproducibility(cli_study, small_config, tmp_path):
    ref = json.loads((cli_study / "summary.json").read_text())
    one = run_pipeline(small_config, tmp_path / "w1", workers=1)
    assert _numbers(one) == _numbers(ref)  # bit-identical: 1 worker vs 2 workers
    other = run_pipeline(dataclasses.replace(small_config, seed=8), tmp_path / "s8",
                         workers=2)
    a = ref["scenarios"]["accel"]["filters"]["ckf"]["rmse_final_m"]
    assert other["scenarios"]["accel"]["filters"]["ckf"]["rmse_final_m"] != a


def test_plots_drawn_by_the_workers_equal_those_drawn_here(cli_study, tmp_path):
    """The engine's workers draw the plots into memory; the files are byte for byte what
    this process draws."""
    from sinsd.study import report
    from sinsd.study.engine import shared_engine
    from sinsd.study.pipeline import _draw
    from sinsd.study.study import PRELOAD

    scen = json.loads((cli_study / "summary.json").read_text())["scenarios"]
    jobs = [("compute_time.png", report.plot_compute_time, (scen,), {}),
            ("pareto.png", report.plot_pareto, (scen,), {})]
    (tmp_path / "w").mkdir()
    (tmp_path / "h").mkdir()
    _draw(tmp_path / "w", jobs, shared_engine(2, PRELOAD))
    _draw(tmp_path / "h", jobs, None)
    for name, *_ in jobs:
        png = (tmp_path / "w" / name).read_bytes()
        assert png.startswith(b"\x89PNG") and len(png) > 10_000
        assert png == (tmp_path / "h" / name).read_bytes()


def test_unknown_filter_named_by_user_is_an_error(tmp_path, capsys):
    rc = main(["study", "--runs", "2", "--duration", "2", "--filters", "ekf,nosuch",
               "--out", str(tmp_path)])
    assert rc == 2
    assert "nosuch" in capsys.readouterr().err


def test_bad_command_line_is_an_error_naming_the_option(tmp_path, capsys):
    for argv, word in ((["--runs", "1"], "--runs"), (["--workers", "0"], "workers"),
                       (["--scheduler", "10.0.0.5:8786"], "--scheduler")):
        assert main(["study", *argv, "--out", str(tmp_path)]) == 2
        assert word in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing written


def test_sensor_table2_and_one_scenario(tmp_path):
    rc = main(["study", "--runs", "2", "--duration", "2", "--filters", "ekf", "--scenarios",
               "circle", "--sensor", "table2", "--workers", "1", "--out", str(tmp_path)])
    assert rc == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["config"]["sensor"] == "table2" and list(s["scenarios"]) == ["circle"]
    assert (tmp_path / "rmse_circle.png").exists() and not (tmp_path / "rmse_accel.png").exists()


def test_report_shows_ess_when_every_particle_filter_run_failed() -> None:
    """A study of collapsing bootstrap PFs only (no usable row) still reports their ESS."""
    from sinsd.study.report import BASELINE, _interpret

    s = {"filters": {
        BASELINE: {"rmse_final_m": 669.2},
        "pf@100": {"rmse_final_m": None, "ess": {"median": 1.05, "mean": 1.39,
                                                "frac_below_2": 0.85}},
        "pf@10000": {"rmse_final_m": None, "ess": {"median": 7.2, "mean": 25.8,
                                                  "frac_below_2": 0.24}}}}
    text = "\n".join(_interpret("circle", s, StudyConfig()))
    assert "No filter produced a usable run" in text
    assert "pf@100: ESS before resampling, median 1.1" in text
    assert "the particle cloud collapses" in text
    assert "pf@10000: ESS before resampling, median 7.2, mean 25.8; below 2 at 24 %" in text


def test_rmse_60s_is_at_60_s_and_final_at_the_last_epoch(tmp_path):
    """A 90-s study: ``rmse_60s_m`` is the RMSE curve at t = 60 s, ``rmse_final_m`` at 90 s."""
    rc = main(["study", "--runs", "2", "--duration", "90", "--filters", "ekf", "--scenarios",
               "accel", "--workers", "1", "--seed", "5", "--out", str(tmp_path)])
    assert rc == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    with open(tmp_path / "rmse.csv") as fh:
        curve = {(r["filter"], float(r["t_s"])): float(r["rmse_m"]) for r in csv.DictReader(fh)}
    for label, row in s["scenarios"]["accel"]["filters"].items():
        assert row["t_final_s"] == 90.0, label
        assert row["rmse_60s_m"] == pytest.approx(curve[(label, 60.0)], rel=1e-5), label
        assert row["rmse_final_m"] == pytest.approx(curve[(label, 90.0)], rel=1e-5), label
        assert row["rmse_60s_m"] != row["rmse_final_m"], label


def test_default_config_is_package_data():
    """The default study config ships inside the package: its path lies under the ``sinsd``
    package directory and matches pyproject's package-data, so a wheel carries it."""
    pkg = Path(sinsd.__file__).resolve().parent
    rel = DEFAULT_CONFIG_PATH.resolve().relative_to(pkg)  # raises when outside the package
    root = pkg.parent
    meta = tomllib.loads((root / "pyproject.toml").read_text())
    globs = meta["tool"]["setuptools"]["package-data"]["sinsd"]
    assert any(rel.match(g) for g in globs), (rel, globs)


def test_installed_layout_finds_the_default_config(tmp_path):
    """A copy of the package holding only what a wheel holds (modules and package-data)
    loads the default config from itself, without the repository around it."""
    pkg = Path(sinsd.__file__).resolve().parent
    root = pkg.parent
    meta = tomllib.loads((root / "pyproject.toml").read_text())
    data = meta["tool"]["setuptools"]["package-data"]
    site = tmp_path / "site"
    for name in ("sinsd", "drivers"):
        src = root / name
        for f in src.rglob("*"):
            rel = f.relative_to(src)
            if f.is_file() and "__pycache__" not in rel.parts and (
                    f.suffix == ".py" or any(rel.match(g) for g in data.get(name, ()))):
                (site / name / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(f, site / name / rel)
    code = ("import sinsd.study.config as c; p = c.DEFAULT_CONFIG_PATH; "
            "print(p.resolve()); assert c.load_config() == c.StudyConfig()")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, env={"PYTHONPATH": str(site), "PATH": ""}, check=False)
    assert out.returncode == 0, out.stderr
    assert Path(out.stdout.strip()).is_relative_to(site.resolve())
