"""GNSS measurements of the nav state: predictions with the lever arm, Jacobians against finite
differences on the manifold, noise floors, the test ratio and the geodetic conversion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sinsd import quat
from sinsd.aiding.gnss import (
    KINDS,
    GnssNoise,
    NavGnssMeasurement,
    fix_to_ned,
    innovation_test_ratio,
)
from sinsd.earth import earth_rate_ned, ned_to_geodetic
from sinsd.models.nav import NavModel

W_IE = earth_rate_ned(math.radians(56.47))


def _state(rng: np.random.Generator) -> np.ndarray:
    m = NavModel()
    x, _ = m.initial_belief(r_ned=rng.normal(0, 50, 3), v_ned=rng.normal(0, 5, 3),
                            q=quat.from_euler(*rng.uniform(-1, 1, 3)), pos_sd=1, vel_sd=1,
                            att_sd_rad=0.1)
    x[10:] += rng.normal(0, 1e-2, 12)
    return x


@pytest.mark.parametrize("kind", ["position", "velocity"])
def test_jacobian_matches_central_differences_on_the_manifold(kind):
    rng = np.random.default_rng(3)
    m = NavModel()
    for _ in range(5):
        x = _state(rng)
        h = NavGnssMeasurement(kind, rng.normal(0, 0.5, 3), rng.normal(0, 1.0, 3), W_IE)
        H = h.jacobian(x)
        eps = 1e-6
        E = np.eye(21) * eps
        num = (h.observe(m.retract(x, E)) - h.observe(m.retract(x, -E))).T / (2 * eps)
        np.testing.assert_allclose(H, num, atol=1e-7)


def test_lever_arm_moves_the_antenna_with_attitude_and_rate():
    x = _state(np.random.default_rng(0))
    x[6:10] = quat.from_euler(0.0, 0.0, math.pi / 2)  # yaw 90°: body x points east
    x[10:] = 0.0
    ell = np.array([1.0, 0.0, 0.0])
    pos = NavGnssMeasurement("position", ell, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(pos.observe(x) - x[:3], [0.0, 1.0, 0.0], atol=1e-12)
    # Yawing at 1 rad/s about body z, the antenna 1 m ahead moves at 1 m/s along body y,
    # which points south at a yaw of 90°: v_ant − v = R (ω × ℓ).
    vel = NavGnssMeasurement("velocity", ell, np.array([0.0, 0.0, 1.0]), np.zeros(3))
    np.testing.assert_allclose(vel.observe(x) - x[3:6], [-1.0, 0.0, 0.0], atol=1e-12)
    # A batch of states gives the rows of single states.
    X = np.stack([x, x])
    np.testing.assert_array_equal(vel.observe(X)[1], vel.observe(x))


def test_noise_floors_and_unknown_accuracies():
    n = GnssNoise()
    np.testing.assert_array_equal(n.position_sd(0.1, 0.2), [0.5, 0.5, 0.5])
    np.testing.assert_array_equal(n.position_sd(2.0, 3.0), [2.0, 2.0, 3.0])
    np.testing.assert_array_equal(n.position_sd(math.nan, math.nan), [2.5, 2.5, 5.0])
    np.testing.assert_array_equal(n.velocity_sd(0.05), [0.3] * 3)
    np.testing.assert_array_equal(n.velocity_sd(math.nan), [0.5] * 3)


def test_test_ratio_is_one_at_the_gate():
    S = np.diag([4.0, 1.0, 9.0])
    nu = np.array([2.0, 1.0, 3.0]) * 5.0  # 5 σ on every axis
    assert innovation_test_ratio(nu, S, 5.0) == pytest.approx(1.0)
    assert innovation_test_ratio(nu * 0.5, S, 5.0) == pytest.approx(0.25)


def test_fix_to_ned_inverts_ned_to_geodetic():
    origin = (56.47, 84.95, 150.0)
    r = np.array([1234.5, -987.6, -45.0])
    lat, lon, h = ned_to_geodetic(r, math.radians(origin[0]), math.radians(origin[1]),
                                  origin[2])
    back = fix_to_ned(math.degrees(float(lat)), math.degrees(float(lon)), float(h), origin)
    np.testing.assert_allclose(back, r, atol=1e-6)


def test_rest_pseudo_measurements_jacobians_match_central_differences():
    from sinsd.aiding.zupt import ZeroRate, ZeroVelocity

    rng = np.random.default_rng(8)
    m = NavModel()
    for h in (ZeroVelocity(), ZeroRate(W_IE)):
        x = _state(rng)
        eps = 1e-6
        E = np.eye(21) * eps
        num = (h.observe(m.retract(x, E)) - h.observe(m.retract(x, -E))).T / (2 * eps)
        np.testing.assert_allclose(h.jacobian(x), num, atol=1e-10)
    x = _state(rng)
    z = ZeroRate(W_IE).observe(x)
    w_b = quat.dcm(x[6:10]).T @ W_IE
    np.testing.assert_allclose(z, (1 + x[13:16]) * w_b + x[19:22])


def test_batched_jacobian_equals_the_per_state_one():
    from sinsd.aiding.gnss import StackedMeasurement

    rng = np.random.default_rng(4)
    X = np.tile(NavModel().initial_belief(r_ned=np.zeros(3), v_ned=np.ones(3),
                                          q=np.array([0.9, 0.1, -0.2, 0.3]), pos_sd=1.0,
                                          vel_sd=0.1, att_sd_rad=0.01)[0], (5, 1))
    X[:, 10:] += 0.01 * rng.standard_normal((5, 12))
    parts = tuple(NavGnssMeasurement(k, np.array([0.3, -0.2, 0.1]), np.array([0.1, 0.2, -0.3]),
                                     earth_rate_ned(0.9)) for k in KINDS)
    for p in parts:  # each kind's own batched code, not the per-state fallback
        got = type(p).jacobian_batch(p, X)
        assert got.shape == (5, p.dim, 21)
        np.testing.assert_allclose(got, np.stack([p.jacobian(x) for x in X]), rtol=1e-13,
                                   atol=1e-15)
    h = StackedMeasurement(parts)
    np.testing.assert_allclose(h.jacobian_batch(X), np.stack([h.jacobian(x) for x in X]),
                               rtol=1e-13, atol=1e-15)
