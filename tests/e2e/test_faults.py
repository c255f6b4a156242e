"""Faults end to end: bad CAN frames of every kind the bridge can send over slcan, a 5-s
sensor dropout and a budget too small for the filter. The daemon keeps running; counters,
states and the fallback show each fault."""

from __future__ import annotations

import numpy as np
import pytest

from tests.e2e.procs import (
    Notify,
    Subscriber,
    start_daemon,
    start_pty_sim,
    toml_config,
    wait_for,
)

SIM_S = 10.0
DROPOUT = (2.0, 7.0)
FAULTS = ("crc=0.004,dlc=0.004,stale=0.004,alarm=0.002,drop_half=0.004,unknown_id=0.004,"
          f"dropout={DROPOUT[0]}:{DROPOUT[1]}")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("faults")
    sub = Subscriber("sinsd/e2efault")
    notify = Notify()
    sim, pty = start_pty_sim(tmp, "--scenario", "static", "--seed", "5", "--duration",
                             str(SIM_S), "--faults", FAULTS)
    # the block-reading slcan bus (the CAN test uses python-can's own)
    imu = f'[imu]\nsource = "can"\n[imu.can]\ninterface = "sinsd_slcan"\nchannel = "{pty}"\n'
    cfg = toml_config(zenoh_connect=sub.endpoint, imu=imu, vehicle="e2efault",
                      filter_='on_overrun = "fallback"\nfallback = "ekf"\n',
                      runtime="stale_timeout_s = 2.0\n").replace("budget_ms = 200.0",
                                                                 "budget_ms = 0.01")
    d = start_daemon(tmp, cfg, notify=notify, extra_env={"WATCHDOG_USEC": "400000"})
    try:
        assert wait_for(lambda: notify.has("READY=1") or not d.alive(), 30), d.stderr
        assert wait_for(lambda: any(p["t"] >= SIM_S - 0.41 for p in sub.of("pose")), 60), \
            d.stderr[-3000:]
        sim.stop()
        assert d.alive()
        rc, took = d.stop()
        yield {"sub": sub, "rc": rc, "took": took, "daemon": d, "notify": notify}
    finally:
        d.close()
        sim.close()
        sub.close()
        notify.close()


def _counters(run) -> dict[str, int]:
    return run["sub"].of("health")[-1]["counters"]


def test_bad_frames_of_every_kind_are_counted(run):
    c = _counters(run)
    for reason in ("crc", "dlc", "stale", "unknown_id"):
        assert c[f"imu.can.rejected.{reason}"] > 0, reason
    assert c["imu.can.rejected.unpaired"] + c["imu.can.rejected.partner_rejected"] > 0
    assert c["imu.can.flagged.alarm"] > 0 and c["rejected.flagged"] > 0  # EA-bit samples
    assert c["degraded.source_rejections"] > 0
    # every counter that exists is in health: the slcan bus's and the publisher's too
    assert c["imu.slcan.malformed"] >= 0
    assert c["publish.published"] > 0 and c["publish.dropped"] >= 0 and c["publish.errors"] >= 0
    assert run["rc"] == 0 and run["took"] < 2.0


def test_dropout_goes_stale_and_recovers(run):
    hs = run["sub"].of("health")
    states = [h["state"] for h in hs]
    # the dropout's STALE: the first after epochs have flowed (a STALE while the simulator
    # was still starting, before any epoch, is not the dropout)
    started = next(i for i, st in enumerate(states) if st in ("RUNNING", "DEGRADED"))
    first_stale = states.index("STALE", started)
    assert "DEGRADED" in states[:first_stale]
    after = [h for h in hs[first_stale:] if h["state"] != "STALE"]
    assert after, "no epoch after the dropout"
    c = _counters(run)
    startup_stale = int("STALE" in states[:started])  # the simulator was slow to start
    assert c["stale"] == 1 + startup_stale and c["recoveries"] == 1 + startup_stale
    assert c["gaps"] >= 1
    poses = [p for p in run["sub"].of("pose")]
    t = np.array([p["t"] for p in poses])
    assert not ((t > DROPOUT[0] + 0.21) & (t < DROPOUT[1])).any()  # nothing made up
    assert (t > DROPOUT[1]).sum() >= 10
    # the watchdog is fed from the epoch loop only: silent during the dropout
    wd = np.array(run["notify"].times_of("WATCHDOG=1"))
    assert wd.size >= 10 and np.diff(wd).max() > 2.5


def test_budget_too_small_falls_back_once(run):
    # Zenoh may drop a payload under load (the publisher never blocks): judge by epoch
    timing = run["sub"].of("timing")
    assert all(t["overrun"] for t in timing)
    assert all(t["filter"] == ("sckf" if t["epoch"] == 0 else "ekf") for t in timing)
    last = timing[-1]
    h = [h for h in run["sub"].of("health") if h["epoch"] == last["epoch"]][-1]
    assert last["overruns_total"] == h["counters"]["steps"]  # ekf overruns 10 µs too
    assert _counters(run)["fallbacks"] == 1
    assert all(p["filter"] == "ekf" for p in run["sub"].of("pose") if p["epoch"] > 0)
