"""The GNSS cases' paper-model rows: the errors on the components the two models share,
a paper filter aided on the nav run's samples, the paper row after the yaw bank's alignment,
and the ``gnss.models`` key."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sinsd import quat
from sinsd.filters import make_filter
from sinsd.models.nav import NavModel
from sinsd.models.paper_span import SpanSinsModel
from sinsd.study.aided import (
    OBS_FLOOR,
    AidedTask,
    case_seeds,
    filter_rng,
    fly_paper,
    gnss_tasks,
    make_aided_run,
    paper_errors,
    paper_model,
    run_aided_task,
)
from sinsd.study.config import GnssCaseConfig, StudyConfig
from sinsd.study.runner import FilterSpec


def _config(**gnss) -> StudyConfig:
    return dataclasses.replace(StudyConfig(), models=("nav",),
                               gnss=GnssCaseConfig(**gnss))


def _run(config: StudyConfig, case: str, traj: str = "copter", j: int = 0):
    model = NavModel(config.nav_params())
    ss = case_seeds(config.seed, case, traj, j + 1)[j]
    return model, make_aided_run(model, case, traj, ss, config.gnss,
                                 rate_hz=config.nav_rate_hz, kind=config.nav_sample_kind,
                                 ic=config.ic,
                                 origin=(config.lat_deg, config.lon_deg, config.h_m))


def test_paper_errors_are_the_shared_components():
    rng = np.random.default_rng(2)
    xt = np.zeros(22)
    xt[0:6] = rng.normal(size=6)
    xt[6:10] = quat.from_euler(0.1, -0.2, 1.0)
    xt[10:22] = rng.normal(scale=1e-3, size=12)
    x = np.zeros(28)
    x[0:10] = xt[0:10]
    x[10:16] = rng.normal(size=6)  # specific force and rate: not scored
    x[16:28] = xt[10:22]
    P = np.diag(np.arange(1.0, 29.0))
    e, Pe = paper_errors(x, P, xt)
    assert e.shape == (21,) and np.allclose(e, 0.0, atol=1e-15)
    assert Pe.shape == (21, 21)
    np.testing.assert_allclose(np.diagonal(Pe)[:6], np.arange(1.0, 7.0))
    np.testing.assert_allclose(np.diagonal(Pe)[9:], np.arange(17.0, 29.0))
    x[16] += 0.01
    x[0] += 1.0
    e, _ = paper_errors(x, P, xt)
    assert e[0] == pytest.approx(1.0) and e[9] == pytest.approx(0.01)


def test_a_paper_filter_is_aided_on_the_nav_run():
    config = _config(cases=("aided",), aided_s=20.0)
    model, ar = _run(config, "aided")
    pm = paper_model(config, config.gnss)
    assert (pm.params.q_accel, pm.params.q_gyro) == (1.0, 0.1)
    r = fly_paper(make_filter("ekf", pm), ar, 0, config.gnss, None, nav=model,
                  ic=config.ic, obs_floor=OBS_FLOOR)
    assert r.failure is None and r.fused > 50
    h = np.hypot(r.pos_err[:, 0], r.pos_err[:, 1])
    assert h[0] > 1.0 and np.all(h[5:] < 1.0)  # the prior's 3-m error is gone
    assert np.all(np.isfinite(r.nees)) and np.mean(r.nees[5:]) < 3 * 21


def test_the_paper_row_starts_after_the_yaw_bank_decides():
    config = _config(cases=("align",), align_s=15.0)
    model, ar = _run(config, "align")
    pm = paper_model(config, config.gnss)
    r = fly_paper(make_filter("ekf", pm), ar, 0, config.gnss, None, nav=model,
                  ic=config.ic, obs_floor=OBS_FLOOR, bank=True)
    assert r.failure is None and r.decided_at_s is not None
    assert abs(math.degrees(r.yaw_err[-1])) < 5.0
    assert np.hypot(*r.pos_err[-1, :2]) < 2.0


def test_tasks_carry_the_paper_rows_when_configured():
    config = _config(cases=("aided",), aided_s=2.0, trajectories=("copter",))
    config = dataclasses.replace(config, runs=2)
    tasks = gnss_tasks(config, [FilterSpec("ekf", "ekf")])
    assert all(t.paper is not None and t.nav_rows for t in tasks)
    assert [t.run_indices for t in tasks] == [(0,), (1,)]  # two runs: one per chunk
    _, _, rows, cpu = run_aided_task(tasks[0])
    assert set(rows) == {"ekf", "ekf/paper", "linearised"} and set(cpu) >= {"ekf/paper"}
    # The task's paper row is the span-mean model the library call builds, bit for bit.
    model, ar = _run(config, "aided")
    pm = paper_model(config, config.gnss)
    assert isinstance(pm, SpanSinsModel) and pm.max_span_s == config.gnss.paper_max_span_s
    r = fly_paper(make_filter("ekf", pm), ar, 0, config.gnss,
                  filter_rng(config.seed, "aided", "copter", 0, "ekf/paper"), nav=model,
                  ic=config.ic, obs_floor=OBS_FLOOR)
    np.testing.assert_array_equal(rows["ekf/paper"][0].pos_err, r.pos_err)
    only = dataclasses.replace(config, gnss=dataclasses.replace(config.gnss,
                                                                models=("nav",)))
    assert all(t.paper is None for t in gnss_tasks(only, [FilterSpec("ekf", "ekf")]))
    assert isinstance(tasks[0], AidedTask)
