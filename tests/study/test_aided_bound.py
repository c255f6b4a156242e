"""The aided Cramér–Rao bound (sinsd.study.bounds.aided_crb) and the GNSS cases' plumbing:
the recursion without fixes is the unaided nav bound, more fixes never raise it, its linear
estimator is exact on a noise-free run, and the cases' results do not depend on how runs
are chunked over workers."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sinsd.models.nav import NavModel
from sinsd.study import bounds
from sinsd.study.aided import (
    AidedTask,
    case_seeds,
    fix_noise,
    make_aided_run,
    run_aided_task,
)
from sinsd.study.aided_report import align_time
from sinsd.study.config import GnssCaseConfig, StudyConfig, load_config
from sinsd.study.runner import FilterSpec

T_S = 5.0


@pytest.fixture(scope="module")
def setup():
    config = dataclasses.replace(StudyConfig(), models=("nav",))
    model = NavModel(config.nav_params())
    gc = GnssCaseConfig(cases=("aided",), aided_s=T_S)
    ss = case_seeds(config.seed, "aided", "copter", 1)[0]
    ar = make_aided_run(model, "aided", "copter", ss, gc, rate_hz=config.nav_rate_hz,
                        kind=config.nav_sample_kind, ic=config.ic,
                        origin=(config.lat_deg, config.lon_deg, config.h_m))
    return config, model, gc, ar


def test_without_fixes_the_aided_bound_is_the_nav_bound(setup):
    _, model, gc, ar = setup
    c3, _, _ = bounds.aided_crb(model, [ar.nav], np.zeros(0), gc.R())
    ref, _ = bounds.nav_crb(model, [ar.nav], check=False)
    np.testing.assert_allclose(c3, ref, rtol=1e-9)


def test_more_fixes_never_raise_the_bound_and_beat_one_fix(setup):
    _, model, gc, ar = setup
    t5, _ = fix_noise(ar, model, 0.0)
    _, h5, _ = bounds.aided_crb(model, [ar.nav], t5, gc.R())
    _, h1, _ = bounds.aided_crb(model, [ar.nav], t5[::5], gc.R())
    assert np.all(h5 <= h1 * (1 + 1e-12))
    # Five fixes a second average the 1.5-m position noise: below one fix's √2·1.5 m.
    assert h5[-1] < 0.5 * math.sqrt(2) * gc.pos_sd_m and h5[-1] < h1[-1]


def test_linearised_estimator_with_no_noise_stays_on_the_truth(setup):
    """Started at the truth, with zero fix noise and the truth's own increments as the step
    (d = 0 up to the increments' noise), the error stays at the IMU noise level."""
    _, model, gc, ar = setup
    run = dataclasses.replace(ar.nav, x0=ar.nav.x_true[0].copy())
    t5, n = fix_noise(ar, model, 0.0)
    _, _, info = bounds.aided_crb(model, [run], t5, gc.R())
    e = bounds.aided_linearised_errors(model, run, np.zeros_like(n), t5, info["steps"])
    assert np.all(np.isfinite(e)) and np.abs(e).max() < 0.05


def test_runs_do_not_depend_on_the_chunking(setup):
    config, _, _, _ = setup
    gc = GnssCaseConfig(cases=("aided",), aided_s=3.0)
    kw = dict(case="aided", traj="copter", specs=(FilterSpec("ekf", "ekf"),), runs=2,
              seed=7, gc=gc, nav_params=config.nav_params(), rate_hz=config.nav_rate_hz,
              kind=config.nav_sample_kind, ic=config.ic,
              origin=(config.lat_deg, config.lon_deg, config.h_m))
    both = run_aided_task(AidedTask(run_indices=(0, 1), **kw))[2]
    one = run_aided_task(AidedTask(run_indices=(1,), **kw))[2]
    np.testing.assert_array_equal(both["ekf"][1].pos_err, one["ekf"][0].pos_err)
    np.testing.assert_array_equal(both["linearised"][1].pos_err,
                                  one["linearised"][0].pos_err)
    # The summary of those runs: the keys the docs list and a table row per filter.
    from sinsd.models.nav import NavModel
    from sinsd.study.aided import CaseResult, case_bound, task_run
    from sinsd.study.aided_report import markdown_gnss, summarize_case

    task = AidedTask(run_indices=(0, 1), **kw)
    model = NavModel(config.nav_params())
    ar = task_run(task, model, 0)
    c3, ch, info = case_bound(model, ar, gc)
    res = CaseResult("aided", "copter", ar.nav.t, c3, ch, info["final_cov"], both)
    cfg = dataclasses.replace(config, gnss=gc)
    js, _ = summarize_case(res, cfg, model)
    row = js["rows"]["ekf"]
    for key in ("hrmse_final_m", "crb_ratio_second_half", "vs_linearised_second_half",
                "anees_final", "anees_band", "sensor_rmse_over_prior", "nees_blocks_final"):
        assert key in row, key
    assert 0.8 < row["vs_linearised_second_half"] < 1.25
    md = "\n".join(markdown_gnss({"aided": {"copter": js}}, cfg))
    assert "| copter | ekf |" in md and "| copter | CRB |" in md


def test_align_time_is_when_the_error_stays_below_the_tolerance():
    t = np.arange(6.0)
    r = type("R", (), {})()
    r.yaw_err = np.radians([90.0, 3.0, 7.0, 2.0, 1.0, 0.5])
    assert align_time(r, t, math.radians(5.0)) == 3.0
    r.yaw_err = np.radians([1.0, 1.0, 1.0, 1.0, 1.0, 9.0])
    assert math.isnan(align_time(r, t, math.radians(5.0)))


def test_gnss_config_keys_are_checked(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('[gnss]\ncases = ["aided", "fly"]\n')
    with pytest.raises(ValueError, match=r"gnss\.cases"):
        load_config(p)
    p.write_text('[gnss]\nrate = 5\n')
    with pytest.raises(ValueError, match=r"\[gnss\]: rate"):
        load_config(p)
    p.write_text('[gnss]\nmodels = ["nav", "kalman"]\n')
    with pytest.raises(ValueError, match=r"gnss\.models: .*allowed values: paper, nav"):
        load_config(p)
    p.write_text('[gnss]\npaper_max_span_s = 0\n')
    with pytest.raises(ValueError, match=r"gnss\.paper_max_span_s must be .* > 0"):
        load_config(p)
    p.write_text('[gnss]\nmodels = ["paper"]\npaper_q_accel = 0.5\npaper_max_span_s = 0.2\n')
    c = load_config(p)
    assert c.gnss.models == ("paper",) and c.gnss.paper_q_accel == 0.5
    assert c.gnss.paper_max_span_s == 0.2


def test_gnss_cases_run_on_the_engine_and_do_not_depend_on_the_workers():
    """The GNSS cases go through the study's Dask engine; one worker and two (and a chunk
    per run) give the same errors bit for bit."""
    import dataclasses

    from sinsd.study import aided
    from sinsd.study.config import GnssCaseConfig, StudyConfig
    from sinsd.study.runner import FilterSpec

    config = dataclasses.replace(
        StudyConfig(), runs=3, models=("nav",), scenarios=(),
        gnss=GnssCaseConfig(cases=("aided",), trajectories=("copter",), aided_s=2.0))
    spec = [FilterSpec("ekf", "ekf")]
    one = aided.run_gnss(config, spec, workers=1)
    two = aided.run_gnss(config, spec, workers=2)
    a, b = one[("aided", "copter")], two[("aided", "copter")]
    assert [r.run for r in a.rows["ekf"]] == [0, 1, 2]
    for ra, rb in zip(a.rows["ekf"], b.rows["ekf"], strict=True):
        assert np.array_equal(ra.pos_err, rb.pos_err)
        assert np.array_equal(ra.nees, rb.nees)
    assert np.array_equal(a.crb_h, b.crb_h)
