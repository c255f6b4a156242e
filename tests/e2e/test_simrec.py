"""``sinsd run`` on the in-process simulated bridge with ``[record]``: the frames are logged,
and ``sinsd replay`` of that log gives the live run's estimates bit for bit."""

from __future__ import annotations

import json

import numpy as np

from tests.e2e.procs import Subscriber, start_daemon, toml_config

IMU = """
[imu]
source = "sim"
[imu.can]
interface = "virtual"
channel = "sinsd-simrec"
[imu.sim]
scenario = "circle"
seed = 11
realtime = true
"""
# A replay given a GNSS log fuses its fixes; these synthetic ones are trusted at once.
GNSS = '[gnss]\nsource = "config"\ncheck_pass_s = 0.0\n'


def test_simulated_bridge_is_recorded_and_replays_bit_for_bit(tmp_path):
    sub = Subscriber("sinsd/simrec")
    try:
        cfg = toml_config(zenoh_connect=sub.endpoint, imu=IMU, gnss=GNSS,
                          record=f'path = "{tmp_path / "rec"}"', vehicle="simrec")
        d = start_daemon(tmp_path, cfg, "--duration", "4", "--estimates",
                         str(tmp_path / "live.jsonl"), name="live")
        assert d.p.wait(60) == 0, d.stderr
        d.close()
        logs = sorted((tmp_path / "rec").glob("*-imu.blf"))
        assert len(logs) == 1 and logs[0].stat().st_size > 0
        cfg = toml_config(zenoh_connect=sub.endpoint, imu=IMU, gnss=GNSS,
                          record=f'path = "{tmp_path / "no"}"', vehicle="simrec")
        r = start_daemon(tmp_path, cfg, str(logs[0]), "--speed", "max", "--estimates",
                         str(tmp_path / "replay.jsonl"), command="replay", name="replay")
        assert r.p.wait(60) == 0, r.stderr
        r.close()
    finally:
        sub.close()
    live = [json.loads(s) for s in (tmp_path / "live.jsonl").read_text().splitlines()]
    replay = [json.loads(s) for s in (tmp_path / "replay.jsonl").read_text().splitlines()]
    assert len(live) >= 10
    # the replay may close the epoch the live run was in when it stopped
    assert len(live) <= len(replay) <= len(live) + 1
    for a, b in zip(live, replay, strict=False):
        assert (a["epoch"], a["t"], a["filter"]) == (b["epoch"], b["t"], b["filter"])
        assert a["x"] == b["x"] and a["P"] == b["P"]  # exact floats
    last = live[-1]
    assert last["model"] == "nav"  # the default; its record also has the NED covariance
    n = int(np.sqrt(len(last["P"])))
    P, Pn = np.reshape(last["P"], (n, n)), np.reshape(last["P_ned"], (n, n))
    np.testing.assert_allclose(np.trace(Pn[:3, :3]), np.trace(P[:3, :3]), rtol=1e-9)
    np.testing.assert_allclose(Pn[6:, 6:], P[6:, 6:])
    assert not (tmp_path / "no").exists()


def test_replay_of_split_links_initialises_from_the_gnss_log(tmp_path):
    """``sinsd replay IMU.blf --gnss GNSS.tlog``: the daemon waits in WAIT_INIT until the
    first good fix of the GNSS log (merged by recorded time), initialises from it, and two
    replays give the same estimates bit for bit."""
    import subprocess

    import can

    from drivers.mavlink import mavlink
    from drivers.tlog import TlogWriter
    from tests.conftest import PYTHON

    imu_log = tmp_path / "imu.blf"
    subprocess.run([PYTHON, "-m", "sinsd.cli.sim", "--scenario", "static", "--seed", "5",
                    "--duration", "6", "--out", str(imu_log)], check=True, timeout=120,
                   capture_output=True)
    with can.LogReader(str(imu_log)) as r:
        t0 = next(iter(r)).timestamp
    mav = mavlink.MAVLink(None, 1, 1)
    gnss_log = tmp_path / "gnss.tlog"
    with TlogWriter(gnss_log) as w:
        for k, dt in enumerate((1.5, 2.5, 3.5)):
            gps = mavlink.MAVLink_gps_raw_int_message(
                int(dt * 1e6), 3, 564700000, 849500000, 150_000, 120, 180, 0, 0, 10,
                h_acc=1500, v_acc=2500, vel_acc=100)
            w.write(bytes(gps.pack(mav)), t_s=t0 + dt)
            w.write(bytes(mavlink.MAVLink_scaled_imu_message(
                k, 0, 0, -1000, 0, 0, 0, 0, 0, 0, 0).pack(mav)), t_s=t0 + dt)
    sub = Subscriber("sinsd/split")
    runs = []
    try:
        for name in ("a", "b", "plain"):
            cfg = toml_config(zenoh_connect=sub.endpoint, imu=IMU, gnss=GNSS, vehicle="split")
            extra = () if name == "plain" else ("--gnss", str(gnss_log))
            d = start_daemon(tmp_path, cfg, str(imu_log), *extra, "--speed", "max",
                             "--estimates", str(tmp_path / f"{name}.jsonl"),
                             command="replay", name=name)
            assert d.p.wait(60) == 0, d.stderr
            d.close()
            runs.append([json.loads(s) for s in
                         (tmp_path / f"{name}.jsonl").read_text().splitlines()])
    finally:
        sub.close()
    a, b, plain = runs
    assert a == b  # deterministic, exact floats
    assert plain[0]["t"] < 0.5  # [gnss.config]: running from the first epoch
    # waited for the first fix: received at 1.5 s, measured gnss.delay_s (0.11 s) earlier,
    # published at the end of the 5-Hz epoch that holds that time
    assert 1.5 - 0.11 - 0.2 <= a[0]["t"] <= 2.0
    assert a[0]["P"][0] < plain[0]["P"][0]  # position σ from the fix's 1.5 m, not 3 m
