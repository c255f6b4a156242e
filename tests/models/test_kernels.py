"""The compiled kernels of the nav model against its numpy implementation (the fallback where
the extension is not built): the same results to rounding on random inputs, a batch row the
same bits as the state alone, and bad input a clear error."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from sinsd.filters import ekf_nav
from sinsd.models import kernels
from sinsd.models.nav import ImuEpoch, NavModel, NavParams
from sinsd.models.preintegration import preintegrate
from sinsd.sim.truth import trajectory

# .ci/run builds the extension; under CI its absence is a failure, not a skip.
needs_c = pytest.mark.skipif(not kernels.FAST and not os.environ.get("CI"),
                             reason=f"compiled kernels not in use (backend {kernels.BACKEND})")


def test_compiled_kernels_are_built_under_ci():
    if os.environ.get("CI"):
        assert kernels.FAST, f"the C extension was not built (backend {kernels.BACKEND})"


@pytest.fixture
def numpy_backend(monkeypatch):
    """Run the model on its numpy implementation for the duration of a test."""
    monkeypatch.setattr(kernels, "FAST", False)


def _both(fn):
    """fn() with the compiled kernels, then with the numpy implementation."""
    fast = fn()
    saved = kernels.FAST
    kernels.FAST = False
    try:
        ref = fn()
    finally:
        kernels.FAST = saved
    return fast, ref


def _close(a, b, rtol=1e-11, atol=1e-13):
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(1.0, float(np.max(np.abs(b))))
    np.testing.assert_allclose(a, b, rtol=rtol, atol=atol * scale)


def _epoch(seed: int, K: int = 300, rate: float = 400.0):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, K / rate, K)) + 1e-4  # uneven spacing
    g = rng.normal(0.0, 0.7, (K, 3))
    a = rng.normal(0.0, 3.0, (K, 3)) + np.array([0.0, 0.0, -9.8])
    return t, g, a


def _states(m: NavModel, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x0, P0 = m.initial_belief(r_ned=[10.0, -5.0, -30.0], v_ned=[3.0, 1.0, -0.5],
                              q=[0.9, 0.1, -0.2, 0.3], pos_sd=5.0, vel_sd=0.5,
                              att_sd_rad=0.3)
    d = rng.standard_normal((n, 21)) @ np.linalg.cholesky(P0).T
    return m.normalize(m.retract(x0, d))


@needs_c
@pytest.mark.parametrize("kind", ["point", "mean"])
@pytest.mark.parametrize("with_start", [True, False])
def test_preintegration_agrees_with_numpy(kind, with_start):
    t, g, a = _epoch(1)
    rng = np.random.default_rng(2)
    kw = dict(t0=0.0, b_g=rng.normal(0, 1e-3, 3), s_g=rng.normal(0, 1e-2, 3),
              b_a=rng.normal(0, 0.05, 3), s_a=rng.normal(0, 1e-2, 3),
              gyro_psd=[1e-6, 2e-6, 3e-6], accel_psd=1e-4, kind=kind)
    if with_start:
        kw.update(gyro0=g[0] * 0.9, accel0=a[0] * 1.1)
    fast, ref = _both(lambda: preintegrate(t, g, a, **kw))
    for f in ("dR", "dq", "dv", "dp", "dm", "dn", "J_R_g", "J_v_g", "J_v_a", "J_p_g", "J_p_a",
              "cov"):
        _close(getattr(fast, f), getattr(ref, f))
    assert fast.dq[0] >= 0.0 and abs(np.linalg.norm(fast.dq) - 1.0) < 1e-14


@needs_c
def test_model_operations_agree_with_numpy():
    m = NavModel(NavParams(sample_rate_hz=400.0))
    X = _states(m, 43, 3)
    Y = _states(m, 43, 4)
    t, g, a = _epoch(5)
    u = ImuEpoch(t, g, a, 0.0, g[0], a[0])
    w = np.random.default_rng(6).uniform(0.5, 1.5, 43)
    w /= w.sum()
    d = np.random.default_rng(7).normal(0.0, 0.1, (43, 21))

    def ops():
        return (m.propagate(X, u.duration, u), m.retract(X, d), m.retract(X[0], d),
                m.difference(X, Y), m.difference(X, Y[0]), *m.mean_difference(X, w),
                m.mean(X))

    for fast, ref in zip(*_both(ops), strict=True):
        _close(fast, ref)


@needs_c
def test_ekf_blocks_agree_with_numpy():
    m = NavModel(NavParams(sample_rate_hz=400.0))
    x = _states(m, 1, 8)[0]
    t, g, a = _epoch(9)
    u = ImuEpoch(t, g, a, 0.0)
    P = np.diag(np.random.default_rng(10).uniform(0.01, 1.0, 21))

    def ops():
        xj, F, G = ekf_nav.propagate_jacobian_noise(m, x, u.duration, u)
        mu, Q2 = ekf_nav.second_order_moments(F, P)
        return xj, F, G, mu, Q2, ekf_nav.retract(m, x, np.full(21, 0.01))

    for fast, ref in zip(*_both(ops), strict=True):
        _close(fast, ref)


@needs_c
def test_a_batch_row_is_the_state_alone_to_the_bit():
    m = NavModel()
    X = _states(m, 9, 11)
    n = 819
    tt = np.arange(n + 1) / 819.2
    tr = trajectory("copter", tt)
    u = ImuEpoch(tt[1:], tr.w_ib_b[1:], tr.f_b[1:], 0.0, tr.w_ib_b[0], tr.f_b[0])
    inc = m.increments(u, m._lin_point(X))  # one set of increments for the batch
    batch = m._propagate(X, inc)[0]
    d = np.full((9, 21), 0.02)
    ret = m.retract(X, d)
    diff = m.difference(X, X[::-1])
    for i in range(9):
        assert np.array_equal(m._propagate(X[i], inc)[0], batch[i])
        assert np.array_equal(m.retract(X[i], d[i]), ret[i])
        assert np.array_equal(m.difference(X[i], X[8 - i]), diff[i])


@needs_c
def test_bad_buffers_are_clear_errors():
    with pytest.raises(ValueError, match="x: expected 44 elements, got 42"):
        kernels.retract(np.zeros((2, 21)), np.zeros((2, 21)))
    with pytest.raises(ValueError, match="batches of 2 and 3 rows"):
        kernels.difference(np.zeros((2, 22)), np.zeros((3, 22)))
    with pytest.raises(ValueError, match="at least one sample"):
        kernels.preintegrate(np.zeros(1), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(6),
                             np.zeros(6), np.zeros(6), np.zeros(3), np.zeros(3), True)


def test_numpy_backend_is_what_the_model_runs_without_the_extension(numpy_backend):
    m = NavModel()
    x = _states(m, 3, 12)
    t, g, a = _epoch(13, K=100)
    u = ImuEpoch(t, g, a, 0.0)
    out = m.propagate(x, u.duration, u)
    assert out.shape == (3, 22) and np.all(np.isfinite(out))
    np.testing.assert_allclose(np.linalg.norm(out[:, 6:10], axis=1), 1.0, atol=1e-14)


def test_backend_choice_names_the_allowed_values():
    env = {**os.environ, "SINSD_KERNELS": "fortran"}
    out = subprocess.run([sys.executable, "-c", "import sinsd.models.kernels"],
                         capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode != 0 and "expected one of c, numpy" in out.stderr
    env["SINSD_KERNELS"] = "numpy"
    out = subprocess.run([sys.executable, "-c",
                          "import sinsd.models.kernels as k; print(k.BACKEND, k.FAST)"],
                         capture_output=True, text=True, env=env, timeout=60)
    assert out.stdout.split() == ["numpy", "False"], out.stderr
