"""Statistics of the study in-process: the CRB against the consistent filters, CKF vs SCKF,
the baseline's integrator, the observability rank, and failure accounting."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sinsd.filters import FilterError, make_filter
from sinsd.models.paper import ModelParams, SinsModel
from sinsd.sensors import SensorErrors
from sinsd.sim.scenario import make_run
from sinsd.study import bounds
from sinsd.study.config import StudyConfig
from sinsd.study.runner import FilterSpec, make_runs, nees_batch, resolve_filters, run_filter
from sinsd.study.study import ScenarioResult, run_study
from sinsd.study.summary import _filter_row

M = 40  # runs
T = 30.0  # s

# The study's fixture is the long part: one unit, started early (tests/conftest.py).
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def study():
    """40 runs × 30 s of each consistent filter in both scenarios, with the references
    (filters in a spawned worker process, as the study runs them; one worker, as the
    results are bit-identical for any worker count and the test process already shares the
    host's cores with the other pytest workers)."""
    config = dataclasses.replace(StudyConfig(), runs=M, duration_s=T, seed=11,
                                 filters=("ukf", "ckf", "sckf"))
    model = SinsModel(config.model_params())
    specs = resolve_filters(config.filters, {}, None)
    results = run_study(config, specs, workers=1, progress=False)
    out = {}
    for scen, r in results.items():
        out[scen] = (make_runs(config, model, scen), r.baseline_err, r.crb, r.filters)
    return config, model, out


def _rmse_se(sq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RMSE per epoch and its Monte Carlo standard error (delta method), sq (M, K)."""
    ms = sq.mean(axis=0)
    rmse = np.sqrt(ms)
    se = sq.std(axis=0, ddof=1) / np.sqrt(sq.shape[0]) / (2.0 * np.maximum(rmse, 1e-12))
    return rmse, se


@pytest.mark.parametrize("scen", ["accel", "circle"])
def test_crb_below_rmse_of_consistent_filters(study, scen):
    _, _, out = study
    _, _, crb, res = out[scen]
    for name, rs in res.items():
        assert all(r.failure is None for r in rs), name
        sq = np.stack([np.sum(r.pos_err**2, axis=-1) for r in rs])
        rmse, se = _rmse_se(sq)
        # From 10 s on (the initial-condition epochs are one sample of the prior, so the
        # sample RMSE sits around the bound there); 3 SE of Monte Carlo error.
        k = slice(10, None)
        assert np.all(crb[k] <= rmse[k] + 3.0 * se[k]), (name, (rmse / crb)[k].min())
        # ... and the bound is not vacuous: the filters are within 25 % of it.
        assert np.all(rmse[k] <= 1.25 * crb[k] + 3.0 * se[k]), name


@pytest.mark.parametrize("scen", ["accel", "circle"])
def test_ckf_and_sckf_same_rmse(study, scen):
    _, _, out = study
    res = out[scen][3]
    r = {n: np.sqrt(np.mean([np.sum(x.pos_err[-1] ** 2) for x in res[n]]))
         for n in ("ckf", "sckf")}
    assert abs(r["ckf"] / r["sckf"] - 1.0) < 0.01
    assert abs(r["ckf"] / r["sckf"] - 1.0) < 1e-6  # one filter in exact arithmetic


def test_baseline_integrates_the_truth_exactly_without_errors():
    """No sensor errors, no noise, exact ICs, zero-mean sensor prior: direct integration
    must follow the analytic truth (RK4 check of the shared integrator)."""
    zero = SensorErrors(accel_noise_sd=1e-9, gyro_noise_sd=1e-9, accel_scale_mean=0.0,
                        gyro_scale_mean=0.0, accel_bias_mean=0.0, gyro_bias_mean=0.0,
                        accel_scale_sd=1e-9, gyro_scale_sd=1e-9, accel_bias_sd=1e-9,
                        gyro_bias_sd=1e-9)
    model = SinsModel(ModelParams(sensor=zero))
    rng = np.random.default_rng(0)
    for scen in ("accel", "circle"):
        runs = [make_run(model, scen, rng, duration_s=30.0, sensor_errors=False,
                         noise=False, ic_errors=False) for _ in range(2)]
        err, step = bounds.baseline(model, runs)
        assert np.max(np.abs(err)) < 0.05, scen  # m after 30 s
        assert step.shape == (30,)


def test_observability_rank_below_28_and_tolerance_stated(study):
    _config, model, out = study
    for scen in ("accel", "circle"):
        runs = out[scen][0]
        obs = bounds.observability(model, runs[0], None)
        assert obs["rank"] < 28
        s = np.asarray(obs["singular_values"])
        assert obs["rank"] == int(np.sum(s > obs["tol"]))
        assert obs["null_space_by_block"]["r"] == pytest.approx(3.0, abs=1e-3)
        assert obs["null_space_by_block"]["v"] == pytest.approx(3.0, abs=1e-3)
        loose = bounds.observability(model, runs[0], 1e-6)
        assert loose["rank"] <= obs["rank"]


def test_nees_batch_matches_metrics_nees(study):
    from sinsd.study.metrics import nees

    _config, model, out = study
    run = out["circle"][0][0]
    f = make_filter("ckf", model)
    b = f.initialize(run.x0, run.P0)
    b, _ = f.update(b, run.y[0], run.R)
    for k in range(1, 6):
        b, _ = f.step(b, 1.0, run.y[k], run.R)
    x, P = f.mean_cov(b)
    n, blocks = nees_batch(x[None], P[None], run.x_true[5:6])
    assert n[0] == pytest.approx(nees(x, P, run.x_true[5]), rel=1e-9)
    assert blocks.shape == (1, 9)


class _Faulty:
    """A filter that fails in one of the ways the study must count."""

    def __init__(self, model, mode: str, at: int) -> None:
        self.inner = make_filter("ckf", model)
        self.mode, self.at, self.k = mode, at, 0

    def initialize(self, x0, P0, *, rng=None):
        return self.inner.initialize(x0, P0)

    def update(self, b, y, R, *, rng=None):
        return self.inner.update(b, y, R)

    def step(self, b, dt, y, R, *, rng=None):
        self.k += 1
        if self.k == self.at and self.mode == "raise":
            raise FilterError("covariance beyond repair")
        return self.inner.step(b, dt, y, R)

    def mean_cov(self, b):
        x, P = self.inner.mean_cov(b)
        if self.k >= self.at and self.mode == "nan":
            x = x.copy()
            x[0] = np.nan
        if self.k >= self.at and self.mode == "diverge":
            x = x.copy()
            x[0] += 1e8
        if self.k >= self.at and self.mode == "nonpd":
            P = P.copy()
            P[0, 0] = -1.0
        return x, P


def test_failures_are_counted_and_excluded(study):
    config, model, out = study
    runs = out["accel"][0][:6]
    modes = ["raise", "nan", "diverge", "nonpd", None, None]
    res = []
    for j, (run, mode) in enumerate(zip(runs, modes, strict=True)):
        f = _Faulty(model, mode or "none", 3)
        res.append(run_filter(f, run, j, config, None))
    assert [r.failure for r in res] == ["FilterError", "non-finite", "divergence", "non-PD",
                                        None, None]
    assert res[0].failed_at == 3
    scen = ScenarioResult("accel", runs[0].t, out["accel"][1][:6], np.ones(5),
                          out["accel"][2], {}, {})
    row, _ser = _filter_row(config, scen, "faulty", res)
    assert row["failures"] == 4 and row["runs_used"] == 2
    assert row["failure_reasons"] == {"FilterError": 1, "non-finite": 1, "divergence": 1,
                                      "non-PD": 1}
    ok = np.sqrt(np.mean([np.sum(r.pos_err[-1] ** 2) for r in res[4:]]))
    assert row["rmse_final_m"] == pytest.approx(ok)
    assert row["t_final_s"] == T
    assert row["rmse_60s_m"] is None  # a 30-s run has no epoch at 60 s
    assert FilterSpec("ckf", "ckf").particles is None
