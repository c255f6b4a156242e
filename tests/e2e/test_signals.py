"""Signals end to end on the in-process simulated bridge: READY/WATCHDOG, SIGHUP with a bad
config (kept running on the old one), SIGHUP with a good one (applied), SIGTERM mid-run
(STOPPING=1, exit 0 within 2 s)."""

from __future__ import annotations

import signal

from tests.e2e.procs import Notify, Subscriber, start_daemon, toml_config, wait_for

IMU = """
[imu]
source = "sim"
[imu.can]
interface = "virtual"
channel = "sig-test"
[imu.sim]
scenario = "circle"
realtime = true
"""
GNSS = """
[gnss]
source = "config"
[gnss.config]
velocity_ned_mps = [6.666666666666667, 0.0, 0.0]
"""


def test_reload_bad_then_good_then_sigterm(tmp_path):
    sub = Subscriber("sinsd/e2esig")
    notify = Notify()
    good = toml_config(zenoh_connect=sub.endpoint, imu=IMU, gnss=GNSS, vehicle="e2esig")
    d = start_daemon(tmp_path, good, notify=notify, extra_env={"WATCHDOG_USEC": "1000000"})
    cfg_path = tmp_path / "daemon.toml"
    try:
        assert wait_for(lambda: notify.has("READY=1") or not d.alive(), 30), d.stderr
        assert wait_for(lambda: notify.has("WATCHDOG=1"), 20), d.stderr
        assert wait_for(lambda: len(sub.of("timing")) >= 3, 20)

        # a bad file: rejected, the daemon keeps running on the old configuration
        cfg_path.write_text(good.replace('kind = "sckf"', 'kind = "kalman"'))
        mark = len(notify.messages)
        d.signal(signal.SIGHUP)
        assert wait_for(lambda: notify.index("RELOADING=1", mark) >= 0, 10)
        reloading = notify.index("RELOADING=1", mark)
        assert wait_for(lambda: notify.has("READY=1", after=reloading + 1), 10)
        assert wait_for(lambda: sub.of("health")[-1]["counters"].get("reloads.failed") == 1, 10)
        assert "filter.kind" in d.stderr and "keeping the running configuration" in d.stderr
        n = len(sub.of("timing"))
        assert wait_for(lambda: len(sub.of("timing")) >= n + 3, 10)
        assert all(t["budget_ms"] == 200.0 and t["filter"] == "sckf" for t in sub.of("timing"))
        assert d.alive()

        # a good file: applied without a restart, the estimate carries on
        cfg_path.write_text(good.replace("budget_ms = 200.0", "budget_ms = 150.0"))
        d.signal(signal.SIGHUP)
        assert wait_for(lambda: sub.of("timing")[-1]["budget_ms"] == 150.0, 10)
        assert wait_for(lambda: sub.of("health")[-1]["counters"].get("reloads.ok") == 1, 5)
        epochs = [p["epoch"] for p in sub.of("pose")]
        assert epochs == sorted(epochs) and len(set(epochs)) == len(epochs)

        rc, took = d.stop()
        assert rc == 0 and took < 2.0, d.stderr[-2000:]
        assert notify.has("STOPPING=1")
        assert "Traceback" not in d.stderr
        lines = [x for x in d.stdout.splitlines() if x.startswith("epoch")]
        assert len(lines) >= 5  # one status line per epoch: state, filter, position, σ, step
        assert all(" sckf " in x and "pos N" in x and "σ" in x and " ms" in x for x in lines)
    finally:
        d.close()
        sub.close()
        notify.close()
