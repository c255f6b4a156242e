"""Statistics of the nav model in the study: consistency of the Gaussian filters and their
RMSE against the nav CRB (Table 1 errors, ``copter`` and ``car``), and independence of the
IMU's sample rate (819.2 SPS point samples against 100 Hz mean samples of one truth).

The RMSE-to-bound ratio is estimated against the linearised error of the same runs: the
error x̂ ⊖ x of a filter without aiding is, to first order, e_k = F_k e_{k−1} + d_k with
d_k = f(x_{k−1}, u_k) ⊖ x_k the step's noise (white noise and Gauss–Markov innovation as they
fell in that run) and F_k at the truth, and E|e_k,pos|² is the bound's trace. The ratio of
the filter's RMSE to that linearised error's RMSE over the same runs has the bound's ratio
as its expectation to first order, with the run-to-run scatter of |e|² (≈ 1/√(2M) relative)
cancelled; the linearised RMSE itself is checked against the bound within its Monte Carlo
error.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest

from sinsd.models.nav import NavModel
from sinsd.sim.navrun import make_nav_run
from sinsd.study import bounds
from sinsd.study.config import StudyConfig
from sinsd.study.runner import FilterSpec, build_filter, make_nav_runs, run_nav_filter

pytestmark = pytest.mark.slow

DOF = 21
M = 16  # runs per scenario
# Filters per scenario (each run shares its epochs between them).
FILTERS = {"copter": ("ekf", "sckf"), "car": ("ekf", "ukf", "ckf")}


def _linearised_pos_err(model: NavModel, run, X_lin) -> np.ndarray:
    """(K, 3) position part of e_k = F_k e_{k−1} + d_k along the run's truth (see above)."""
    T = run.x_true
    e = model.difference(run.x0, T[0])
    out = [e[:3]]
    for k, u in enumerate(run.epochs, start=1):
        _, F = X_lin[k - 1]
        d = model.difference(model.propagate(T[k - 1], u.duration, u), T[k])
        e = F @ e + d
        out.append(e[:3])
    return np.array(out)


@functools.cache
def _scenario(scen: str):
    """Runs, bound, filter results and linearised errors of one scenario (computed once)."""
    config = dataclasses.replace(StudyConfig(), runs=M, seed=20260117, models=("nav",))
    nav = NavModel(config.nav_params())
    runs = make_nav_runs(config, nav, scen)
    crb, _ = bounds.nav_crb(nav, runs, check=False)
    filters = {n: build_filter(FilterSpec(n, n), nav) for n in FILTERS[scen]}
    res: dict[str, list] = {n: [] for n in filters}
    for j, run in enumerate(runs):
        for n, f in filters.items():
            res[n].append(run_nav_filter(f, run, j, config, None))
    # F at the truth with the true increments (the bound's linearisation), per epoch.
    from sinsd.sim.navrun import clean_epochs

    X = np.stack([r.x_true for r in runs]).mean(axis=0)
    X[:, 6:10] = runs[0].x_true[:, 6:10]
    lin = [nav.propagate_jacobian(X[k - 1], u.duration, u)
           for k, u in enumerate(clean_epochs(nav, runs[0], X[:, 10:]), start=1)]
    # d_k from the epochs' cached increments with the model's first-order correction to the
    # true errors (no re-integration: relinearize_sd = inf).
    nav1 = NavModel(dataclasses.replace(nav.params, relinearize_sd=math.inf))
    e_lin = np.stack([_linearised_pos_err(nav1, r, lin) for r in runs])
    return crb, res, e_lin


# With Table 1 the attitude error reaches ~0.2 rad by 60 s (gyro-bias SD 3 mrad/s); the
# left-invariant tangent keeps the linearised covariance consistent there, and the EKF's
# second-order terms (NavModel.second_order_moments) the part bilinear in the body-frame
# errors and the gyro errors (docs/nav-model.md).
@pytest.mark.parametrize("scen,name", [(s, n) for s, ns in FILTERS.items() for n in ns])
def test_nav_filters_anees(scen, name):
    _, res, _ = _scenario(scen)
    rs = res[name]
    assert all(r.failure is None for r in rs), (scen, name)
    anees = float(np.mean([r.nees[-1] for r in rs]))
    print(scen, name, "ANEES", anees)
    assert 0.5 * DOF <= anees <= 2.0 * DOF, (scen, name, anees)


@pytest.mark.parametrize("scen", list(FILTERS))
def test_nav_filters_rmse_at_the_bound(scen):
    crb, res, e_lin = _scenario(scen)
    sq_lin = np.sum(e_lin[:, -1] ** 2, axis=-1)
    rmse_lin = math.sqrt(sq_lin.mean())
    se_lin = sq_lin.std(ddof=1) / math.sqrt(M) / (2.0 * rmse_lin)
    # The linearised error is what the bound describes: its RMSE within 3 Monte Carlo SE.
    assert abs(rmse_lin - crb[-1]) <= 3.0 * se_lin, (scen, rmse_lin, crb[-1], se_lin)
    ratio = {n: math.sqrt(np.mean([np.sum(r.pos_err[-1] ** 2) for r in rs])) / rmse_lin
             for n, rs in res.items()}
    print(scen, "CRB", float(crb[-1]), "linearised RMSE", rmse_lin, "RMSE/CRB", ratio)
    for name, q in ratio.items():
        assert abs(q - 1.0) <= 0.10, (scen, name, q)


def test_sample_rate_independence():
    """One truth (copter, with its 120 Hz vibration), one sensor-error realisation and one
    initial error, sampled at 819.2 SPS (point samples) and at 100 Hz (mean samples) with
    white noise of the same density: the SCKF's estimates differ by less than their own σ,
    their covariances agree, and both are consistent."""
    config = StudyConfig()
    models = {819.2: NavModel(dataclasses.replace(config.nav_params(), sample_kind="point")),
              100.0: NavModel(dataclasses.replace(config.nav_params(), sample_kind="mean"))}
    runs_n = 5
    z_max, p_dev, nees = 0.0, 0.0, {f: [] for f in models}
    for j in range(runs_n):
        out = {}
        for f, model in models.items():
            run = make_nav_run(model, "copter", np.random.default_rng([7, j]), rate_hz=f,
                               kind=model.params.sample_kind, ic=config.ic)
            assert run.t[-1] == pytest.approx(60.0, abs=1e-12)
            filt = build_filter(FilterSpec("sckf", "sckf"), model)
            b = filt.initialize(run.x0, run.P0)
            for u in run.epochs:
                b = filt.predict(b, u.duration, u=u)
            x, P = filt.mean_cov(b)
            e = model.difference(x, run.x_true[-1])
            nees[f].append(float(e @ np.linalg.solve(P, e)))
            out[f] = (x, P, run.x_true[-1])
        (x1, P1, t1), (x2, P2, t2) = out[819.2], out[100.0]
        np.testing.assert_allclose(t1[10:], t2[10:], rtol=0, atol=1e-5)  # same errors
        d = models[100.0].difference(x1, x2)
        z_max = max(z_max, float(np.max(np.abs(d) / np.sqrt(np.diag(P1 + P2)))))
        p_dev = max(p_dev, float(np.max(np.abs(np.diag(P1) / np.diag(P2) - 1.0))))
    anees = {f: float(np.mean(v)) for f, v in nees.items()}
    print("max |d|/sigma", round(z_max, 3), "max |P819/P100 - 1|", round(p_dev, 4), anees)
    assert z_max < 1.0
    assert p_dev < 0.03
    for f, a in anees.items():
        assert 0.5 * DOF <= a <= 2.0 * DOF, (f, a)
