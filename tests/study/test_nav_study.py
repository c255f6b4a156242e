"""The study's nav model: its runs (IMU samples from the truth), configuration, the bound,
the particle filters' refusal and a small end-to-end study with paper and nav rows."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from sinsd.models.nav import NavModel
from sinsd.sim.navrun import clean_epochs, ideal_samples, make_nav_run, noise_sd
from sinsd.study import bounds
from sinsd.study.config import StudyConfig, load_config
from sinsd.study.pipeline import output_files, run_pipeline
from sinsd.study.runner import (
    FilterSpec,
    make_nav_runs,
    nav_input_refusal,
    run_seeds,
)


@pytest.fixture(scope="module")
def nav() -> NavModel:
    return NavModel(StudyConfig().nav_params())


def test_config_models_default_and_errors(tmp_path):
    assert StudyConfig().models == ("paper",)
    assert load_config().models == ("paper",)
    with pytest.raises(ValueError, match=r"study\.models.*paper, nav"):
        dataclasses.replace(StudyConfig(), models=("paper", "navv"))
    with pytest.raises(ValueError, match=r"nav\.sample_kind.*point, mean"):
        dataclasses.replace(StudyConfig(), nav_sample_kind="avg")
    p = tmp_path / "s.toml"
    p.write_text('[study]\nmodels = ["nav"]\n[nav]\nsample_rate_hz = 400.0\n'
                 'sample_kind = "point"\n')
    c = load_config(p)
    assert (c.models, c.nav_rate_hz, c.nav_sample_kind) == (("nav",), 400.0, "point")
    p.write_text('[nav]\nrate = 4\n')
    with pytest.raises(ValueError, match=r"\[nav\]: rate"):
        load_config(p)


def test_run_noise_is_density_consistent_and_errors_held(nav):
    """Residuals of the readings about (1 + s)·truth + b have the SD of the table's density
    at the run's rate, and the errors are those of the run's truth, held per epoch."""
    s = nav.params.sensor
    for rate in (100.0, 400.0):
        run = make_nav_run(nav, "car", np.random.default_rng(3), duration_s=20.0,
                           rate_hz=rate, kind="mean")
        clean = clean_epochs(nav, run)
        rg = np.concatenate([u.gyro - c.gyro for u, c in zip(run.epochs, clean, strict=True)])
        ra = np.concatenate([u.accel - c.accel
                             for u, c in zip(run.epochs, clean, strict=True)])
        n = rg.size
        for res, sd in ((rg, s.gyro_noise_sd), (ra, s.accel_noise_sd)):
            expect = noise_sd(sd, rate)
            assert expect == pytest.approx(sd * math.sqrt(rate / 819.2))
            # SD of a sample SD ≈ σ/√(2n): 5 of those.
            assert abs(res.std() / expect - 1.0) < 5.0 / math.sqrt(2 * n)
        # Epoch i's readings carry the errors of the truth at the epoch start.
        t, w, f = ideal_samples("car", rate, "mean", 20.0, nav.params.lat0_rad,
                                nav.params.h0_m)
        e = run.x_true[3, 10:]
        u = clean[3]
        i = np.searchsorted(t, u.t)
        np.testing.assert_allclose(u.gyro, (1 + e[3:6]) * w[i] + e[9:12], rtol=0, atol=1e-15)
        np.testing.assert_allclose(u.accel, (1 + e[0:3]) * f[i] + e[6:9], rtol=0, atol=1e-14)
        assert len(run.epochs) == 20 and run.t[-1] == pytest.approx(20.0)


def test_mean_samples_average_the_vibration(nav):
    """Copter vibration at 120 Hz: a mean sample is the interval average (its integral is
    the truth's), a point sample at 100 Hz aliases it."""
    lat, h = nav.params.lat0_rad, nav.params.h0_m
    _, _, fm = ideal_samples("copter", 100.0, "mean", 8.0, lat, h)
    _, _, fp = ideal_samples("copter", 100.0, "point", 8.0, lat, h)
    _, _, ff = ideal_samples("copter", 6000.0, "point", 8.0, lat, h)
    # Δv of each 10-ms interval (body frame, ignoring the rotation within it).
    # Trapezoid over 60 points per interval (2 % of a vibration period each).
    fine = 0.5 * (ff[:-1] + ff[1:]).reshape(-1, 60, 3).mean(axis=1)
    err_mean = np.abs(fm[1:] - fine).max()
    err_point = np.abs(fp[1:] - fine).max()
    assert err_mean < 2e-3 < 0.05 < err_point


def test_runs_are_deterministic_and_share_the_paper_sensor_errors(nav):
    from sinsd.models.paper import SinsModel
    from sinsd.study.runner import make_runs

    config = dataclasses.replace(StudyConfig(), runs=2, duration_s=5.0, seed=5,
                                 models=("paper", "nav"))
    a = make_nav_runs(config, nav, "car")
    b = make_nav_runs(config, nav, "car")
    np.testing.assert_array_equal(a[1].epochs[2].gyro, b[1].epochs[2].gyro)
    np.testing.assert_array_equal(a[1].x0, b[1].x0)
    assert not np.array_equal(a[0].x_true[:, 10:], a[1].x_true[:, 10:])
    paper = make_runs(config, SinsModel(config.model_params()), "car")
    np.testing.assert_array_equal(paper[1].x_true[:, 16:], a[1].x_true[:, 10:])
    assert len(run_seeds(config, "car")) == 2


def test_nav_crb_matches_per_run_linearisation(nav):
    config = dataclasses.replace(StudyConfig(), runs=3, duration_s=10.0, seed=2)
    runs = make_nav_runs(config, nav, "copter")
    crb, info = bounds.nav_crb(nav, runs)
    assert crb.shape == (11,) and np.all(np.diff(crb) > 0)
    # At t = 0 the bound is the prior's √trace of the position block.
    assert crb[0] == pytest.approx(math.sqrt(sum(v**2 for v in config.ic.pos_sd_m)))
    assert info["per_run_max_rel_diff"] < 1e-3


def test_every_filter_runs_the_nav_input(nav):
    for name in ("ekf", "ukf", "ckf", "sckf", "pf", "mpf"):
        spec = FilterSpec(f"{name}@100", name, 100) if name in ("pf", "mpf") else \
            FilterSpec(name, name)
        assert nav_input_refusal(spec, nav) is None, name


@pytest.mark.slow
def test_study_with_paper_and_nav_rows(tmp_path):
    config = dataclasses.replace(StudyConfig(), runs=3, duration_s=4.0, seed=3,
                                 scenarios=("car",), filters=("ekf", "pf"),
                                 particles={"pf": (20,)}, models=("paper", "nav"))
    s = run_pipeline(config, tmp_path, workers=1, progress=False)
    for name in output_files(("car",), ("paper", "nav")):
        assert (tmp_path / name).stat().st_size > 0, name
    sc = s["scenarios"]["car"]
    assert list(sc["filters"]) == ["ekf", "pf@20", "baseline", "ekf/nav", "pf@20/nav"]
    assert not sc["nav"]["skipped_rows"]
    assert sc["filters"]["pf@20/nav"]["model"] == "nav"  # 20 particles in 21 dims may fail
    for label in ("ekf/nav",):
        row = sc["filters"][label]
        assert row["model"] == "nav" and row["nees_dof"] == 21 and row["failures"] == 0
        assert row["vs_baseline"] is None
        assert row["crb_ratio"] == pytest.approx(row["rmse_final_m"] / sc["nav"]["crb_60s_m"])
    assert sc["filters"]["ekf"]["nees_dof"] == 27
    md = (tmp_path / "summary.md").read_text()
    assert "| ekf/nav |" in md and "| pf@20/nav |" in md and "| CRB/nav |" in md
    rows = (tmp_path / "rmse.csv").read_text().splitlines()
    assert sum(",car,ekf/nav," in r for r in rows) == 5
    json.dumps(s, allow_nan=False)
