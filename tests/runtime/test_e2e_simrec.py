"""``sinsd run`` on the in-process simulated bridge with ``[record]``: the frames are logged,
and ``sinsd replay`` of that log gives the live run's estimates bit for bit."""

from __future__ import annotations

import json

from tests.runtime.procs import Subscriber, start_daemon, toml_config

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
GNSS = '[gnss]\nsource = "config"\n'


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
    assert not (tmp_path / "no").exists()
