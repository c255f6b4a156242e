"""The runtime with GNSS aiding on the simulated bridge (Table 1 errors, fixes at 5 Hz behind
a 0.11-s delay, the autopilot's attitude beside each): the filter starts once the receiver
is trusted, at the fix's measurement time, stays on the truth while
aided, says so honestly through an outage (DEGRADED gnss_outage, valid false after the
dead-reckoning timeout) and recovers."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from drivers.samples import AttitudePrior, GnssFix
from sinsd import quat
from sinsd.aiding.checks import GnssCheckLimits
from sinsd.aiding.fusion import AidingSettings
from sinsd.config import ConfigError, parse_config
from sinsd.earth import DEFAULT_ORIGIN
from sinsd.models.paper_span import SpanSinsModel
from sinsd.runtime import InitialConditions, Reason, Runtime, Settings
from sinsd.runtime.settings import settings_from_config
from sinsd.sensors import SensorErrors
from sinsd.sim.bridge import SimSource
from sinsd.sim.gnss import GnssSimSettings
from sinsd.sim.truth import trajectory
from tests.runtime.fakes import FakeClock

OUTAGE = (40.0, 70.0)
SECONDS = 85.0


@pytest.fixture(scope="module")
def flown():
    src = SimSource(scenario="copter", seed=4, speed=None, duration_s=SECONDS,
                    sensor=SensorErrors(), gnss=True, via="direct",
                    gnss_settings=GnssSimSettings(delay_s=0.11, outages=[OUTAGE]),
                    lat0_deg=DEFAULT_ORIGIN.lat_deg, lon0_deg=DEFAULT_ORIGIN.lon_deg,
                    h0_m=DEFAULT_ORIGIN.alt_m)
    tr0 = trajectory("copter", np.array([0.0]))
    ic = InitialConditions(*DEFAULT_ORIGIN, (0.0, 0.0, 0.0), tuple(tr0.q[0]), (3.0,) * 3,
                           (0.3,) * 3, (math.radians(2.0),) * 3)
    return _fly(src, ic, attitude=True)


def _fly(src: SimSource, ic: InitialConditions, *, attitude: bool, fix_map=None, **kw):
    """The runtime (nav, ekf, aiding; ``kw`` other settings) over the whole simulated
    stream; with ``attitude`` an autopilot's attitude (the truth's, σ 2°) beside each fix;
    ``fix_map`` rewrites each fix."""
    settings = Settings(**{"model": "nav", "kind": "ekf", "init_mode": "gnss",
                           "config_ic": ic, "aiding": AidingSettings(delay_s=0.11), **kw})
    clock = FakeClock()
    rt = Runtime(settings, clock=clock)
    src.open()
    outs = []
    while not src.eof:
        clock.advance(0.01)
        items = []
        for it in src.poll():
            if fix_map is not None and isinstance(it, GnssFix):
                it = fix_map(it)
            items.append(it)
            if attitude and isinstance(it, GnssFix):
                q = trajectory("copter", np.array([src.bridge.sim_time(it.t_s)])).q[0]
                items.append(AttitudePrior(it.t_s, q, math.radians(2.0)))
        outs += rt.feed(items, clock())
    outs += rt.flush()
    src.close()
    return outs, src, rt


def _errors(outs, src):
    rows = []
    for o in outs:
        if o.x is None:
            continue
        t_sim = src.bridge.sim_time(o.t)
        tr = trajectory("copter", np.array([t_sim]))
        # The origin is the first trusted fix; the truth's NED is about DEFAULT_ORIGIN.
        from sinsd.aiding.gnss import fix_to_ned

        off = fix_to_ned(*o.origin, tuple(DEFAULT_ORIGIN))
        err = o.x[:3] + off - tr.r_ned[0]
        rows.append((t_sim, float(np.linalg.norm(err[:2])), o))
    return rows


def test_starts_after_the_receiver_is_trusted_and_stays_on_the_truth(flown):
    outs, src, _ = flown
    rows = _errors(outs, src)
    t_start = rows[0][0]
    assert 9.0 <= t_start <= 12.0  # check_pass_s = 10 s of good fixes first
    assert all(o.state == "WAIT_INIT" for o in outs[: int(t_start) - 1])
    aided = [(t, e, o) for t, e, o in rows if t < OUTAGE[0] or t > OUTAGE[1] + 5.0]
    assert max(e for _, e, _ in aided) < 3.0
    assert all(o.valid and Reason.GNSS_OUTAGE not in o.degraded for _, _, o in aided)
    assert all(o.updated for _, _, o in aided[1:])  # the first is the initialisation


def test_an_honest_filter_is_not_flagged_overconfident(flown):
    outs, src, _ = flown
    rows = _errors(outs, src)
    ratios = [o.nis_ratio for t, _, o in rows if t < OUTAGE[0]]
    assert ratios[-1] is not None and max(r for r in ratios if r is not None) < 2.0
    assert all(Reason.OVERCONFIDENT not in o.degraded for _, _, o in rows)
    assert outs[-1].counters.get("degraded.overconfident", 0) == 0


def test_a_receiver_reporting_a_quarter_of_its_error_makes_the_epochs_overconfident():
    """Fixes 4 times noisier than the accuracy they report (6 m and 1.2 m/s said to be
    1.5 m and 0.3 m/s): the filter's innovation covariance is ~16 times too small, which the
    window's median NIS ratio shows as DEGRADED (overconfident)."""
    src = SimSource(scenario="copter", seed=7, speed=None, duration_s=45.0,
                    sensor=SensorErrors(), gnss=True, via="direct",
                    gnss_settings=GnssSimSettings(delay_s=0.11, h_sigma_m=6.0, v_sigma_m=6.0,
                                                  vel_sigma_mps=1.2),
                    lat0_deg=DEFAULT_ORIGIN.lat_deg, lon0_deg=DEFAULT_ORIGIN.lon_deg,
                    h0_m=DEFAULT_ORIGIN.alt_m)
    tr0 = trajectory("copter", np.array([0.0]))
    ic = InitialConditions(*DEFAULT_ORIGIN, (0.0, 0.0, 0.0), tuple(tr0.q[0]), (3.0,) * 3,
                           (0.3,) * 3, (math.radians(2.0),) * 3)

    def quarter(f: GnssFix) -> GnssFix:
        return replace(f, h_acc_m=f.h_acc_m / 4, v_acc_m=f.v_acc_m / 4,
                       vel_acc_mps=f.vel_acc_mps / 4)

    outs, src, _ = _fly(src, ic, attitude=True, fix_map=quarter,
                        aiding=AidingSettings(delay_s=0.11,
                                              checks=GnssCheckLimits(check_pass_s=2.0,
                                                                     max_h_acc_m=5.0)))
    late = [o for o in outs if o.x is not None and o.nis_ratio is not None][-10:]
    assert len(late) == 10
    assert all(o.nis_ratio > 4.0 and Reason.OVERCONFIDENT in o.degraded
               and o.state == "DEGRADED" for o in late), [o.nis_ratio for o in late]
    assert outs[-1].counters["degraded.overconfident"] >= 10


