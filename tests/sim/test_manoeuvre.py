"""Manoeuvring truth scenarios: self-consistency with the navigation equations, envelope,
determinism and evaluation at arbitrary times."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import cumulative_simpson

from sinsd import quat
from sinsd.earth import earth_rate_ned, normal_gravity
from sinsd.sim.manoeuvre import MANOEUVRES
from sinsd.sim.truth import SCENARIO_NAMES, SCENARIOS, trajectory

LAT0 = math.radians(56.47)
H0 = 150.0


def _inputs(scenario: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    f, w = np.empty((t.size, 3)), np.empty((t.size, 3))
    for i in range(0, t.size, 50_000):
        tr = trajectory(scenario, t[i:i + 50_000], lat0_rad=LAT0, h0_m=H0)
        f[i:i + 50_000], w[i:i + 50_000] = tr.f_b, tr.w_nb_b
    return f, w


def _scan_multiply(dq: np.ndarray) -> np.ndarray:
    """Inclusive prefix product P_k = dq_0 ⊗ … ⊗ dq_k (Hillis–Steele, log₂ K passes)."""
    p = dq.copy()
    d = 1
    while d < p.shape[0]:
        p[d:] = quat.multiply(p[:-d], p[d:])
        d *= 2
    return p


def _rotation(axis_angle: np.ndarray) -> np.ndarray:
    return quat.dcm(quat.from_rotvec(axis_angle))


def _navigate(scenario: str, duration_s: float, rate_hz: float):
    """Integrate the navigation equations from the truth's initial state with the truth's
    f_b and ω_nb sampled at ``rate_hz``, independently of how the truth was built:
    attitude by classical RK4 (step 2/rate, the middle sample as the half-step input),
    composed by a prefix product of the per-step increments; then, with a = C(Q) f_b,
    v(t) = v0 + ∫(a + g) − 2 ω_ie × (r − r0) and ṙ = v, whose solution is
    r − r0 = R(−2ω_ie t) ∫ R(2ω_ie τ) (v0 + ∫(a + g)) dτ; ∫ by cumulative Simpson and the
    height-dependent gravity by Picard iteration."""
    n = round(duration_s * rate_hz)
    t = np.arange(n + 1) / rate_hz
    f, w = _inputs(scenario, t)
    h = 2.0 / rate_hz
    w1, w2, w3 = w[0:-2:2], w[1:-1:2], w[2::2]

    def half_qw(p, om):
        return 0.5 * quat.multiply(p, np.concatenate([np.zeros((om.shape[0], 1)), om], 1))

    one = np.zeros((w1.shape[0], 4))
    one[:, 0] = 1.0
    k1 = half_qw(one, w1)
    k2 = half_qw(one + 0.5 * h * k1, w2)
    k3 = half_qw(one + 0.5 * h * k2, w2)
    k4 = half_qw(one + h * k3, w3)
    dq = one + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    tr0 = trajectory(scenario, [0.0], lat0_rad=LAT0, h0_m=H0)
    q = quat.multiply(tr0.q[0], np.concatenate([[[1.0, 0, 0, 0]], _scan_multiply(dq)]))
    tg = t[::2]
    a_nav = quat.rotate(q, f[::2])
    w_ie = earth_rate_ned(LAT0)
    r_d = np.zeros(tg.size)
    for _ in range(4):
        acc = a_nav.copy()
        acc[:, 2] += normal_gravity(LAT0, H0 - r_d)
        u = tr0.v_ned[0] + cumulative_simpson(acc, dx=h, axis=0, initial=0.0)
        rot = _rotation(2.0 * tg[:, None] * w_ie)
        inner = cumulative_simpson(np.einsum("kij,kj->ki", rot, u), dx=h, axis=0, initial=0.0)
        s = np.einsum("kji,kj->ki", rot, inner)
        r_d = tr0.r_ned[0, 2] + s[:, 2]
    v = u - 2.0 * np.cross(w_ie, s)
    return tg, tr0.r_ned[0] + s, v, q / np.linalg.norm(q, axis=1, keepdims=True)


@pytest.mark.parametrize("scenario", MANOEUVRES)
def test_truth_satisfies_navigation_equations_over_60s(scenario):
    """Integrating the truth's specific force and body rate (10 kHz) reproduces its
    position, velocity and attitude over 60 s."""
    t, r, v, q = _navigate(scenario, 60.0, 10_000.0)
    every = slice(0, None, 500)  # 10 Hz comparison
    tr = trajectory(scenario, t[every], lat0_rad=LAT0, h0_m=H0)
    # The integration itself is good to ~1e-7 m here; the bounds leave margin for it.
    assert np.max(np.linalg.norm(r[every] - tr.r_ned, axis=1)) < 1e-3
    assert np.max(np.linalg.norm(v[every] - tr.v_ned, axis=1)) < 1e-5
    assert np.max(np.linalg.norm(quat.attitude_error(q[every], tr.q), axis=1)) < 1e-8


@pytest.mark.parametrize("scenario", MANOEUVRES)
def test_truth_derivatives_agree_at_random_times(scenario):
    """Fourth-order central differences of r, v and Q equal v, g + C f − 2 ω_ie × v and
    ½ Ω(ω_nb) Q, and the gyro truth is ω_nb + Cᵀ ω_ie, at uneven times past one lap."""
    t = np.sort(np.random.default_rng(4).uniform(0.0, 400.0, 60))
    h = 1e-5
    tr = trajectory(scenario, t)
    shifted = [trajectory(scenario, t + k * h) for k in (2, 1, -1, -2)]

    def deriv(name):
        x2, x1, m1, m2 = (getattr(s, name) for s in shifted)
        return (8 * (x1 - m1) - (x2 - m2)) / (12 * h)

    w_ie = earth_rate_ned(LAT0)
    g = np.zeros((t.size, 3))
    g[:, 2] = normal_gravity(LAT0, H0 - tr.r_ned[:, 2])
    np.testing.assert_allclose(deriv("r_ned"), tr.v_ned, atol=1e-7)
    np.testing.assert_allclose(deriv("v_ned"),
                               g + quat.rotate(tr.q, tr.f_b) - 2 * np.cross(w_ie, tr.v_ned),
                               atol=1e-7)
    np.testing.assert_allclose(
        deriv("q"), 0.5 * np.einsum("kij,kj->ki", quat.omega_matrix(tr.w_nb_b), tr.q),
        atol=1e-8)
    np.testing.assert_allclose(tr.w_ib_b, tr.w_nb_b + quat.rotate_t(tr.q, np.tile(w_ie, (60, 1))),
                               atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(tr.q, axis=1), 1.0, atol=1e-14)


def _yaw_rate(tr) -> np.ndarray:
    """ψ̇ of the truth's ZYX Euler angles: (ω_y sin φ + ω_z cos φ) / cos θ."""
    roll, pitch, _ = quat.to_euler(tr.q).T
    w = tr.w_nb_b
    return (w[:, 1] * np.sin(roll) + w[:, 2] * np.cos(roll)) / np.cos(pitch)


