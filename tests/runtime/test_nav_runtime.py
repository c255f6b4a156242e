"""The runtime with the nav model: dead reckoning on the simulated bridge stays on the truth,
the belief's time follows the samples, epochs without samples hold, the guard and the
fallback run on the 21-dim tangent covariance, model changes at reload re-initialise, and
replays are bit-identical."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sinsd.earth import DEFAULT_ORIGIN
from sinsd.models.nav import ned_covariance
from sinsd.runtime import DEGRADED, RUNNING, InitialConditions, Reason, Runtime, Settings
from sinsd.runtime.pipeline import takes_inputs
from sinsd.sensors import SensorErrors
from sinsd.sim.bridge import SimSource
from sinsd.sim.truth import trajectory
from tests.runtime.fakes import FakeClock, SlowFilter, samples

# Near-ideal sensor: no scale or bias errors; white noise at the ADIS16354's quantisation.
IDEAL = SensorErrors(accel_noise_sd=1.3e-3, gyro_noise_sd=4e-4, accel_scale_mean=0.0,
                     gyro_scale_mean=0.0, accel_bias_mean=0.0, gyro_bias_mean=0.0,
                     accel_scale_sd=1e-6, gyro_scale_sd=1e-6, accel_bias_sd=1e-5,
                     gyro_bias_sd=1e-6)


def _sim_items(scenario: str, seconds: float) -> tuple[list[list], SimSource]:
    src = SimSource(scenario=scenario, seed=1, speed=None, duration_s=seconds, sensor=IDEAL,
                    gnss=False, via="direct", lat0_deg=DEFAULT_ORIGIN.lat_deg,
                    lon0_deg=DEFAULT_ORIGIN.lon_deg, h0_m=DEFAULT_ORIGIN.alt_m)
    src.open()
    polls = []
    while not src.eof:
        polls.append(src.poll())
    src.close()
    return polls, src


def _truth_settings(scenario: str, **kw) -> Settings:
    tr = trajectory(scenario, np.array([0.0]))
    ic = InitialConditions(*DEFAULT_ORIGIN, tuple(tr.v_ned[0]), tuple(tr.q[0]), (0.1,) * 3,
                           (0.01,) * 3, (1e-3,) * 3)
    return Settings(**{"model": "nav", "config_ic": ic, "sensor": IDEAL, **kw})


def _run(settings: Settings, polls: list[list], **kw) -> list:
    clock = FakeClock()
    rt = Runtime(settings, clock=clock, **kw)
    outs = []
    for items in polls:
        clock.advance(0.01)
        outs += rt.feed(items, clock())
    return outs


@pytest.fixture(scope="module")
def copter():
    return _sim_items("copter", 20.5)


def test_nav_dead_reckons_the_copter_on_the_simulated_bridge(copter):
    polls, src = copter
    outs = _run(_truth_settings("copter"), polls)
    assert [o.epoch for o in outs] == list(range(20))
    assert all(o.state == RUNNING and o.model == "nav" for o in outs)
    # Without aiding the pose is trusted for deadreckon_timeout_s (10 s) from its start.
    t0 = outs[0].t - outs[0].t % 1.0
    assert [o.valid for o in outs] == [o.t - t0 <= 10.0 for o in outs]
    assert all(o.since_aided_s is None for o in outs)
    assert all(not o.updated and o.nis is None for o in outs)
    errs = []
    for o in outs:
        assert o.x.shape == (22,) and o.P.shape == (21, 21)
        assert o.t <= o.epoch + 1.0 and o.t > o.epoch + 1.0 - 2.0 / 819.2  # last sample
        tr = trajectory("copter", np.array([src.bridge.sim_time(o.t)]))
        errs.append(float(np.linalg.norm(o.x[:3] - tr.r_ned[0])))
        sd = np.sqrt(np.diagonal(o.P)[:3])
        assert (np.abs(o.x[:3] - tr.r_ned[0]) < 4 * sd + 0.01).all()
    assert max(errs) < 0.2, errs  # the copter flies ~100 m in these 20 s
    assert outs[-1].counters["updates"] == 0 and outs[-1].counters["steps"] == 20


def test_nav_replay_is_bit_identical(copter):
    polls, _ = copter
    polls = polls[:len(polls) // 4]
    a, b = _run(_truth_settings("copter"), polls), _run(_truth_settings("copter"), polls)
    assert len(a) == len(b) > 3
    for x, y in zip(a, b, strict=True):
        assert x.t == y.t and x.state == y.state
        assert np.array_equal(x.x, y.x) and np.array_equal(x.P, y.P)


def test_nav_holds_through_an_epoch_without_valid_samples_and_spans_the_hole():
    """Static samples at 100 Hz, those in [2, 3.3) s flagged: the epoch without a valid sample
    holds the estimate at the last valid sample's time; the next input starts there and the
    estimate stays at rest."""
    ss = [replace(s, flags=frozenset({"alarm"})) if 2.0 <= s.t_s < 3.3 else s
          for s in samples(0.0, 6.0)]
    clock = FakeClock()
    rt = Runtime(Settings(model="nav", rate_hz=1.0, kind="ekf"), clock=clock)
    outs = []
    for i in range(0, len(ss), 20):
        clock.advance(0.2)
        outs += rt.feed(ss[i:i + 20], clock())
    by = {o.epoch: o for o in outs}
    assert by[0].state == RUNNING and by[1].state == RUNNING
    assert by[2].state == DEGRADED and Reason.NO_SAMPLES in by[2].degraded
    assert by[2].t == by[1].t == pytest.approx(1.99)  # held at the last valid sample
    np.testing.assert_array_equal(by[2].x, by[1].x)
    assert by[3].samples == 70 and by[3].t == pytest.approx(3.99)
    assert by[4].state == RUNNING
    assert np.linalg.norm(by[4].x[:3]) < 0.5 and np.linalg.norm(by[4].x[3:6]) < 0.1


def _slow_factory(clock, **kw):
    made: list[SlowFilter] = []

    def factory(name, model, settings):
        f = SlowFilter(name, model, clock, **(kw if not made else {}))
        made.append(f)
        return f

    return factory, made


def test_nav_guard_reinitialises_with_the_tangent_covariance():
    clock = FakeClock()
    factory, _ = _slow_factory(clock, break_at={1: "nan", 3: "raise"})
    rt = Runtime(Settings(model="nav", rate_hz=2.0), clock=clock, filter_factory=factory)
    outs = []
    ss = samples(0.0, 4.1)
    for i in range(0, len(ss), 25):
        clock.advance(0.25)
        outs += rt.feed(ss[i:i + 25], clock())
    bad = [o for o in outs if Reason.REINIT in o.degraded]
    assert len(bad) == 2 and not any(o.valid for o in bad)
    c = outs[-1].counters
    assert (c["reinits.nonfinite_mean"], c["reinits.filter_error"]) == (1, 1)
    assert all(o.P.shape == (21, 21) and np.isfinite(o.x).all() for o in outs)
    assert outs[-1].state == RUNNING


def test_nav_overrun_falls_back_with_the_same_model():
    clock = FakeClock()
    factory, made = _slow_factory(clock, step_s=0.5)
    s = Settings(model="nav", rate_hz=2.0, kind="ukf", on_overrun="fallback", fallback="ekf",
                 budget_ms=100.0)
    rt = Runtime(s, clock=clock, filter_factory=factory)
    outs = []
    ss = samples(0.0, 3.1)
    for i in range(0, len(ss), 25):
        clock.advance(0.25)
        outs += rt.feed(ss[i:i + 25], clock())
    assert [f.name for f in made] == ["ukf", "ekf"]
    assert outs[-1].filter == "ekf" and outs[-1].counters["fallbacks"] == 1
    assert outs[-1].state == RUNNING and outs[-1].P.shape == (21, 21)


def test_model_change_at_reload_reinitialises_at_the_current_estimate():
    clock = FakeClock()
    s = Settings(model="paper", rate_hz=2.0)
    rt = Runtime(s, clock=clock)
    outs = []
    ss = samples(0.0, 5.1)

    def feed(a, b):
        for i in range(a, b, 25):
            clock.advance(0.25)
            outs.extend(rt.feed(ss[i:i + 25], clock()))

    feed(0, 200)
    before = outs[-1]
    assert before.model == "paper" and before.x.shape == (28,)
    rt.reconfigure(replace(s, model="nav"))
    feed(200, len(ss))
    after = [o for o in outs if o.model == "nav" and o.x is not None]
    assert after and after[-1].x.shape == (22,) and after[-1].state == RUNNING
    assert outs[-1].counters["init"] == 2 and outs[-1].origin == before.origin
    np.testing.assert_allclose(after[0].x[6:10], before.x[6:10], atol=1e-3)
    np.testing.assert_allclose(after[0].x[:3], before.x[:3], atol=0.05)
    sd0 = np.sqrt(np.diagonal(ned_covariance(after[0].x, after[0].P))[:3])  # NED, as carried
    np.testing.assert_allclose(sd0, np.sqrt(np.diagonal(before.P)[:3]), rtol=0.05)


def test_model_and_filter_are_validated():
    with pytest.raises(ValueError, match=r"filter\.model must be one of paper, nav"):
        Settings(model="ins")
    # Every filter kind takes the nav model's input (the particle filters too).
    assert all(takes_inputs(k) for k in ("ekf", "ukf", "ckf", "sckf", "pf", "mpf"))
    assert Settings(model="nav", kind="pf").kind == "pf"
    assert Settings(model="nav", on_overrun="fallback", fallback="mpf").fallback == "mpf"
    assert Settings(model="paper", kind="pf").kind == "pf"
    assert Settings().model == "nav"