def test_outage_degrades_then_invalidates_then_recovers(flown):
    outs, src, rt = flown
    rows = _errors(outs, src)
    inside = [(t, o) for t, _, o in rows if OUTAGE[0] + 1.5 < t < OUTAGE[1]]
    assert inside and all(Reason.GNSS_OUTAGE in o.degraded for _, o in inside)
    # valid while the dead reckoning is younger than the timeout (10 s), then not
    for t, o in inside:
        assert o.since_aided_s is not None
        assert o.valid == (o.since_aided_s <= rt.settings.deadreckon_timeout_s), (t, o.valid)
    assert any(not o.valid for _, o in inside)
    back = [o for t, _, o in rows if t > OUTAGE[1] + 2.0]
    assert back and all(o.valid for o in back)
    c = outs[-1].counters
    assert c["aiding.fused.position"] > 200 and c["aiding.late"] == 0
    assert c["degraded.gnss_outage"] >= 25


@pytest.fixture(scope="module")
def aligned():
    """The same copter without any attitude source: the heading is unknown (σ 180°)."""
    src = SimSource(scenario="copter", seed=5, speed=None, duration_s=40.0,
                    sensor=SensorErrors(), gnss=True, via="direct",
                    gnss_settings=GnssSimSettings(delay_s=0.11),
                    lat0_deg=DEFAULT_ORIGIN.lat_deg, lon0_deg=DEFAULT_ORIGIN.lon_deg,
                    h0_m=DEFAULT_ORIGIN.alt_m)
    ic = InitialConditions(*DEFAULT_ORIGIN, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (3.0,) * 3,
                           (0.3,) * 3, (math.radians(5.0), math.radians(5.0), math.pi))
    return _fly(src, ic, attitude=False)