def test_copter_envelope():
    """From hover, a 6 s take-off into the eight; then 5–10 m/s, banks up to 25–30°, yaw
    rates up to 50–60 °/s, climbs and descents, and 120 Hz vibration."""
    start = trajectory("copter", [0.0])
    np.testing.assert_allclose(start.v_ned, 0.0, atol=1e-12)
    np.testing.assert_allclose(start.w_nb_b, 0.0, atol=1e-12)
    np.testing.assert_allclose(start.f_b[0, :2], 0.0, atol=1e-3)  # level hover
    t = np.arange(0.0, 120.0, 1e-3)
    tr = trajectory("copter", t)
    speed = np.linalg.norm(tr.v_ned, axis=1)
    assert 5.0 <= speed[t >= 6.0].min() and speed.max() <= 10.0
    roll = np.degrees(quat.to_euler(tr.q)[:, 0])
    assert 25.0 <= np.max(np.abs(roll)) <= 30.0
    yaw_rate = np.degrees(np.abs(_yaw_rate(tr)))
    assert 50.0 <= yaw_rate.max() <= 60.0
    assert np.degrees(np.abs(tr.w_nb_b[:, 2]).max()) <= 60.0
    assert np.ptp(tr.r_ned[:, 2]) > 10.0 and np.abs(tr.v_ned[:, 2]).max() > 2.0
    # Vibration: the specific force's spectrum above 50 Hz peaks at 120 Hz, ≈ 0.5 m/s² on z.
    t = 10.0 + np.arange(16_384) / 1024.0
    f = trajectory("copter", t).f_b
    freq = np.fft.rfftfreq(t.size, 1 / 1024.0)
    for axis in range(3):
        spec = np.abs(np.fft.rfft(f[:, axis] - f[:, axis].mean()))
        high = freq > 50.0
        assert abs(freq[high][np.argmax(spec[high])] - 120.0) < 1.0
    amp_z = 2 * np.abs(np.fft.rfft(f[:, 2]))[np.argmin(np.abs(freq - 120.0))] / t.size
    assert 0.4 < amp_z < 0.6


