"""The nav EKF's single-state kernels and the one-pass mean and deviations give what the nav
model's batched reference methods give, to rounding."""

from __future__ import annotations

import numpy as np
import pytest

from sinsd.filters import ekf_nav
from sinsd.models.nav import ImuEpoch, NavModel
from sinsd.sim.truth import trajectory

FS = 200.0


@pytest.fixture(scope="module")
def setup():
    m = NavModel()
    truth = trajectory("copter", np.arange(0, int(2 * FS) + 1) / FS)
    k = int(FS)
    u = ImuEpoch(truth.t[1:k + 1], truth.w_ib_b[1:k + 1], truth.f_b[1:k + 1], 0.0,
                 truth.w_ib_b[0], truth.f_b[0])
    x0, P0 = m.initial_belief(r_ned=[120.0, -40.0, -30.0], v_ned=truth.v_ned[0], q=truth.q[0],
                              pos_sd=5.0, vel_sd=0.5, att_sd_rad=0.05)
    return m, u, x0, P0


def _states(m, x0, P0, rng, n):
    sd = np.sqrt(np.diag(P0))
    X = [m.normalize(m.retract(x0, rng.normal(size=21) * sd)) for _ in range(n)]
    X[0][2] = 2e5  # below the gravity clamp, where ∂γ/∂h is 0
    return X


def test_kernel_equals_the_model_jacobian_and_noise_factor(setup):
    m, u, x0, P0 = setup
    rng = np.random.default_rng(4)
    for x in _states(m, x0, P0, rng, 6):
        # Each state its own linearisation point: the cached increments are the state's.
        e = ImuEpoch(u.t, u.gyro, u.accel, u.t0, u.gyro0, u.accel0)
        xr, Fr = m.propagate_jacobian(x, u.duration, e)
        Gr = m.process_noise_factor(x, u.duration, e)
        xk, Fk, Gk = ekf_nav.propagate_jacobian_noise(m, x, u.duration, e)
        np.testing.assert_allclose(xk, xr, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(Fk, Fr, rtol=1e-12, atol=1e-14 * np.abs(Fr).max())
        np.testing.assert_allclose(Gk, Gr, rtol=1e-12, atol=1e-14 * np.abs(Gr).max())
        A = rng.normal(size=(21, 21))
        P = A @ A.T * 1e-3
        mur, Qr = m.second_order_moments(Fr, P)
        muk, Qk = ekf_nav.second_order_moments(Fk, P)
        np.testing.assert_allclose(muk, mur, rtol=1e-12, atol=1e-15 * np.abs(mur).max())
        np.testing.assert_allclose(Qk, Qr, rtol=1e-10, atol=1e-14 * np.abs(Qr).max())
        np.testing.assert_allclose(ekf_nav.retract(m, xr, mur),
                                   m.normalize(m.retract(xr, mur)), rtol=1e-14, atol=1e-14)


def test_kernel_refuses_what_the_model_refuses(setup):
    m, u, x0, _ = setup
    with pytest.raises(TypeError):
        ekf_nav.propagate_jacobian_noise(m, x0, u.duration, None)
    with pytest.raises(ValueError):
        ekf_nav.propagate_jacobian_noise(m, x0, u.duration + 0.1, u)


@pytest.mark.parametrize("weighted", [False, True])
def test_mean_difference_is_the_mean_and_the_deviations_from_it(setup, weighted):
    m, _, x0, P0 = setup
    rng = np.random.default_rng(5)
    X = m.retract(x0, rng.normal(size=(200, 21)) * np.sqrt(np.diag(P0)))
    w = rng.random(200) if weighted else None
    w = None if w is None else w / w.sum()
    x, D = m.mean_difference(X, w)
    np.testing.assert_array_equal(x, m.mean(X, w))
    np.testing.assert_allclose(D, m.difference(X, x), rtol=1e-9, atol=1e-12)
    # the mean's defining property: zero weighted deviation
    wt = np.full(200, 1 / 200) if w is None else w
    assert np.abs(wt @ D).max() < 1e-9