def test_unknown_heading_aligns_in_motion_then_runs_on_the_truth(aligned):
    outs, src, _ = aligned
    rows = _errors(outs, src)
    states = [o.state for _, _, o in rows]
    assert states[0] == "ALIGNING" and "RUNNING" in states
    first = states.index("RUNNING")
    assert all(s == "ALIGNING" for s in states[:first])
    assert all(not o.valid for _, _, o in rows[:first])  # never trusted while aligning
    t_run = rows[first][0]
    assert t_run - rows[0][0] < 10.0  # the copter's turns decide the heading within seconds
    settled = [(t, e) for t, e, o in rows if t > t_run + 3.0]
    assert settled and max(e for _, e in settled) < 3.0
    yaw_err = []
    for t, _, o in rows[first:]:
        q_true = trajectory("copter", np.array([t])).q[0]
        yaw_err.append(abs(math.degrees(float(np.asarray(
            quat.attitude_error(o.x[6:10], q_true))[2]))))
    assert max(yaw_err[3:]) < 5.0
    c = outs[-1].counters
    assert c["align.started"] == 1 and c["align.decided"] == 1


def test_paper_model_is_aided_in_the_runtime():
    """The paper model through the same runtime: started from the trusted fix, each epoch cut
    at the fixes (5 Hz), on the truth where its dead reckoning drifts (process noise for a
    manoeuvring copter; the receiver trusted after 2 s)."""
    src = SimSource(scenario="copter", seed=6, speed=None, duration_s=12.0,
                    sensor=SensorErrors(), gnss=True, via="direct",
                    gnss_settings=GnssSimSettings(delay_s=0.11),
                    lat0_deg=DEFAULT_ORIGIN.lat_deg, lon0_deg=DEFAULT_ORIGIN.lon_deg,
                    h0_m=DEFAULT_ORIGIN.alt_m)
    tr0 = trajectory("copter", np.array([0.0]))
    ic = InitialConditions(*DEFAULT_ORIGIN, (0.0, 0.0, 0.0), tuple(tr0.q[0]), (3.0,) * 3,
                           (0.3,) * 3, (math.radians(2.0),) * 3)
    outs, src, _ = _fly(src, ic, attitude=True, model="paper", q_accel=0.1, q_gyro=1e-3,
                        aiding=AidingSettings(delay_s=0.11,
                                              checks=GnssCheckLimits(check_pass_s=2.0)))
    rows = _errors(outs, src)
    assert rows and rows[0][0] < 4.0 and all(o.model == "paper" for _, _, o in rows)
    assert len(rows) >= 7
    assert max(e for _, e, _ in rows[1:]) < 3.0
    assert all(o.valid and o.updated for _, _, o in rows[1:])
    c = outs[-1].counters
    assert c["aiding.fused.position"] >= 5 * (len(rows) - 2) and c["aiding.late"] == 0


def test_the_paper_models_longest_span_comes_from_the_config():
    """With aiding the daemon's paper model is the span-mean form with the configured longest
    span; a bad value is refused, naming the key."""
    cfg = parse_config({"filter": {"model": "paper", "paper_max_span_s": 0.05},
                        "gnss": {"source": "sim"}})
    rt = Runtime(settings_from_config(cfg), clock=FakeClock())
    model = rt._make_model(None)
    assert isinstance(model, SpanSinsModel) and model.max_span_s == 0.05
    with pytest.raises(ConfigError, match=r"filter\.paper_max_span_s"):
        parse_config({"filter": {"paper_max_span_s": 0.0}})