def test_car_envelope():
    t = np.arange(0.0, 120.0, 1e-2)
    tr = trajectory("car", t)
    speed = np.linalg.norm(tr.v_ned, axis=1)
    assert speed.max() == pytest.approx(20.0, abs=1e-9)
    moving_slow = (t > 53.0) & (t < 60.0)
    np.testing.assert_allclose(speed[moving_slow], 2.0, atol=1e-9)
    stopped = speed < 1e-9
    assert np.all(stopped[(t > 64.5) & (t < 69.5)]) and np.all(stopped[t < 3.0])
    assert np.all(stopped[t > 112.5])
    accel = np.gradient(speed, t)
    assert accel.max() > 2.0 and accel.min() < -2.0  # accelerates and brakes
    yaw_rate = np.degrees(np.abs(_yaw_rate(tr)))
    assert 15.0 < yaw_rate.max() <= 30.0
    np.testing.assert_allclose(tr.r_ned[:, 2], 0.0)
    roll, pitch, _ = np.degrees(quat.to_euler(tr.q)).T
    assert 1.0 < np.abs(roll).max() < 3.0 and 0.5 < np.abs(pitch).max() < 3.0
    # Lateral acceleration s ψ̇ stays that of ordinary driving.
    lat_acc = np.abs(tr.v_ned[:, 0] * np.gradient(tr.v_ned[:, 1], t)
                     - tr.v_ned[:, 1] * np.gradient(tr.v_ned[:, 0], t)) / np.maximum(speed, 1.0)
    assert lat_acc.max() < 4.5


@pytest.mark.parametrize("scenario", MANOEUVRES)
def test_uneven_times_equal_grid_and_repeat(scenario):
    grid = np.arange(0.0, 250.0, 0.01)
    full = trajectory(scenario, grid)
    pick = np.random.default_rng(2).permutation(grid.size)[:500]
    part = trajectory(scenario, grid[pick])
    for name in ("r_ned", "v_ned", "q", "f_b", "w_nb_b", "w_ib_b"):
        np.testing.assert_allclose(getattr(part, name), getattr(full, name)[pick],
                                   rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(getattr(trajectory(scenario, grid), name),
                                      getattr(full, name))
    # Continuous everywhere, including across the car's lap boundaries (120 s, 240 s).
    dt = np.diff(grid)[:, None]
    assert np.max(np.abs(np.diff(full.r_ned, axis=0)) / dt) < 21.0
    assert np.max(np.linalg.norm(np.diff(full.q, axis=0), axis=1)) < 0.02


def test_names_in_one_place_and_errors():
    assert SCENARIO_NAMES == (*SCENARIOS, *MANOEUVRES)
    assert set(MANOEUVRES) == {"copter", "car"}
    for scenario in MANOEUVRES:
        tr = trajectory(scenario, [0.0])
        np.testing.assert_allclose(tr.r_ned, 0.0, atol=1e-6)  # starts at the origin
    with pytest.raises(ValueError, match="copter, car"):
        trajectory("plane", [0.0])
    with pytest.raises(ValueError, match="finite and >= 0"):
        trajectory("car", [-1.0])
