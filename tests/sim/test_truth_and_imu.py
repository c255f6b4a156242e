"""Truth simulator, IMU error model and the bench command's JSON contract."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sinsd import cli, quat
from sinsd.earth import DEFAULT_ORIGIN, earth_rate_ned, normal_gravity
from sinsd.models.paper import SinsModel
from sinsd.sensors import TABLE1
from sinsd.sim.imu import draw_errors, gauss_markov_path, simulate_readings
from sinsd.sim.scenario import make_run
from sinsd.sim.truth import trajectory


@pytest.mark.parametrize("scenario", ["accel", "circle", "static"])
def test_truth_satisfies_navigation_equations(scenario):
    """Central differences of the truth's velocity equal g + C(Q) f − 2 ω_ie × v, and of its
    quaternion ½ Ω(ω_nb) Q: the truth is the paper's eq. (1) with constant f_b, ω_nb."""
    lat = np.radians(DEFAULT_ORIGIN.lat_deg)  # trajectory()'s default
    t = np.linspace(1.0, 59.0, 30)
    h = 1e-3
    tr, tp, tm = (trajectory(scenario, tt) for tt in (t, t + h, t - h))
    vdot = (tp.v_ned - tm.v_ned) / (2 * h)
    g = np.zeros_like(vdot)
    g[:, 2] = normal_gravity(lat, 150.0 - tr.r_ned[:, 2])
    w_ie = earth_rate_ned(lat)
    expect = g + quat.rotate(tr.q, tr.f_b) - 2 * np.cross(w_ie, tr.v_ned)
    np.testing.assert_allclose(vdot, expect, atol=1e-6)
    qdot = (tp.q - tm.q) / (2 * h)
    np.testing.assert_allclose(qdot, 0.5 * np.einsum("kij,kj->ki",
                                                     quat.omega_matrix(tr.w_nb_b), tr.q),
                               atol=1e-8)


def test_circle_geometry_and_accel_kinematics():
    tr = trajectory("circle", np.linspace(0, 60, 601))
    speed = np.linalg.norm(tr.v_ned, axis=1)
    # Coriolis (−2 ω_ie × v) adds a small vertical velocity: the speed stays within 0.3 %.
    assert np.max(np.abs(speed * 0.15 - 1.0)) < 3e-3
    centre = np.array([0.0, 1 / 0.15**2, 0.0])
    radius = np.linalg.norm(tr.r_ned - centre, axis=1)
    assert np.max(np.abs(radius * 0.15**2 - 1.0)) < 1e-2  # the centre drifts ~0.5 %
    acc = trajectory("accel", np.array([0.0, 10.0]))
    np.testing.assert_allclose(acc.v_ned[1, :2], [10.0, 10.0], rtol=1e-3)
    np.testing.assert_allclose(acc.q, [[1, 0, 0, 0]] * 2)


def test_unknown_scenario_lists_known():
    with pytest.raises(ValueError, match="expected one of: accel, circle, static"):
        trajectory("loop", np.arange(3.0))


def test_error_draws_match_table_statistics():
    rng = np.random.default_rng(0)
    draws = np.array([draw_errors(TABLE1, rng) for _ in range(20000)])
    mu, sd = TABLE1.mean_vector(), TABLE1.sd_vector()
    z = (draws.mean(0) - mu) / (sd / np.sqrt(20000))
    assert np.all(np.abs(z) < 4.5), z
    assert np.all(np.abs(draws.std(0) / sd - 1.0) < 0.03)


def test_gauss_markov_keeps_stationary_sd():
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 20 * 3600.0, 600.0)
    mu, sd = TABLE1.mean_vector(), TABLE1.sd_vector()
    paths = np.array([gauss_markov_path(mu + sd * rng.standard_normal(12), t, TABLE1, rng)
                      for _ in range(300)])
    np.testing.assert_allclose(paths[:, -1].std(0), sd, rtol=0.15)


def test_readings_follow_equation_two():
    rng = np.random.default_rng(2)
    tr = trajectory("circle", np.arange(0.0, 10.0))
    e0 = draw_errors(TABLE1, rng)
    r = simulate_readings(tr, e0, TABLE1, rng, accel_noise_sd=0.0, gyro_noise_sd=0.0,
                          drift=False)
    np.testing.assert_allclose(r.accel, (1 + e0[0:3]) * tr.f_b + e0[6:9])
    np.testing.assert_allclose(r.gyro, (1 + e0[3:6]) * tr.w_ib_b + e0[9:12])


def test_runs_are_reproducible_from_the_generator():
    m = SinsModel()
    a = make_run(m, "accel", np.random.default_rng(42))
    b = make_run(m, "accel", np.random.default_rng(42))
    c = make_run(m, "accel", np.random.default_rng(43))
    assert np.array_equal(a.y, b.y) and np.array_equal(a.x0, b.x0)
    assert not np.array_equal(a.y, c.y)


def test_bench_json_contract(capsys):
    assert cli.main(["bench", "--filters", "ekf,sckf", "--steps", "200", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"filters", "machine", "clock"}
    assert out["clock"] in ("wall", "cpu")
    assert set(out["filters"]) == {"ekf", "sckf"}
    for r in out["filters"].values():
        assert set(r) == {"median_ms", "p99_ms"}
        assert 0 < r["median_ms"] <= r["p99_ms"]


def test_bench_rejects_unknown_filter():
    with pytest.raises(SystemExit, match="unknown filter"):
        cli.main(["bench", "--filters", "nope", "--steps", "200"])


def test_bench_io_figures():
    from sinsd.bench.filters import format_io, run_io

    io = run_io(frames=4000, messages=500, latency_n=30, repeats=2)
    assert io["bridge_decode"]["frames_per_s"]["median"] > 0
    assert io["mavlink_parse"]["messages_per_s"]["signed"]["median"] > 0
    assert io["zenoh_pose_latency"]["received"] > 0
    text = format_io(io)
    assert "frames/s" in text and "p99" in text
