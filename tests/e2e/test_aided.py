"""End to end, aided, over two links with two clocks: ``sinsd sim --pty`` (the bridge's IMU
over slcan on a pty, stamped by the bridge's clock), a GNSS sender here (the simulated
receiver of the same copter, GPS_RAW_INT with h_acc/v_acc/vel_acc over MAVLink UDP on
loopback, stamped by an autopilot's boot clock 777 s apart) and ``sinsd run`` fusing them.
The daemon puts the fixes on the IMU's time base through the host's receive times; a 30-s
outage turns ``valid`` false after ``runtime.deadreckon_timeout_s`` and true again after it.

The sender paces itself on the simulator's clock (its ``streaming <t0>`` line) and sends, as an
autopilot streams them, a GLOBAL_POSITION_INT with the fix's NED velocity just before each
GPS_RAW_INT (GPS_RAW_INT alone carries no down velocity)."""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest

from sinsd.earth import DEFAULT_ORIGIN
from tests.e2e.procs import (
    Notify,
    Subscriber,
    free_port,
    start_daemon,
    start_pty_sim,
    wait_for,
)

PRE_S, OUTAGE_S, POST_S = 7.0, 30.0, 5.5  # aided after the start, the outage, aided after it
SPS = 204.8  # the bridge's rate (SMPL_PRD 0x07): a quarter of the default, for a loaded host
TIMEOUT_S = 5.0  # runtime.deadreckon_timeout_s
BOOT_S = 777.0  # the GNSS link's clock at sim time 0
DELAY_S = 0.11
GNSS_HZ = 2.0  # fixes, and epochs at the same rate: the daemon keeps up on a loaded host


class GnssSender(threading.Thread):
    """Fixes of the copter (2 Hz, 1.5 m / 0.1 m/s, ``DELAY_S`` behind) sent at their arrival
    times on the simulator's clock; ``time_usec`` = arrival + ``BOOT_S``. No fix measured
    inside ``outage`` (sim seconds, set once the daemon has started) is sent."""

    def __init__(self, port: int, t0: float) -> None:
        super().__init__(daemon=True)
        from drivers.mavlink import mavutil
        from sinsd.sim.gnss import GnssSim, GnssSimSettings
        from sinsd.sim.truth import trajectory

        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                               source_component=1)
        self.t0 = t0
        origin = tuple(DEFAULT_ORIGIN)
        self.sim = GnssSim(lambda t: trajectory("copter", t, lat0_rad=math.radians(origin[0]),
                                                h0_m=origin[2]),
                           origin, np.random.default_rng(8),
                           GnssSimSettings(rate_hz=GNSS_HZ, delay_s=DELAY_S))
        self.stop = threading.Event()
        self.sent = 0
        self.outage: tuple[float, float] | None = None

    def run(self) -> None:
        mav = self.conn.mav
        t = 0.0
        while not self.stop.is_set():
            t = time.monotonic() - self.t0
            for f in self.sim.fixes_until(t):
                out = self.outage
                if out is not None and out[0] <= f.t_s - DELAY_S < out[1]:
                    continue
                v = np.asarray(f.velocity_ned_mps)
                boot = f.t_s + BOOT_S
                mav.global_position_int_send(round(boot * 1e3), round(f.lat_deg * 1e7),
                                             round(f.lon_deg * 1e7), round(f.alt_m * 1e3), 0,
                                             *(round(c * 100) for c in v), 0)
                mav.gps_raw_int_send(
                    round(boot * 1e6), 3, round(f.lat_deg * 1e7), round(f.lon_deg * 1e7),
                    round(f.alt_m * 1e3), 120, 180, round(math.hypot(v[0], v[1]) * 100),
                    round(math.degrees(math.atan2(v[1], v[0])) % 360 * 100), 12,
                    alt_ellipsoid=round(f.alt_m * 1e3), h_acc=round(f.h_acc_m * 1e3),
                    v_acc=round(f.v_acc_m * 1e3), vel_acc=round(f.vel_acc_mps * 1e3))
                self.sent += 1
            time.sleep(0.01)


