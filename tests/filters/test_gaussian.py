"""The Kalman-family filters on reference problems and on the 28-state model."""

from __future__ import annotations

import numpy as np
import pytest

from sinsd.filters import FILTERS, make_filter
from sinsd.filters.linear import LinearGaussianModel, kalman_step
from sinsd.models.base import Model
from sinsd.models.paper import ModelParams, SinsModel
from sinsd.sensors import SensorErrors
from sinsd.sim.scenario import InitialSigmas, make_run
from sinsd.state import N_ERROR
from sinsd.study.metrics import chi2_band, nees
from tests.filters.conftest import run_filter

KALMAN = ["ekf", "ukf", "ckf", "sckf"]


def test_registry_lists_known_names_on_error():
    with pytest.raises(ValueError, match="expected one of: ekf, ukf, ckf, sckf"):
        make_filter("kf9000", SinsModel())


@pytest.mark.parametrize("name", KALMAN)
def test_linear_gaussian_equals_plain_kalman(name):
    rng = np.random.default_rng(1)
    n, m = 6, 3
    F = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    H = rng.normal(size=(m, n))
    G = 0.3 * rng.normal(size=(n, n))
    R = np.diag(rng.uniform(0.1, 1.0, m))
    model = LinearGaussianModel(F, H, G)
    assert isinstance(model, Model) and (model.dim, model.n_obs) == (n, m)
    x_ref, P_ref = rng.normal(size=n), np.eye(n)
    f = FILTERS[name](model)
    b = f.initialize(x_ref, P_ref)
    for _ in range(50):
        y = rng.normal(size=m)
        x_ref, P_ref = kalman_step(x_ref, P_ref, F, G @ G.T, H, R, y)
        b, _ = f.step(b, 1.0, y, R)
        x, P = f.mean_cov(b)
        np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-10 * np.abs(x_ref).max())
        np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-10 * np.abs(P_ref).max())


@pytest.mark.parametrize("scenario", ["accel", "circle"])
def test_ckf_and_sckf_agree_on_28_state_model(scenario):
    m = SinsModel()
    run = make_run(m, scenario, np.random.default_rng(5))
    xc, Pc, _ = run_filter("ckf", m, run)
    xs, Ps, _ = run_filter("sckf", m, run)
    assert run.t.size == 61
    for k in range(run.t.size):
        np.testing.assert_allclose(xs[k], xc[k], rtol=1e-8, atol=1e-8 * np.abs(xc[k]).max())
        # covariance to 1e-7, relative to each entry's scale sqrt(P_ii P_jj)
        scale = np.sqrt(np.outer(np.diag(Pc[k]), np.diag(Pc[k])))
        assert np.max(np.abs(Ps[k] - Pc[k]) / scale) < 1e-7


def _ideal_model() -> SinsModel:
    zero = SensorErrors(accel_scale_mean=0, gyro_scale_mean=0, accel_bias_mean=0,
                        gyro_bias_mean=0, accel_scale_sd=1e-9, gyro_scale_sd=1e-9,
                        accel_bias_sd=1e-9, gyro_bias_sd=1e-9, accel_noise_sd=1e-7,
                        gyro_noise_sd=1e-8)
    return SinsModel(ModelParams(sensor=zero, q_accel=1e-14, q_gyro=1e-16))


@pytest.mark.parametrize("scenario", ["accel", "circle"])
@pytest.mark.parametrize("name", KALMAN)
def test_ideal_sensor_exact_start_stays_within_a_millimetre(name, scenario):
    """Zero sensor errors, zero noise, exact initial state (and a model that knows it):
    after 60 s the position error is < 1 mm — nothing in the filter adds error."""
    m = _ideal_model()
    ic = InitialSigmas(pos_sd_m=(1e-6,) * 3, vel_sd_mps=1e-6, att_sd_deg=1e-6,
                       accel_sd_mps2=1e-3, rate_sd_radps=1e-4)
    run = make_run(m, scenario, np.random.default_rng(0), sensor_errors=False, noise=False,
                   ic_errors=False, ic=ic)
    x, _, _ = run_filter(name, m, run)
    assert np.linalg.norm(x[-1, :3] - run.x_true[-1, :3]) < 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("name", KALMAN)
