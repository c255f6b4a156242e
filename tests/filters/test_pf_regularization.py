"""The bootstrap PF's Liu–West regularisation and the resampling threshold: the move keeps
the cloud's weighted mean and covariance (on a vector state and on the nav manifold), renews
duplicated particles, and the threshold decides when the filter resamples."""

from __future__ import annotations

import numpy as np
import pytest

from sinsd.filters.linear import LinearGaussianModel
from sinsd.filters.pf import PF, manifold_moments, resample_due, weighted_moments
from sinsd.filters.registry import make_filter
from sinsd.models.nav import NavModel

N = 20_000


def _linear() -> LinearGaussianModel:
    return LinearGaussianModel(np.eye(3), np.eye(1, 3), np.eye(3))


@pytest.mark.parametrize("h", [0.3, 1.0])
def test_the_move_keeps_mean_and_covariance_on_a_vector_state(h):
    rng = np.random.default_rng(3)
    m = _linear()
    pf = PF(m, particles=N, regularization=h)
    A = np.array([[1.0, 0.0, 0.0], [0.5, 2.0, 0.0], [-0.3, 0.2, 0.1]])
    mean = np.array([1.0, -2.0, 0.5])
    P = A @ A.T
    # A resampled cloud: 200 distinct values, each duplicated 100 times.
    base = mean[:, None] + A @ rng.standard_normal((3, 200))
    xt = np.repeat(base, N // 200, axis=1)
    out = pf._regularize(xt, (mean, P), rng)
    w = np.full(N, 1.0 / N)
    m_out, P_out = weighted_moments(out, w)
    # Mean within 4 standard errors, covariance within 5 % (the 200 distinct values carry
    # √(2/200) ≈ 10 % of sampling error in the survivors' own spread; h² of it is new).
    se = np.sqrt(np.diagonal(P) / 200)
    assert np.all(np.abs(m_out - mean) < 4 * se + 4 * np.sqrt(np.diagonal(P) / N))
    tol = 0.05 + (1 - h * h) * 0.35
    assert np.allclose(np.diagonal(P_out), np.diagonal(P), rtol=tol)
    # Every particle moved off its duplicate.
    assert np.unique(out[0]).size == N


def test_the_move_keeps_mean_and_covariance_on_the_nav_manifold():
    rng = np.random.default_rng(5)
    m = NavModel()
    pf = PF(m, particles=4000, regularization=1.0)
    x0 = np.zeros(m.n)
    x0[6] = 1.0
    x0[0:3] = [10.0, -5.0, 2.0]
    sd = np.r_[[1.0] * 3, [0.1] * 3, [0.02] * 3, [1e-3] * 6, [0.01] * 3, [1e-3] * 3]
    P = np.diag(sd**2)
    xt = np.repeat(m.retract(x0, (sd * rng.standard_normal((40, m.dim)))), 100, axis=0).T
    out = pf._regularize(np.ascontiguousarray(xt), (x0, P), rng)
    w = np.full(out.shape[1], 1.0 / out.shape[1])
    mean, cov = manifold_moments(m, out.T, w)
    assert np.allclose(np.sqrt(np.diagonal(cov)), sd, rtol=0.06)
    assert np.all(np.abs(m.difference(mean, x0)) < 4 * sd / np.sqrt(out.shape[1]))
    assert np.allclose(np.linalg.norm(out[6:10], axis=0), 1.0)


def test_resampling_threshold():
    assert resample_due(99.0, 100, 1.0)  # at every update
    assert resample_due(49.0, 100, 0.5) and not resample_due(51.0, 100, 0.5)
    with pytest.raises(ValueError, match=r"resample_threshold must be a number in \(0, 1\]"):
        PF(_linear(), resample_threshold=0.0)
    with pytest.raises(ValueError, match=r"regularization must be a number in \[0, 1\]"):
        PF(_linear(), regularization=2.0)


def test_defaults_differ_by_model():
    from sinsd.models.paper import SinsModel

    nav_pf, paper_pf = make_filter("pf", NavModel()), make_filter("pf", SinsModel())
    assert (nav_pf.regularization, nav_pf.resample_threshold) == (1.0, 1.0)
    assert (paper_pf.regularization, paper_pf.resample_threshold) == (0.0, 0.5)
    nav_mpf, paper_mpf = make_filter("mpf", NavModel()), make_filter("mpf", SinsModel())
    assert nav_mpf.resample_threshold == 1.0 and paper_mpf.resample_threshold == 0.5
    assert make_filter("pf", NavModel(), regularization=0.0).regularization == 0.0
