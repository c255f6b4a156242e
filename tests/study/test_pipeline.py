"""End-to-end `sinsd study` on a small problem: files, JSON contract, workers invariance and
seed reproducibility."""

from __future__ import annotations

import csv
import dataclasses
import json
import math

import pytest

from sinsd.cli import main
from sinsd.study.config import StudyConfig
from sinsd.study.pipeline import output_files, run_pipeline

SMALL = dict(scenarios=("accel", "circle"), filters=("ekf", "ukf", "ckf", "sckf"), runs=4,
             duration_s=6.0)
ROW_FIELDS = {"rmse_60s_m", "ci95_m", "anees", "anees_band", "step_ms_median", "failures"}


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
        assert 0 < scen["observability_rank"] < 28  # SPEC §2: not observable
        assert set(scen["filters"]) == {"ekf", "ukf", "ckf", "sckf", "baseline"}
        for label, row in scen["filters"].items():
            assert ROW_FIELDS <= set(row), label
            assert row["failures"] == 0
            lo, hi = row["ci95_m"]
            assert lo <= row["rmse_60s_m"] <= hi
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
        s["scenarios"]["accel"]["filters"]["ckf"]["rmse_60s_m"], rel=1e-5)


def test_workers_invariance_and_seed_reproducibility(cli_study, small_config, tmp_path):
    ref = json.loads((cli_study / "summary.json").read_text())
    one = run_pipeline(small_config, tmp_path / "w1", workers=1)
    assert _numbers(one) == _numbers(ref)  # bit-identical: 1 worker vs 2 workers
    other = run_pipeline(dataclasses.replace(small_config, seed=8), tmp_path / "s8",
                         workers=2)
    a = ref["scenarios"]["accel"]["filters"]["ckf"]["rmse_60s_m"]
    assert other["scenarios"]["accel"]["filters"]["ckf"]["rmse_60s_m"] != a


def test_unknown_filter_named_by_user_is_an_error(tmp_path, capsys):
    rc = main(["study", "--runs", "2", "--duration", "2", "--filters", "ekf,nosuch",
               "--out", str(tmp_path)])
    assert rc == 2
    assert "nosuch" in capsys.readouterr().err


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
        BASELINE: {"rmse_60s_m": 669.2},
        "pf@100": {"rmse_60s_m": None, "ess": {"median": 1.05, "mean": 1.39,
                                                "frac_below_2": 0.85}},
        "pf@10000": {"rmse_60s_m": None, "ess": {"median": 7.2, "mean": 25.8,
                                                  "frac_below_2": 0.24}}}}
    text = "\n".join(_interpret("circle", s, StudyConfig()))
    assert "No filter produced a usable run" in text
    assert "pf@100: ESS before resampling, median 1.1" in text
    assert "the particle cloud collapses" in text
    assert "pf@10000: ESS before resampling, median 7.2, mean 25.8; below 2 at 24 %" in text
