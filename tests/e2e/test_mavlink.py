"""End to end over MAVLink on UDP loopback: ``sinsd sim --mavlink`` (HIGHRES_IMU, GPS_RAW_INT,
GPS_INPUT, ATTITUDE_QUATERNION) -> ``sinsd run`` (IMU and GNSS initial conditions from the
same link) -> a Zenoh subscriber here. Midway the test sprays garbage datagrams at the
daemon's port: they are counted, and the daemon keeps going."""

from __future__ import annotations

import json
import math
import os
import socket

import numpy as np
import pytest

from sinsd.earth import DEFAULT_ORIGIN
from sinsd.publish.payloads import TOPICS
from tests.e2e.procs import (
    Notify,
    Proc,
    Subscriber,
    free_port,
    start_daemon,
    toml_config,
    wait_for,
)

SIM_S = 7.0
BOOT_OFFSET_S = 10.0  # SimMavlink's time since boot at sim time 0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mav")
    port = free_port(socket.SOCK_DGRAM)
    url = f"udpin:127.0.0.1:{port}"
    sub = Subscriber("sinsd/e2emav")
    notify = Notify()
    imu = f'[imu]\nsource = "mavlink"\n[imu.mavlink]\nurl = "{url}"\n'
    # The simulated receiver is trusted from its first fix (no 10-s pass before aiding).
    gnss = (f'[gnss]\nsource = "mavlink"\nmin_accuracy_m = 3.0\ncheck_pass_s = 0.0\n'
            f'[gnss.mavlink]\nurl = "{url}"\n')
    cfg = toml_config(zenoh_connect=sub.endpoint, imu=imu, gnss=gnss, vehicle="e2emav",
                      record=f'path = "{tmp / "rec"}"')
    d = start_daemon(tmp, cfg, "--estimates", str(tmp / "live.jsonl"), notify=notify)
    sim = None
    try:
        assert wait_for(lambda: notify.has("READY=1") or not d.alive(), 30), d.stderr
        sim = Proc(["-m", "sinsd.cli.sim", "--mavlink", f"udpout:127.0.0.1:{port}",
                    "--scenario", "static", "--imu-message", "HIGHRES_IMU", "--imu-rate", "100",
                    "--gnss-rate", "5", "--duration", str(SIM_S), "--speed", "1"],
                   tmp=tmp, name="sim")
        assert wait_for(lambda: len(sub.of("pose")) >= 12, 40), d.stderr[-3000:]
        n_before = len(sub.of("pose"))
        rng = np.random.default_rng(0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for i in range(40):
                junk = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
                if i % 4 == 0:
                    junk = b"\xfd" + junk  # a false MAVLink 2 start
                s.sendto(junk, ("127.0.0.1", port))
            s.sendto(os.urandom(2000), ("127.0.0.1", port))
        assert wait_for(lambda: len(sub.of("pose")) >= n_before + 8, 30), d.stderr[-3000:]
        assert d.alive()
        rc, took = d.stop()
        yield {"sub": sub, "rc": rc, "took": took, "daemon": d, "n_before": n_before,
               "tmp": tmp, "config": cfg}
    finally:
        d.close()
        if sim is not None:
            sim.close()
        sub.close()
        notify.close()


def test_payloads_on_every_key_with_valid_schemas(run):
    from sinsd.publish.payloads import parse_payload

    for key, model in TOPICS.items():
        got = run["sub"].of(key)
        assert len(got) >= 10, (key, len(got))
        for d in got:
            assert isinstance(parse_payload(json.dumps(d)), model)
    assert run["rc"] == 0 and run["took"] < 2.0


def test_initialised_from_gnss_and_pose_inside_3_sigma_of_truth(run):
    from sinsd.earth import geodetic_to_ned
    from sinsd.sim.truth import trajectory

    hs = run["sub"].of("health")
    assert hs[-1]["counters"]["gnss.fixes"] > 0 and hs[-1]["counters"]["attitude.priors"] > 0
    poses = [p for p in run["sub"].of("pose") if p["valid"]]
    assert len(poses) >= 10
    t_sim = np.array([p["t"] for p in poses]) - BOOT_OFFSET_S
    truth = trajectory("static", t_sim)
    lat0, lon0 = math.radians(DEFAULT_ORIGIN.lat_deg), math.radians(DEFAULT_ORIGIN.lon_deg)
    for p, r_true in zip(poses, truth.r_ned, strict=True):
        r = geodetic_to_ned(math.radians(p["lat_deg"]), math.radians(p["lon_deg"]),
                            p["alt_m"], lat0, lon0, 150.0)
        sd = np.asarray(p["position_sigma_m"])
        assert (np.abs(r - r_true) < 3 * sd).all(), (p["t"], r, r_true, sd)
        # the NED origin is the initial fix, not the simulator's origin
        assert p["position_sigma_m"][0] < 5.0
    assert all(abs(e) < 6.0 for p in poses for e in p["euler_deg"][:2])


def test_garbage_datagrams_are_counted_and_the_daemon_keeps_running(run):
    hs = run["sub"].of("health")
    c = hs[-1]["counters"]
    assert c["imu.mavlink.rejected.bad_data"] > 0
    assert len(run["sub"].of("pose")) >= run["n_before"] + 8
    # the epoch that saw them is DEGRADED (counted: a single payload may be dropped by Zenoh
    # under load, a counter is monotonic)
    assert c["degraded.source_rejections"] >= 1


def test_replay_of_the_recorded_tlog_equals_live_bit_for_bit(run, tmp_path):
    """The recorder keeps every well-framed packet (not the garbage), GNSS and attitude
    included: replaying the .tlog initialises and steps exactly as the live run did."""
    tmp = run["tmp"]
    logs = sorted((tmp / "rec").glob("*.tlog"))
    assert len(logs) == 1
    live = [json.loads(x) for x in (tmp / "live.jsonl").read_text().splitlines()]
    d = start_daemon(tmp_path, run["config"], str(logs[0]), "--speed", "max", "--estimates",
                     str(tmp_path / "replay.jsonl"), command="replay", name="replay")
    assert d.p.wait(60) == 0, d.stderr
    d.close()
    replay = [json.loads(x) for x in (tmp_path / "replay.jsonl").read_text().splitlines()]
    assert len(live) >= 10 and len(replay) == len(live)
    for a, b in zip(live, replay, strict=True):
        assert (a["epoch"], a["t"]) == (b["epoch"], b["t"])
        assert a["x"] == b["x"] and a["P"] == b["P"]
