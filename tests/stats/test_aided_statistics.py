"""GNSS-aided nav model, and the paper model's Gaussian filters on the same runs (Table 1,
`copter`, fixes at 5 Hz with 1.5 m / 0.1 m/s noise fused by the runtime's GnssFusion): the
filters' horizontal RMSE against the aided Cramér–Rao bound, their ANEES, and the outage drift
against dead reckoning.

The RMSE-to-bound ratio is measured against the bound's own linear estimator on the same runs
(:func:`sinsd.study.bounds.aided_linearised_errors`: the Kalman filter with the bound's gains,
linearised at the truth, fed each run's IMU and fix noise). Its mean square is the bound's to
first order, and its errors follow the filters' run by run (per-run ratios within 0.5 % for
the EKF): the paired ratio √(Σ|e_f|² / Σ|e_lin|²) carries the filter's excess over the bound
without the Monte Carlo error of the runs, which for M runs × 2 axes × ~2 independent windows
of the averaging interval is ≈ 1/√(2·4M) ≈ 10 % for M = 6 — as large as the tolerance
itself; the paired ratio's own scatter is that of the per-run ratios (0.3 % for the Gaussian
filters, 1–2 % for mpf@100), so the 10 % tolerance is several of its SDs wide. The linear
estimator is checked against the bound within 3 standard errors estimated from the per-run
mean squares (a 0.3 % false-alarm rate for a normal mean, whatever the correlation in time).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest

from sinsd.models.nav import NavModel
from sinsd.study import bounds
from sinsd.study.aided import (
    OBS_FLOOR,
    AidedRun,
    case_seeds,
    filter_rng,
    fix_noise,
    fly,
    fly_paper,
    make_aided_run,
    paper_label,
    paper_model,
)
from sinsd.study.config import GnssCaseConfig, StudyConfig
from sinsd.study.runner import FilterSpec, build_filter

pytestmark = pytest.mark.slow

DOF = 21
M = 6  # runs
T_S = 8.0  # s of aided flight
T_AVG_S = 3.0  # the averaging interval starts here (the prior's 3-m error is gone by then)
ROWS = (FilterSpec("ekf", "ekf"), FilterSpec("ukf", "ukf"), FilterSpec("ckf", "ckf"),
        FilterSpec("sckf", "sckf"), FilterSpec("mpf@100", "mpf", 100))
# The paper model's Gaussian rows on the same runs (its mpf@100 is not consistent with fixes:
# ANEES 68 on these runs, the s_a particles collapse; docs/study.md).
PAPER_ROWS = ROWS[:4]
LABELS = [s.label for s in ROWS] + [paper_label(s.label) for s in PAPER_ROWS]
SEED = 20260117


def _config() -> tuple[StudyConfig, GnssCaseConfig, NavModel]:
    config = dataclasses.replace(StudyConfig(), seed=SEED, models=("nav",))
    gc = GnssCaseConfig(cases=("aided",), aided_s=T_S)
    return config, gc, NavModel(config.nav_params())


@pytest.fixture(scope="module")
def aided():
    """Runs, bound, linearised errors and each row's results (computed once; a module
    fixture, so every test using it runs in the same worker process)."""
    config, gc, model = _config()
    origin = (config.lat_deg, config.lon_deg, config.h_m)
    runs = [make_aided_run(model, "aided", "copter", ss, gc, rate_hz=config.nav_rate_hz,
                           kind=config.nav_sample_kind, ic=config.ic, origin=origin)
            for ss in case_seeds(SEED, "aided", "copter", M)]
    t_fix, _ = fix_noise(runs[0], model, gc.delay_s)
    _, crb_h, info = bounds.aided_crb(model, [r.nav for r in runs], t_fix, gc.R())
    lin = np.stack([bounds.aided_linearised_errors(model, r.nav, fix_noise(r, model, 0.0)[1],
                                                   t_fix, info["steps"]) for r in runs])
    res = {}
    for spec in ROWS:
        f = build_filter(spec, model)
        res[spec.label] = [fly(f, r, j, gc, filter_rng(SEED, "aided", "copter", j, spec.label))
                           for j, r in enumerate(runs)]
    pm = paper_model(config, gc)
    for spec in PAPER_ROWS:
        f, label = build_filter(spec, pm), paper_label(spec.label)
        res[label] = [fly_paper(f, r, j, gc, filter_rng(SEED, "aided", "copter", j, label),
                                nav=model, ic=config.ic, obs_floor=OBS_FLOOR)
                      for j, r in enumerate(runs)]
    return runs[0].nav.t, crb_h, lin, res


def _h2(e: np.ndarray) -> np.ndarray:
    return np.sum(e[..., :2] ** 2, axis=-1)


def test_linearised_estimator_meets_the_bound(aided):
    """The bound's linear estimator has the bound's mean square (the pairing's premise)."""
    t, crb_h, lin, _ = aided
    k = t >= T_AVG_S
    per_run = _h2(lin)[:, k].mean(axis=1)  # (M,)
    ms, se = per_run.mean(), per_run.std(ddof=1) / math.sqrt(M)
    target = float(np.mean(crb_h[k] ** 2))
    assert abs(ms - target) < 3 * se, (ms, se, target)


@pytest.mark.parametrize("label", LABELS)
def test_horizontal_rmse_within_10_percent_of_the_aided_bound(aided, label):
    t, _, lin, res = aided
    rs = res[label]
    assert all(r.failure is None for r in rs)
    k = t >= T_AVG_S
    e = np.stack([r.pos_err for r in rs])
    ratio = math.sqrt(_h2(e)[:, k].sum() / _h2(lin)[:, k].sum())
    assert 0.9 <= ratio <= 1.1, ratio


@pytest.mark.parametrize("label", LABELS)
def test_anees_within_half_and_twice_the_dimension(aided, label):
    """ANEES over the runs and the averaging interval's epochs, and at the last epoch."""
    t, _, _, res = aided
    nees = np.stack([r.nees for r in res[label]])
    k = t >= T_AVG_S
    assert 0.5 * DOF <= float(nees[:, k].mean()) <= 2.0 * DOF
    assert 0.5 * DOF <= float(nees[:, -1].mean()) <= 2.0 * DOF


def test_mpf_weights_do_not_collapse(aided):
    _, _, _, res = aided
    ess = np.concatenate([r.ess for r in res["mpf@100"]])
    assert np.median(ess) > 30 and np.quantile(ess, 0.05) > 5


# ------------------------------------------------------------------ outage
OUT_AIDED_S, OUT_S, M_OUT = 60.0, 60.0, 3


@functools.cache
def _outage():
    config, _, model = _config()
    gc = GnssCaseConfig(cases=("outage",), outage_start_s=OUT_AIDED_S, outage_s=OUT_S,
                        outage_probe_s=(OUT_S,))
    origin = (config.lat_deg, config.lon_deg, config.h_m)
    runs = [make_aided_run(model, "outage", "copter", ss, gc, rate_hz=config.nav_rate_hz,
                           kind=config.nav_sample_kind, ic=config.ic, origin=origin)
            for ss in case_seeds(SEED, "outage", "copter", M_OUT)]
    f = build_filter(FilterSpec("ekf", "ekf"), model)
    k_out = int(np.argmin(np.abs(runs[0].nav.t - (OUT_AIDED_S + OUT_S))))
    k_un = int(np.argmin(np.abs(runs[0].nav.t - OUT_S)))
    aided, unaided = [], []
    for j, r in enumerate(runs):
        aided.append(fly(f, r, j, gc, None).pos_err[k_out])
        un = AidedRun(r.case, r.nav, (), r.origin)  # the same run without a fix
        unaided.append(fly(f, dataclasses.replace(un), j, gc, None).pos_err[k_un])
    return np.array(aided), np.array(unaided)


def test_outage_drift_is_a_tenth_of_dead_reckoning():
    """After OUT_AIDED_S of aiding, OUT_S into the outage the median horizontal error is below
    a tenth of the unaided error OUT_S after the start on the same runs (the aiding has
    levelled the attitude and learnt the gyro bias, which keeps the drift small).

    The expected ratio is the bounds' (aided CRB at the outage's end over the unaided nav
    CRB at OUT_S, RMS sense): 0.058 on `copter` after 60 s of aiding and 0.055 after the
    study's 120 s (car 0.051 / 0.066, circle 0.058 / 0.057) — the gyro-bias residual is at
    its bound within a minute, so 60 s of aiding stands for 120 s here at half the cost. On
    these 3 runs the ratio of medians is 0.063 (per run 0.02–0.08). With 3 runs the margin
    (a factor 1.6 on the expectation) is not wide: the unaided error scales with each run's
    gyro-bias draw, so a median of 3 scatters by tens of per cent."""
    a, u = _outage()
    ha, hu = np.linalg.norm(a[:, :2], axis=1), np.linalg.norm(u[:, :2], axis=1)
    assert np.median(ha) < 0.1 * np.median(hu), (ha, hu)
