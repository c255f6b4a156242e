"""The 28-state model: Jacobians, propagation accuracy, process noise, gravity."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sinsd import quat
from sinsd.earth import (
    earth_rate_ned,
    geodetic_to_ned,
    ned_to_geodetic,
    normal_gravity,
    normal_gravity_dh,
)
from sinsd.models.base import Model
from sinsd.models.paper import ModelParams, SinsModel
from sinsd.sim.truth import trajectory
from sinsd.state import N_OBS, N_STATE


def random_state(rng: np.random.Generator, model: SinsModel) -> np.ndarray:
    x = np.zeros(N_STATE)
    x[0:3] = rng.normal(0, 100, 3)
    x[3:6] = rng.normal(0, 10, 3)
    q = rng.normal(size=4)
    x[6:10] = q / np.linalg.norm(q)
    x[10:13] = rng.normal(0, 3, 3) + np.array([0.0, 0.0, -9.8])
    x[13:16] = rng.normal(0, 0.3, 3)
    sens = model.params.sensor
    x[16:] = sens.mean_vector() + rng.normal(size=12) * sens.sd_vector()
    return x


@pytest.mark.parametrize("seed", range(5))
def test_transition_jacobian_matches_central_differences(seed):
    m = SinsModel()
    rng = np.random.default_rng(seed)
    x = random_state(rng, m)
    _, F = m.propagate_jacobian(x, 1.0)
    Fd = np.zeros_like(F)
    for i in range(N_STATE):
        e = np.zeros(N_STATE)
        e[i] = 1e-6 * max(1.0, abs(x[i]))
        Fd[:, i] = (m.propagate(x + e, 1.0) - m.propagate(x - e, 1.0)) / (2 * e[i])
    np.testing.assert_allclose(F, Fd, rtol=1e-5, atol=1e-5 * np.abs(F).max())


@pytest.mark.parametrize("seed", range(5))
def test_observation_jacobian_matches_central_differences(seed):
    m = SinsModel()
    x = random_state(np.random.default_rng(100 + seed), m)
    H = m.observe_jacobian(x)
    Hd = np.zeros_like(H)
    for i in range(N_STATE):
        e = np.zeros(N_STATE)
        e[i] = 1e-6
        Hd[:, i] = (m.observe(x + e) - m.observe(x - e)) / 2e-6
    np.testing.assert_allclose(H, Hd, rtol=1e-5, atol=1e-9)


def test_conforms_to_the_model_protocol():
    m = SinsModel()
    assert isinstance(m, Model)
    assert (m.name, m.n, m.dim, m.n_obs) == ("paper", N_STATE, N_STATE, N_OBS)
    x = random_state(np.random.default_rng(1), m)
    assert m.propagate(x, 1.0).shape == (m.n,)
    xp, F = m.propagate_jacobian(x, 1.0)
    assert xp.shape == (m.n,) and F.shape == (m.dim, m.dim)
    assert m.process_noise_factor(x, 1.0).shape[0] == m.dim
    assert m.observe(x).shape == (m.n_obs,)
    assert m.observe_jacobian(x).shape == (m.n_obs, m.dim)


def test_paper_model_takes_no_epoch_inputs():
    m = SinsModel()
    x = random_state(np.random.default_rng(2), m)
    for call in (m.propagate, m.propagate_jacobian, m.process_noise_factor):
        with pytest.raises(ValueError, match="u must be None"):
            call(x, 1.0, np.zeros(6))


def test_retract_difference_round_trip_and_mean():
    m = SinsModel()
    rng = np.random.default_rng(4)
    X = np.array([random_state(rng, m) for _ in range(6)])
    D = rng.normal(size=(6, m.dim))
    np.testing.assert_array_equal(m.difference(m.retract(X, D), X), m.retract(X, D) - X)
    np.testing.assert_allclose(m.difference(m.retract(X, D), X), D, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(m.retract(X[0], m.difference(X[1], X[0])), X[1], rtol=1e-15)
    w = rng.dirichlet(np.ones(6))
    np.testing.assert_allclose(m.mean(X, w), np.sum(w[:, None] * X, axis=0), rtol=1e-14)
    np.testing.assert_array_equal(m.mean(X), X.mean(axis=0))


@pytest.mark.parametrize(("dt", "min_substeps"), [(1.0, 1), (0.02, 1), (1.0, 3)])
def test_batched_reference_equals_per_state_bit_for_bit(dt, min_substeps):
    """f, F, G, h and H of a batch are the per-state results, to the bit: one reference
    serves the EKF's single state, the sigma points and the study's batches."""
    m = SinsModel(ModelParams(min_substeps=min_substeps))
    rng = np.random.default_rng(3)
    X = np.array([random_state(rng, m) for _ in range(9)])
    X[:, 13:16] = rng.normal(0, 0.03, (9, 3))  # same sub-step count for all
    X[4, 2] = 2e5  # below the gravity clamp
    assert all(m.substeps(x, dt) == m.substeps(X, dt) for x in X)
    xb, Fb = m.propagate_jacobian(X, dt)
    pairs = [(m.propagate(X, dt), [m.propagate(x, dt) for x in X]),
             (xb, [m.propagate_jacobian(x, dt)[0] for x in X]),
             (Fb, [m.propagate_jacobian(x, dt)[1] for x in X]),
             (m.process_noise_factor(X, dt), [m.process_noise_factor(x, dt) for x in X]),
             (m.observe(X), [m.observe(x) for x in X]),
             (m.observe_jacobian(X), [m.observe_jacobian(x) for x in X])]
    for batch, single in pairs:
        np.testing.assert_array_equal(batch, np.array(single))
    np.testing.assert_array_equal(xb, m.propagate(X, dt))


def _reference_step(model: SinsModel, x: np.ndarray, dt: float, hz: int = 1000) -> np.ndarray:
    """1 kHz RK4 of eq. (1) with constant a, ω: the reference integration."""
    z = x[:10].copy()
    a, w = x[10:13], x[13:16]
    h = dt / int(dt * hz)
    for _ in range(int(dt * hz)):
        k1 = model._f(z, a, w)
        k2 = model._f(z + 0.5 * h * k1, a, w)
        k3 = model._f(z + 0.5 * h * k2, a, w)
        k4 = model._f(z + h * k3, a, w)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z


@pytest.mark.parametrize("k", [0, 17, 59])
def test_one_second_circle_step_accuracy(k):
    """One 1-s epoch of the circle adds < 1 mm position and < 1e-6 rad attitude error, against
    both a 1 kHz reference integration and the independent (DOP853) truth."""
    m = SinsModel()
    tr = trajectory("circle", np.arange(61.0))
    x = tr.state()[k]
    x[16:] = m.params.sensor.mean_vector()
    xp = m.propagate(x, 1.0)
    ref = _reference_step(m, x, 1.0)
    for other_r, other_q in ((ref[:3], ref[6:10]), (tr.r_ned[k + 1], tr.q[k + 1])):
        assert np.linalg.norm(xp[:3] - other_r) < 1e-3
        dth = quat.attitude_error(other_q / np.linalg.norm(other_q), xp[6:10] / np.linalg.norm(
            xp[6:10]))
        assert np.linalg.norm(dth) < 1e-6


def test_substeps_follow_rate():
    m = SinsModel()
    x = np.zeros(N_STATE)
    x[6] = 1
    assert m.substeps(x, 1.0) == 1
    x[15] = 5.0  # 5 rad/s: 25 sub-steps at 0.2 rad each
    assert m.substeps(x, 1.0) == math.ceil(5.0 / m.params.max_substep_angle_rad)


def test_process_noise_is_pd():
    m = SinsModel()
    rng = np.random.default_rng(11)
    x = random_state(rng, m)
    Qd = m.process_noise(x, 1.0)
    assert np.linalg.eigvalsh(Qd).min() > 0


def test_gauss_markov_is_exact():
    m = SinsModel()
    x = np.zeros(N_STATE)
    x[6] = 1.0
    x[16:] = m.params.sensor.mean_vector() + 1.0
    dt = 1234.0
    xp = m.propagate(x, dt)
    tau = m.params.sensor.tau_vector()
    np.testing.assert_allclose(xp[16:] - m.params.sensor.mean_vector(), np.exp(-dt / tau))
    G = m.process_noise_factor(x, dt)
    sd = m.params.sensor.sd_vector()
    np.testing.assert_allclose(np.diag(G @ G.T)[16:], sd**2 * (1 - np.exp(-2 * dt / tau)))


def test_gravity_and_earth_rate():
    # WGS-84 (NIMA TR8350.2): γ_e = 9.7803253359, γ_p = 9.8321849378 m/s²; free-air
    # gradient ≈ −3.086e-6 /s².
    assert normal_gravity(0.0, 0.0) == pytest.approx(9.7803253359, abs=1e-9)
    assert normal_gravity(math.pi / 2, 0.0) == pytest.approx(9.8321849378, abs=1e-9)
    assert normal_gravity_dh(math.radians(45), 0.0) == pytest.approx(-3.0855e-6, rel=2e-3)
    w = earth_rate_ned(math.radians(56.47))
    assert np.linalg.norm(w) == pytest.approx(7.292115e-5)
    assert w[2] < 0 and w[1] == 0


@settings(max_examples=30, deadline=None)
@given(st.floats(-80, 80), st.floats(-179, 179), st.floats(-100, 3000),
       st.lists(st.floats(-5e3, 5e3), min_size=3, max_size=3))
def test_ned_geodetic_round_trip(lat, lon, h, ned):
    lat0, lon0 = math.radians(lat), math.radians(lon)
    la, lo, hh = ned_to_geodetic(np.array(ned), lat0, lon0, h)
    back = geodetic_to_ned(la, lo, hh, lat0, lon0, h)
    np.testing.assert_allclose(back, ned, atol=1e-6)


def test_observation_at_rest_level():
    m = SinsModel()
    tr = trajectory("static", np.array([0.0]))
    x = tr.state()[0]
    y = m.observe(x)
    np.testing.assert_allclose(y[:3], [0, 0, -normal_gravity(m.params.lat0_rad, m.params.h0_m)])
    np.testing.assert_allclose(y[3:], quat.rotate_t(x[6:10], m.earth_rate))
