"""The paper model with span-mean states: its 28 leading states are the paper model's, its
Jacobians are exact, and its process noise gives the span means the random walks' joint law."""

from __future__ import annotations

import numpy as np
import pytest

from sinsd.models.paper import ModelParams, SinsModel
from sinsd.models.paper_span import (
    ABAR,
    N_SPAN_STATE,
    WBAR,
    SpanSinsModel,
    extend_state,
    sample_mean_cov,
)
from sinsd.state import N_STATE, A, R, V, W
from tests.models.test_paper import random_state


def span_state(rng: np.random.Generator, m: SpanSinsModel) -> np.ndarray:
    x = random_state(rng, m)
    return np.concatenate([x, x[A] + rng.normal(0, 0.5, 3), x[W] + rng.normal(0, 0.1, 3)])


@pytest.mark.parametrize("seed", range(3))
def test_jacobians_match_central_differences(seed):
    m = SpanSinsModel()
    x = span_state(np.random.default_rng(seed), m)
    _, F = m.propagate_jacobian(x, 0.2)
    H = m.observe_jacobian(x)
    Fd, Hd = np.zeros_like(F), np.zeros_like(H)
    for i in range(N_SPAN_STATE):
        e = np.zeros(N_SPAN_STATE)
        e[i] = 1e-6 * max(1.0, abs(x[i]))
        Fd[:, i] = (m.propagate(x + e, 0.2) - m.propagate(x - e, 0.2)) / (2 * e[i])
        Hd[:, i] = (m.observe(x + e) - m.observe(x - e)) / (2 * e[i])
    np.testing.assert_allclose(F, Fd, rtol=1e-5, atol=1e-5 * np.abs(F).max())
    np.testing.assert_allclose(H, Hd, rtol=1e-5, atol=1e-9)


def test_leading_states_are_the_paper_model():
    p = ModelParams(q_accel=1.0, q_gyro=0.1)
    m, base = SpanSinsModel(p), SinsModel(p)
    X = np.stack([span_state(np.random.default_rng(s), m) for s in range(4)])
    np.testing.assert_array_equal(m.propagate(X, 0.2)[:, :N_STATE], base.propagate(
        X[:, :N_STATE], 0.2))
    G, G28 = m.process_noise_factor(X, 0.2), base.process_noise_factor(X[:, :N_STATE], 0.2)
    np.testing.assert_array_equal(G[:, :N_STATE], G28)
    # The means' expectations given the span's start are the start values.
    np.testing.assert_array_equal(m.propagate(X, 0.2)[:, ABAR], X[:, A])
    np.testing.assert_array_equal(m.propagate(X, 0.2)[:, WBAR], X[:, W])
    x34, P34 = extend_state(X[0, :N_STATE], np.eye(N_STATE))
    assert x34.shape == (N_SPAN_STATE,) and np.all(np.linalg.eigvalsh(P34) > 0)


def test_span_means_have_the_random_walks_joint_law():
    """Simulated walks (level attitude, so the body and NED axes agree): the covariance of
    (a⁺, ā⁺, v's increment) and (ω⁺, ω̄⁺) over one span equals G Gᵀ's blocks."""
    q_a, q_w, T, n, M = 1.0, 0.1, 0.2, 400, 20_000
    m = SpanSinsModel(ModelParams(q_accel=q_a, q_gyro=q_w))
    x = np.zeros(N_SPAN_STATE)
    x[6] = 1.0
    G = m.process_noise_factor(x, T)
    Qd = G @ G.T
    rng = np.random.default_rng(3)
    h = T / n
    for q, idx in ((q_a, [A.start, ABAR.start, V.start, R.start]), (q_w, [W.start,
                                                                          WBAR.start])):
        dW = rng.normal(0.0, np.sqrt(q * h), (M, n))
        Wt = np.cumsum(dW, axis=1)
        # Trapezoid integrals on the fine grid (W(0) = 0).
        Wp = np.concatenate([np.zeros((M, 1)), Wt], axis=1)
        integ = np.cumsum(0.5 * (Wp[:, 1:] + Wp[:, :-1]) * h, axis=1)
        cols = [Wt[:, -1], integ[:, -1] / T]
        if len(idx) == 4:
            ip = np.concatenate([np.zeros((M, 1)), integ], axis=1)
            cols += [integ[:, -1], np.sum(0.5 * (ip[:, 1:] + ip[:, :-1]) * h, axis=1)]
        emp = np.cov(np.stack(cols))
        model = Qd[np.ix_(idx, idx)]
        np.testing.assert_allclose(emp, model, rtol=0.05, atol=0.03 * np.max(np.diag(model)))


def test_settings_are_checked_and_mean_samples_add_nothing():
    for bad in (0.0, -1.0, float("nan"), "0.1"):
        with pytest.raises(ValueError, match="max_span_s"):
            SpanSinsModel(max_span_s=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="point, mean"):
        SpanSinsModel(sample_kind="delta")
    t = np.arange(1, 11) / 100.0
    assert np.all(SpanSinsModel(sample_kind="mean").reading_cov(t, 0.0, 0.1) == 0.0)
    c = SpanSinsModel(ModelParams(q_accel=1.0, q_gyro=0.1), sample_kind="point").reading_cov(
        t, 0.0, 0.1)
    assert c[0, 0] > 0 and c[3, 3] == pytest.approx(0.1 * c[0, 0])


def test_sample_mean_covariance_against_simulated_walks():
    q, T, n, M = 1.0, 0.2, 20, 40_000
    rng = np.random.default_rng(4)
    fine = 20  # fine steps per sample interval
    h = T / (n * fine)
    W = np.cumsum(rng.normal(0.0, np.sqrt(q * h), (M, n * fine)), axis=1)
    Wp = np.concatenate([np.zeros((M, 1)), W], axis=1)
    cont = np.sum(0.5 * (Wp[:, 1:] + Wp[:, :-1]) * h, axis=1) / T
    t = np.arange(1, n + 1) * T / n
    samples = W[:, fine - 1::fine]
    v = np.var(samples.mean(axis=1) - cont)
    c = sample_mean_cov(q, q, t, 0.0, T)
    assert c[0, 0] == pytest.approx(v, rel=0.04)
    assert c[0, 0] == pytest.approx(q * T / (3 * n**2), rel=0.1)
    assert np.all(sample_mean_cov(q, q, np.array([]), 0.0, T) == 0.0)
