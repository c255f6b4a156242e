"""End to end over CAN: ``sinsd sim --pty`` (slcan on a pty) in one process, ``sinsd run`` in
another, a Zenoh subscriber here. Then ``sinsd replay`` of the daemon's own recording must
give the live run's estimates bit for bit."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sinsd.publish.payloads import TOPICS
from tests.e2e.procs import (
    Notify,
    Subscriber,
    start_daemon,
    start_pty_sim,
    toml_config,
    wait_for,
)

SIM_S = 5.0


def _stale_after_running(states: list[str]) -> bool:
    return "RUNNING" in states and "STALE" in states[states.index("RUNNING"):]


def can_config(sub: Subscriber, pty: str, record_dir: str) -> str:
    imu = f"""
[imu]
source = "can"
[imu.can]
interface = "slcan"
channel = "{pty}"
bitrate = 1000000
"""
    gnss = '[gnss]\nsource = "config"\n'
    return toml_config(zenoh_connect=sub.endpoint, imu=imu, gnss=gnss,
                       record=f'path = "{record_dir}"', vehicle="e2ecan")


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("can")
    sub = Subscriber("sinsd/e2ecan")
    notify = Notify()
    sim, pty = start_pty_sim(tmp, "--scenario", "static", "--seed", "3",
                             "--duration", str(SIM_S))
    d = start_daemon(tmp, can_config(sub, pty, str(tmp / "rec")), "--estimates",
                     str(tmp / "live.jsonl"), notify=notify)
    try:
        assert wait_for(lambda: notify.has("READY=1") or not d.alive(), 30), d.stderr
        # the last full epoch closes at SIM_S - 0.2 (the one ending at SIM_S stays open);
        # once it is out the stream has been delivered: stop the simulator
        assert wait_for(lambda: any(p["t"] >= SIM_S - 0.21 for p in sub.of("pose")), 60), \
            d.stderr[-3000:]
        sim.stop()
        # the daemon sees the sensor stop: STALE after the 2 s timeout, still alive
        # (a STALE before the first RUNNING — samples late at start — does not count)
        assert wait_for(lambda: _stale_after_running([h["state"] for h in sub.of("health")]),
                        10)
        status = sub.query_status()
        assert d.alive()
        rc, took = d.stop()
        yield {"sub": sub, "tmp": tmp, "rc": rc, "took": took, "daemon": d, "notify": notify,
               "status": status}
    finally:
        d.close()
        sim.close()
        sub.close()
        notify.close()


def test_payloads_on_every_key_with_valid_schemas(live_run):
    from sinsd.publish.payloads import parse_payload

    sub = live_run["sub"]
    assert sub.of("innovations") == []  # no aiding: gnss.source = "config"
    for key, model in TOPICS.items():
        if key == "innovations":
            continue
        got = sub.of(key)
        assert len(got) >= 10, (key, len(got), live_run["daemon"].stderr[-2000:])
        for d in got:
            assert isinstance(parse_payload(json.dumps(d)), model)
            assert d["filter"] == "sckf"
    assert live_run["status"] is not None and live_run["status"]["pose"] is not None
    assert live_run["rc"] == 0 and live_run["took"] < 2.0
    assert live_run["notify"].has("STOPPING=1")


def test_pose_error_against_truth_inside_3_sigma(live_run):
    from sinsd.sim.truth import trajectory

    poses = [p for p in live_run["sub"].of("pose") if p["valid"]]
    assert len(poses) >= 10
    t = np.array([p["t"] for p in poses])
    truth = trajectory("static", t)
    r = np.array([p["position_ned_m"] for p in poses])
    sd = np.array([p["position_sigma_m"] for p in poses])
    v = np.array([p["velocity_ned_mps"] for p in poses])
    vsd = np.array([p["velocity_sigma_mps"] for p in poses])
    assert (np.abs(r - truth.r_ned) < 3 * sd).all()
    assert (np.abs(v - truth.v_ned) < 3 * vsd).all()
    assert all(abs(e) < 3.0 for p in poses for e in p["euler_deg"])


def test_health_running_and_counters(live_run):
    hs = live_run["sub"].of("health")
    states = [h["state"] for h in hs]
    assert _stale_after_running(states) and states[-1] == "STALE"
    c = hs[-1]["counters"]
    assert c["imu.can.samples"] > 0.9 * 819.2 * (SIM_S - 1)
    assert c["imu.can.received"] >= 2 * c["imu.can.samples"]
    timing = live_run["sub"].of("timing")
    assert all(0 <= t["latency_ms"] < 1000 and t["budget_ms"] == 200.0 for t in timing)
    assert all(t["samples"] in (163, 164) for t in timing[1:])


def test_replay_equals_live_bit_for_bit(live_run, tmp_path):
    tmp = live_run["tmp"]
    logs = sorted((tmp / "rec").glob("*.blf"))
    assert len(logs) == 1 and logs[0].stat().st_size > 0
    live = [json.loads(line) for line in (tmp / "live.jsonl").read_text().splitlines()]
    sub = Subscriber("sinsd/e2ecan")
    try:
        d = start_daemon(tmp_path, can_config(sub, "unused", str(tmp_path / "no")),
                         str(logs[0]), "--speed", "max", "--estimates",
                         str(tmp_path / "replay.jsonl"), command="replay", name="replay")
        assert d.p.wait(60) == 0, d.stderr
        d.close()
    finally:
        sub.close()
    replay = [json.loads(line) for line in (tmp_path / "replay.jsonl").read_text().splitlines()]
    assert len(live) >= 10 and len(replay) == len(live)
    for a, b in zip(live, replay, strict=True):
        assert (a["epoch"], a["t"], a["filter"]) == (b["epoch"], b["t"], b["filter"])
        assert a["x"] == b["x"] and a["P"] == b["P"]  # exact floats, not approximately
    assert not (tmp_path / "no").exists()  # a replay records nothing