def test_long_circle_keeps_unit_quaternion_and_pd_covariance(name):
    """3600 epochs of the circle with Table-1 errors: |‖Q‖ − 1| < 1e-9 and P symmetric PD
    at every step, without a single repair being needed."""
    m = SinsModel()
    run = make_run(m, "circle", np.random.default_rng(9), duration_s=3600.0)
    f = FILTERS[name](m)
    b = f.initialize(run.x0, run.P0)
    b, d = f.update(b, run.y[0], run.R)
    repairs = 0
    for k in range(1, run.t.size):
        b, d = f.step(b, 1.0, run.y[k], run.R)
        repairs += sum(d.repairs.values())
        x, P = f.mean_cov(b)
        assert abs(np.linalg.norm(x[6:10]) - 1.0) < 1e-9
        assert d.min_factor_diag > 0
        if k % 600 == 0 or k == run.t.size - 1:
            assert np.array_equal(P, P.T) or np.abs(P - P.T).max() <= 1e-12 * np.abs(P).max()
            dg = np.sqrt(np.diag(P))
            assert np.linalg.eigvalsh(P / np.outer(dg, dg)).min() > 0
    assert np.all(np.isfinite(x))
    assert repairs == 0


RUNS = 50
SIGMA_POINT = ["ukf", "ckf", "sckf"]
# Band for the sigma-point filters where a one-sided error is expected (see the test):
# ANEES within [0.5, 2] × the error dimension.
LOOSE_BAND = (0.5 * N_ERROR, 2.0 * N_ERROR)
# The EKF is known to be inconsistent on this model (it drops the second-order term of the
# tilt's effect on the vertical from its mean). Its ANEES is held to a versioned baseline:
# the test fails only if it gets worse than the baseline by more than EKF_SLACK. When the
# EKF improves, lower the numbers and bump the version.
EKF_ANEES_BASELINE_VERSION = 1
EKF_ANEES_BASELINE: dict[str, float] = {"accel": 5944.0, "circle": 46.4}
EKF_SLACK = 0.10


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["accel", "circle"])
def test_consistency_anees(scenario):
    """ANEES (27-dim error, attitude as a rotation vector) over 50 Monte Carlo runs at 60 s.

    Requirement for the sigma-point filters: in ``circle`` the ANEES lies in the two-sided
    95 % chi-square band of 50 runs. In ``accel`` a level vehicle whose attitude estimate is
    tilted by θ "falls" by g(1 − cos θ) ≥ 0 whatever the sign of θ, so the vertical error is
    one-sided and grows with the gyro-bias-driven tilt; there the requirement is the looser
    [0.5, 2] × 27. The EKF must not get worse than its versioned baseline.
    """
    m = SinsModel()
    runs = [make_run(m, scenario, np.random.default_rng(s)) for s in range(RUNS)]
    result = {}
    for name in KALMAN:
        vals = []
        for run in runs:
            x, P, _ = run_filter(name, m, run)
            vals.append(nees(x[-1], P[-1], run.x_true[-1]))
        result[name] = float(np.mean(vals))
    print(scenario, result)
    lo, hi = chi2_band(N_ERROR, RUNS) if scenario == "circle" else LOOSE_BAND
    for name in SIGMA_POINT:
        assert lo <= result[name] <= hi, (
            f"{name} ANEES {result[name]:.2f} on {scenario} is outside [{lo:.2f}, {hi:.2f}]")
    base = EKF_ANEES_BASELINE[scenario]
    assert result["ekf"] <= base * (1.0 + EKF_SLACK), (
        f"EKF ANEES on {scenario} got worse: {result['ekf']:.1f} > baseline "
        f"v{EKF_ANEES_BASELINE_VERSION} {base:.1f} (+{EKF_SLACK:.0%} allowed)")
