"""Particle filters against references, statistically: the PF and the MPF against the Kalman
filter on linear-Gaussian models, and the MPF against the SCKF on the 28-state model."""

from __future__ import annotations

import numpy as np
import pytest

from sinsd.filters import MPF, make_filter
from sinsd.filters.linear import LinearGaussianModel, kalman_step
from sinsd.models.paper import SinsModel
from sinsd.sim.scenario import make_run
from sinsd.state import N_ERROR
from sinsd.study.metrics import nees
from tests.filters.affine import PART, R2, AffineModel, affine_observations


def _run_filter(f, run, seed: int):
    g = np.random.default_rng(seed)
    b = f.initialize(run.x0, run.P0, rng=g)
    b, _ = f.update(b, run.y[0], run.R, rng=g)
    for k in range(1, run.t.size):
        b, _ = f.step(b, 1.0, run.y[k], run.R, rng=g)
    return b


def _final_moments(f, x0, P0, ys, R, seeds) -> tuple[np.ndarray, np.ndarray, list]:
    """Final (means, covariances) of one run of filter f over ``ys`` per seed, and every
    step's ESS."""
    means, covs, ess = [], [], []
    for seed in seeds:
        g = np.random.default_rng(seed)
        b = f.initialize(x0, P0, rng=g)
        for yk in ys:
            b, d = f.step(b, 1.0, yk, R, rng=g)
            ess.append(d.ess)
        means.append(b.mean)
        covs.append(b.cov)
    return np.array(means), np.array(covs), ess


def _cv_model() -> tuple[LinearGaussianModel, np.ndarray, np.ndarray, np.ndarray]:
    F = np.array([[1.0, 1.0], [0.0, 1.0]])
    Qd = 0.05 * np.array([[1 / 3, 1 / 2], [1 / 2, 1.0]])
    H = np.array([[1.0, 0.0]])
    return LinearGaussianModel(F, H, np.linalg.cholesky(Qd)), Qd, H, np.array([[0.5]])


def test_pf_matches_kalman_filter_mean() -> None:
    model, Qd, H, R = _cv_model()
    rng = np.random.default_rng(11)
    x, x0, P0 = np.array([0.0, 1.0]), np.array([0.5, 0.8]), np.diag([1.0, 0.25])
    ys = []
    for _ in range(15):
        x = model.F @ x + model.G @ rng.standard_normal(2)
        ys.append(H @ x + np.sqrt(R[0, 0]) * rng.standard_normal(1))
    xk, Pk = x0, P0
    for yk in ys:
        xk, Pk = kalman_step(xk, Pk, model.F, Qd, H, R, yk)
    f = make_filter("pf", model, particles=10_000)
    means, covs, ess = _final_moments(f, x0, P0, ys, R, range(100, 108))
    assert all(e is not None and 1.0 <= e <= 10_000 for e in ess)
    se = means.std(axis=0, ddof=1)  # Monte Carlo SE of one PF run
    assert np.all(np.abs(means.mean(axis=0) - xk) < 3 * se / np.sqrt(len(means)))
    assert np.all(np.abs(means - xk) < 3 * se + 1e-12)
    assert np.all(se < 0.05 * np.sqrt(np.diag(Pk)))  # and the MC error is small
    np.testing.assert_allclose(np.mean(covs, axis=0), Pk, rtol=0.1, atol=0.02 * Pk.max())


def test_mpf_on_coupled_linear_model_matches_kf() -> None:
    model = AffineModel(coupled=True)
    F, Qd, H = model.full_matrices()
    x0 = np.array([0.3, 0.0, 1.0, -0.5])
    P0 = np.diag([0.4, 1.0, 0.5, 0.3])
    ys = affine_observations(model, x0, 12, np.random.default_rng(8))
    xk, Pk = x0, P0
    for yk in ys:
        xk, Pk = kalman_step(xk, Pk, F, Qd, H, R2, yk)
    f = MPF(model, particles=2000, partition=PART, roughening=0.0)
    means, covs, _ = _final_moments(f, x0, P0, ys, R2, range(50, 56))
    se = means.std(axis=0, ddof=1)
    assert np.all(np.abs(means.mean(axis=0) - xk) < 3 * se / np.sqrt(len(means)) + 1e-12)
    assert np.all(se < 0.05 * np.sqrt(np.diag(Pk)))
    np.testing.assert_allclose(np.mean(covs, axis=0), Pk, rtol=0.1, atol=0.02 * Pk.max())


# Runs per scenario. On `circle` the ratio sits within 1 % of the 5 % tolerance (1.042 over
# 100 runs; 1.044–1.055 over the first 30–60), so it keeps 100 runs. On `accel` it is
# 1.002–1.007 over the first 30, 40, 50 or 60 runs and 0.995 over 100, far inside the
# tolerance at any of them: 50 runs there save a quarter of this file's time.
RUNS = {"accel": 50, "circle": 100}
# Validation seeds: 20000 + r played no part in choosing the MPF's defaults (docs/mpf.md
# lists the tuning and check sets).
SEED0 = 20000


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["accel", "circle"])
def test_mpf_100_against_sckf(scenario: str) -> None:
    """mpf@100's 60-s position RMSE over ``RUNS[scenario]`` runs is within 5 % of sckf's on
    the same runs (common random numbers), and its ANEES over the 27 error dimensions is
    inside [0.5, 2] × 27 (a consistent filter)."""
    m = SinsModel()
    se_mpf, se_sckf, ne = [], [], []
    for r in range(RUNS[scenario]):
        run = make_run(m, scenario, np.random.default_rng(SEED0 + r))
        bs = _run_filter(make_filter("sckf", m), run, r)
        bm = _run_filter(make_filter("mpf", m, particles=100), run, r)
        se_sckf.append(np.sum((bs.mean[:3] - run.x_true[-1, :3]) ** 2))
        se_mpf.append(np.sum((bm.mean[:3] - run.x_true[-1, :3]) ** 2))
        ne.append(nees(bm.mean, bm.cov, run.x_true[-1]))
    ratio = np.sqrt(np.mean(se_mpf) / np.mean(se_sckf))
    anees = float(np.mean(ne))
    assert ratio <= 1.05, ratio
    assert 0.5 * N_ERROR <= anees <= 2.0 * N_ERROR, anees


def test_mpf_attitude_does_not_pin_the_rate() -> None:
    """On circle (0.15 rad/s about z) each particle's KF keeps the same ω SD on all three
    axes (the tangent-plane projection: the attitude draw is no measurement of ω_z), and the
    attitude jitter keeps that SD well above the ~5e-4 rad/s the bare model's attitude path
    would pin it to (docs/mpf.md)."""
    m = SinsModel()
    run = make_run(m, "circle", np.random.default_rng(5003), duration_s=30)
    b = _run_filter(make_filter("mpf", m, particles=100), run, 3)
    sd = np.sqrt(np.diagonal(b.P, axis1=-2, axis2=-1)[:, 9:12])  # KF ω rows of xˡ
    np.testing.assert_allclose(sd[:, 2] / sd[:, 0], 1.0, rtol=0.02)
    assert np.median(sd) > 1.5e-3
