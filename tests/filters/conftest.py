from __future__ import annotations

import numpy as np
import pytest

from sinsd.filters import FILTERS


def run_filter(name, model, run, *, rng=None):
    """Filter over a MonteCarloRun: update at t0, then one step per epoch. Returns
    (means (K, 28), covariances (K, 28, 28), diagnostics list)."""
    f = FILTERS[name](model)
    b = f.initialize(run.x0, run.P0, rng=rng)
    b, d = f.update(b, run.y[0], run.R, rng=rng)
    xs, Ps, ds = [], [], [d]
    x, P = f.mean_cov(b)
    xs.append(x)
    Ps.append(P)
    for k in range(1, run.t.size):
        b, d = f.step(b, float(run.t[k] - run.t[k - 1]), run.y[k], run.R, rng=rng)
        x, P = f.mean_cov(b)
        xs.append(x)
        Ps.append(P)
        ds.append(d)
    return np.array(xs), np.array(Ps), ds


@pytest.fixture
def kalman_names():
    return ["ekf", "ukf", "ckf", "sckf"]