def _config(sub: Subscriber, pty: str, port: int) -> str:
    from sinsd import quat
    from sinsd.sim.truth import trajectory

    e = np.degrees(quat.to_euler(trajectory("copter", np.array([0.0])).q[0]))
    imu = f"""
[imu]
source = "can"
[imu.can]
interface = "slcan"
channel = "{pty}"
bitrate = 1000000
"""
    gnss = f"""
[gnss]
source = "mavlink"
delay_s = {DELAY_S}
min_accuracy_m = 3.0
check_pass_s = 0.0
[gnss.mavlink]
url = "udpin:127.0.0.1:{port}"
message = "GPS_RAW_INT"
[gnss.config]
euler_deg = [{e[0]:.4f}, {e[1]:.4f}, {e[2]:.4f}]
attitude_sigma_deg = 2.0
"""
    return f"""
[vehicle]
id = "e2eaid"
{imu}
{gnss}
[filter]
kind = "ekf"
rate_hz = {GNSS_HZ}
budget_ms = 400.0
on_overrun = "warn"
[sensor]
noise_rate_hz = {SPS}
[zenoh]
mode = "peer"
listen = []
connect = ["{sub.endpoint}"]
[runtime]
status_line = false
deadreckon_timeout_s = {TIMEOUT_S}
"""


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("aided")
    port = free_port(socket.SOCK_DGRAM)
    sub = Subscriber("sinsd/e2eaid")
    notify = Notify()
    sim, pty = start_pty_sim(tmp, "--scenario", "copter", "--seed", "5",
                             "--duration", "90", "--smpl-prd", "0x07")
    d = start_daemon(tmp, _config(sub, pty, port), notify=notify)
    sender = None
    try:
        assert wait_for(lambda: len(sim.stdout.splitlines()) >= 2 or not sim.alive(), 30), \
            (sim.stderr, d.stderr[-2000:])
        t0 = float(sim.stdout.splitlines()[1].split()[1])
        sender = GnssSender(port, t0)
        sender.start()
        # the outage starts PRE_S after the daemon's first pose: however long the start took
        # on a loaded host (the clocks' map settling), the flight is aided before it
        assert wait_for(lambda: sub.of("pose") or not d.alive(), 40), d.stderr[-3000:]
        a = sub.of("pose")[0]["t"] + PRE_S
        sender.outage = outage = (a, a + OUTAGE_S)
        assert wait_for(lambda: any(p["t"] >= outage[1] + POST_S for p in sub.of("pose"))
                        or not d.alive(), OUTAGE_S + POST_S + PRE_S + 30), d.stderr[-3000:]
        health = sub.of("health")
        rc, _ = d.stop()
        yield {"poses": sub.of("pose"), "health": health, "rc": rc, "daemon": d,
               "sent": sender.sent, "outage": outage}
    finally:
        if sender is not None:
            sender.stop.set()
            sender.join(2)
        d.close()
        sim.close()
        sub.close()
        notify.close()


def _errors(poses):
    from sinsd.aiding.gnss import fix_to_ned
    from sinsd.sim.truth import trajectory

    t = np.array([p["t"] for p in poses])  # the bridge's clock starts at sim time 0
    truth = trajectory("copter", t)
    r = np.array([fix_to_ned(p["lat_deg"], p["lon_deg"], p["alt_m"], tuple(DEFAULT_ORIGIN))
                  for p in poses])
    return t, np.linalg.norm(r - truth.r_ned, axis=1)


def test_aided_pose_stays_on_the_truth_and_valid(flight):
    poses, outage = flight["poses"], flight["outage"]
    assert flight["rc"] == 0 and flight["sent"] > GNSS_HZ * (PRE_S + POST_S)
    t, err = _errors(poses)
    # aided: from 3 s after the start (it starts from one fix, 1.5 m noise per axis, once
    # the two clocks are mapped) to the outage, and from 3 s after it (the first fixes pull
    # the dead-reckoned estimate back through the Kalman gain) to the end
    aided = ((t > t[0] + 3.0) & (t < outage[0])) | (t > outage[1] + 3.0)
    assert aided.sum() >= 8, (aided.sum(), flight["daemon"].stderr[-2000:])
    assert err[aided].max() <= 3.0, np.round(err[aided], 2)
    assert all(p["valid"] for p, a in zip(poses, aided, strict=True) if a)
    # dead reckoning through the outage: the error grows (tens of metres after 30 s with
    # Table 1 errors) inside the published σ
    inside = (t > outage[0]) & (t < outage[1])
    sd = np.array([np.linalg.norm(p["position_sigma_m"]) for p in poses])
    assert inside.sum() >= GNSS_HZ * 25 and (err[inside] < 3.0 * sd[inside]).all()


def test_outage_invalidates_after_the_timeout_and_recovers(flight):
    poses, outage = flight["poses"], flight["outage"]
    t = np.array([p["t"] for p in poses])
    valid = np.array([p["valid"] for p in poses])
    last_fix = outage[0] - 1.0 / GNSS_HZ  # the last fix measured before the outage
    # valid until the dead-reckoning timeout, invalid from it (an epoch's granularity) to
    # the outage's end
    step = 1.0 / GNSS_HZ
    assert valid[(t > outage[0]) & (t < last_fix + TIMEOUT_S - step)].all()
    assert not valid[(t > last_fix + TIMEOUT_S + step) & (t < outage[1])].any()
    back = t[(t > outage[1]) & valid]
    assert back.size and back[0] < outage[1] + 2.0
    assert valid[t > back[0]].all()
    states = {h["state"] for h in flight["health"]}
    assert "DEGRADED" in states  # gnss_outage while it lasts


def test_fixes_mapped_onto_the_imu_clock(flight):
    """Only the fixes of the first seconds (until both clocks' estimates settle) go unmapped;
    none arrives late for its epoch, and the logged shift is the two clocks' difference."""
    c = flight["health"][-1]["counters"]
    t_first = flight["poses"][0]["t"]
    unmapped = c["gnss.mavlink.time_unmapped"]
    # only the fixes before the start (the one it starts from is measured up to an epoch later)
    assert unmapped <= GNSS_HZ * (t_first + 1.0) + 1, (unmapped, t_first)
    assert c["aiding.late"] == 0
    assert c["aiding.fused.position"] >= GNSS_HZ * (PRE_S + POST_S) - 2, c
    line = [s for s in flight["daemon"].stderr.splitlines() if "onto the IMU's" in s]
    assert line and abs(float(line[0].split(":")[-1].split()[0]) + BOOT_S) < 0.05, (
        line, flight["daemon"].stderr[-3000:])
