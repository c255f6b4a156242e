"""End to end: ``sinsd replay --speed max`` of the real PX4 ULog as a process, configured
like ``config/replay-minimal.toml`` (only ``[vehicle]`` and ``[zenoh]``), publishing to a
Zenoh subscriber here over loopback (explicit endpoints, scouting off)."""

from __future__ import annotations

import math

import pytest

from drivers.logformat import AutopilotLogSource
from tests.conftest import real_log
from tests.e2e.procs import Proc, Subscriber, wait_for

PX4 = "px4_pixhawk6c_quad_62s.ulg"


@pytest.mark.realdata
def test_replay_of_a_ulog_publishes_boot_time_poses(real_logs, tmp_path):
    path = real_log(real_logs, PX4)
    sub = Subscriber("sinsd/e2erep")
    cfg = tmp_path / "minimal.toml"
    cfg.write_text(f'[vehicle]\nid = "e2erep"\n\n[zenoh]\nlisten = []\n'
                   f'connect = ["{sub.endpoint}"]\n')
    d = Proc(["-m", "sinsd.cli", "replay", "--config", str(cfg), "--speed", "max",
              "--duration", "20", str(path)], tmp=tmp_path, name="replay")
    try:
        assert wait_for(lambda: not d.alive(), 40), d.stderr[-3000:]
        assert d.p.returncode == 0, d.stderr[-3000:]
        assert wait_for(lambda: len(sub.of("health")) > 0, 5)
    finally:
        d.close()
        sub.close()
    poses = sub.of("pose")
    assert len(poses) >= 20, d.stderr[-3000:]  # the publisher drops when its queue is full
    t = [p["t"] for p in poses]
    src = AutopilotLogSource(path=path)
    src.open()
    assert src.first_t_s <= min(t) and max(t) <= src.last_t_s + 1.0  # PX4's boot time, s
    assert all(math.isfinite(v) for p in poses for v in (*p["position_ned_m"], p["lat_deg"]))
    states = {h["state"] for h in sub.of("health")}
    assert states & {"RUNNING", "DEGRADED"} and "STALE" not in states
    c = sub.of("health")[-1]["counters"]
    rejected = sum(v for k, v in c.items() if k.startswith("imu.autopilot_log.rejected."))
    assert c["imu.autopilot_log.received"] == (c["imu.autopilot_log.accepted"]
                                               + c["imu.autopilot_log.ignored"] + rejected)
    err = d.stderr
    assert "format = PX4 ULog" in err and "IMU = sensor_combined[0]" in err
    assert "attitude from the input's attitude priors" in err
