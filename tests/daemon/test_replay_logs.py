"""``sinsd replay`` of real autopilot logs, in process: the daemon's own loop (``Daemon``, with
a publisher that keeps the payloads instead of sending them) over a ULog, a DataFlash log and
two .tlogs, configured by ``config/replay-minimal.toml`` alone. Also a synthetic DataFlash log
with bad records: counted, never raised."""

from __future__ import annotations

import logging
import math
import struct
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.samples import ImuSample
from sinsd.cli.replay import CALIBRATED_IMU_MEANS, REPLAY_ATTITUDE_SD_DEG, replay_config
from sinsd.config import ConfigError, load_config
from sinsd.daemon.inputs import Inputs, make_sources
from sinsd.daemon.sdnotify import Notifier
from sinsd.daemon.wiring import Daemon
from sinsd.publish.payloads import Health, Pose
from tests.conftest import REPO, real_log

MINIMAL = REPO / "config" / "replay-minimal.toml"
WALL_S = 5.0  # replay at most this long (wall clock) after the log is open
LOGS = {  # file: (chosen-format log line, the log carries attitude priors)
    "px4_pixhawk6c_quad_62s.ulg": ("format = PX4 ULog", True),
    "arducopter33_erle_pxf_152s.BIN": ("format = ArduPilot DataFlash", True),
    "arducopter_sitl_543s.tlog": ("format = MAVLink .tlog", True),  # ATTITUDE
    "ardurover_sitl_10hz_302s.tlog": ("format = MAVLink .tlog", True),
}




class _Kept:
    """A publisher that keeps what it is given."""

    def __init__(self) -> None:
        self.payloads: list = []

    def publish(self, payload) -> None:
        self.payloads.append(payload)

    def counters(self) -> dict[str, int]:
        return {"published": len(self.payloads)}

    def close(self, timeout_s: float = 1.0) -> None:
        pass


class _SeenInputs(Inputs):
    """Inputs that note the span of the IMU sample times they hand to the runtime."""

    t_min = math.inf
    t_max = -math.inf

    finished = False  # the IMU source was exhausted before the inputs closed

    def close(self) -> None:
        self.finished = self.eof
        super().close()

    def poll(self, timeout_s: float) -> list:
        items = super().poll(timeout_s)
        t = [it.t_s for it in items if isinstance(it, ImuSample)]
        if t:
            self.t_min, self.t_max = min(self.t_min, *t), max(self.t_max, *t)
        return items


class _ReplayDaemon(Daemon):
    def _open_inputs(self, cfg):
        base = Inputs.open(cfg)
        return _SeenInputs(base.sources, groups=base.groups)

    def _open_publisher(self, cfg):
        return _Kept()


def replay(path: Path, *, wall_s: float = WALL_S, config: Path = MINIMAL
           ) -> tuple[_ReplayDaemon, float]:
    cfg = replay_config(load_config(config), str(path), "max")
    d = _ReplayDaemon(cfg, config_path=config, duration_s=wall_s, notifier=Notifier(None))
    t0 = time.monotonic()
    assert d.run() == 0
    return d, time.monotonic() - t0


def source_accounted(counters: dict[str, int], prefix: str) -> bool:
    """received = accepted + ignored + Σ rejected.<reason> for the counters under ``prefix``."""
    g = {k[len(prefix):]: v for k, v in counters.items() if k.startswith(prefix)}
    rejected = sum(v for k, v in g.items() if k.startswith("rejected."))
    return g["received"] > 0 and g["received"] == g["accepted"] + g["ignored"] + rejected


def test_minimal_config_defaults_for_a_replay():
    cfg = load_config(MINIMAL)
    assert set(cfg.model_fields_set) == {"vehicle", "zenoh"}
    for name in ("x.ulg", "x.bin", "x.tlog"):
        r = replay_config(cfg, name, "max")
        assert (r.imu.source, r.gnss.source, r.record.path) == ("replay", "log", "")
        assert r.gnss.config.attitude_sigma_deg == REPLAY_ATTITUDE_SD_DEG
    assert replay_config(cfg, "x.ulg", "max").sensor.sample_kind == "mean"
    # an autopilot logs its IMU calibrated: no residual scale or bias expected a priori, the
    # SDs kept; a CAN log of the raw sensor keeps the table's means; a config's own mean wins
    for name in ("x.ulg", "x.bin", "x.tlog"):
        sen = replay_config(cfg, name, "max").sensor
        assert all(getattr(sen, k) == (0.0, 0.0, 0.0) for k in CALIBRATED_IMU_MEANS)
        assert sen.gyro_bias_sd == cfg.sensor.gyro_bias_sd
    assert replay_config(cfg, "x.blf", "max").sensor.gyro_bias_mean == cfg.sensor.gyro_bias_mean
    own = cfg.model_copy(update={"sensor": cfg.sensor.model_copy(
        update={"gyro_bias_mean": (0.001,) * 3})})
    own.sensor.model_fields_set.add("gyro_bias_mean")
    r = replay_config(own, "x.ulg", "max").sensor
    assert r.gyro_bias_mean == (0.001,) * 3 and r.accel_bias_mean == (0.0, 0.0, 0.0)
    assert replay_config(cfg, "x.bin", "max").sensor.sample_kind == "point"
    # a DataFlash log's accuracy may be HDop-derived: checked at the DOP limit, 2.5 × 2 m
    assert replay_config(cfg, "x.bin", "max").gnss.max_h_acc_m == 5.0
    assert replay_config(cfg, "x.ulg", "max").gnss.max_h_acc_m == 3.0
    can = replay_config(cfg, "x.blf", "max")
    assert can.gnss.source == "config" and can.gnss.config.attitude_sigma_deg == (1.0,) * 3
    # a config that chose [gnss.config] keeps it
    chosen = cfg.model_copy(update={"gnss": cfg.gnss.model_copy(update={"source": "config"})})
    assert replay_config(chosen, "x.ulg", "max").gnss.source == "config"
    # the embedded default is no choice of the user's: the log's fixes win
    assert replay_config(load_config(None), "x.ulg", "1", explicit=False).gnss.source == "log"
    # a flight config (GNSS over MAVLink) replays its .tlog as it ran live, σ included
    flight = load_config(REPO / "config" / "sinsd.toml")
    r = replay_config(flight, "x.tlog", "max")
    assert r.gnss.source == "mavlink" and r.gnss.config == flight.gnss.config
    assert replay_config(flight, "x.ulg", "max").gnss.source == "log"
    with pytest.raises(ConfigError, match=r"gnss\.source"):
        make_sources(cfg.model_copy(update={"gnss": cfg.gnss.model_copy(
            update={"source": "log"})}))
    with pytest.raises(ConfigError, match="FILE"):
        replay_config(cfg, "x.txt", "max")


@pytest.mark.realdata
@pytest.mark.parametrize("name", list(LOGS))
def test_real_log_replays_through_the_daemon(real_logs, name, caplog, tmp_path):
    caplog.set_level(logging.INFO)
    path = real_log(real_logs, name)
    # The minimal config alone: the 2014 ArduCopter log has no GPA records, its h_acc is
    # HDop (1.97) × 2 m = 3.9 m, and the replay checks it against the DOP limit (5 m).
    d, _ = replay(path, config=MINIMAL)
    poses = [p for p in d.publisher.payloads if isinstance(p, Pose)]
    health = [p for p in d.publisher.payloads if isinstance(p, Health)]
    assert len(poses) >= 5, caplog.text[-2000:]
    assert {h.state for h in health[-len(poses):]} <= {"RUNNING", "DEGRADED"}
    for p in poses:
        assert all(math.isfinite(v) for v in (*p.position_ned_m, *p.velocity_ned_mps,
                                              *p.quaternion, p.lat_deg, p.lon_deg, p.alt_m))
    # t is the autopilot's boot time: within the span of the samples the daemon was given
    rate = d.runtime.settings.rate_hz
    t = np.array([p.t for p in poses])
    assert d.inputs.t_min - 1 / rate <= t.min() and t.max() <= d.inputs.t_max + 1 / rate
    assert t.min() > 1.0  # boot seconds, not seconds since the log's start
    # every message accounted for, in the status payload the daemon publishes
    c = health[-1].counters
    kind = d.inputs.sources[0][1].kind
    assert source_accounted(c, f"imu.{kind}.")
    assert c[f"imu.{kind}.samples"] >= c["samples"] > 0
    # at the end, every sample the source gave reached the runtime (the last, open epoch's
    # samples too, though no epoch closed after them to publish their count)
    end = d.counters.snapshot()
    assert source_accounted(end, f"imu.{kind}.")
    if d.inputs.finished:
        assert end[f"imu.{kind}.samples"] == end["samples"]
    line, attitude = LOGS[name]
    assert line in caplog.text
    assert ("attitude from the input's attitude priors" in caplog.text) == attitude
    assert "initialised at t=" in caplog.text
    if name.endswith(".BIN"):
        assert "gnss.max_h_acc_m = 5 m for a DataFlash log" in caplog.text


# --- bad records in a DataFlash log (synthetic, always runs) --------------------------------

_FMT = {130: ("IMU", "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
        131: ("GPS", "QBBBLLeffff", "TimeUS,I,Status,NSats,Lat,Lng,Alt,Spd,GCrs,VZ,HDop")}
_ST = {"Q": "Q", "B": "B", "f": "f", "L": "i", "e": "i"}


def _rec(t: int, *values) -> bytes:
    return b"\xa3\x95" + bytes([t]) + struct.pack("<" + "".join(_ST[c] for c in _FMT[t][1]),
                                                  *values)


def _fmt(t: int) -> bytes:
    name, fmt, cols = _FMT[t]
    length = 3 + struct.calcsize("<" + "".join(_ST[c] for c in fmt))
    return b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", t, length, name.encode(), fmt.encode(),
                                         cols.encode())


def test_bad_records_of_a_dataflash_log_are_counted_and_the_replay_runs(tmp_path, caplog):
    """A 16-s hover at 50 Hz with 5-Hz fixes (HDop 1.0, no GPA; the aiding checks trust a
    receiver after 10 s of good fixes), a garbage run, a NaN sample, a sample repeating its
    time and a fix without a position fix in it."""
    caplog.set_level(logging.INFO)
    body = []
    n_imu = 800
    for k in range(n_imu):
        t_us = 10_000_000 + k * 20_000
        acc = (math.nan, 0.0, -9.81) if k == 50 else (0.0, 0.0, -9.81)
        body.append(_rec(130, t_us, 0, 0.0, 0.0, 0.0, *acc))
        if k == 80:
            body.append(_rec(130, t_us, 0, 0.0, 0.0, 0.0, 0.0, 0.0, -9.81))  # time repeated
        if k == 120:
            body.append(b"\x01garbage\xa3")
        if k % 10 == 0:
            body.append(_rec(131, t_us, 0, 1 if k == 100 else 3, 9, 473977419, 85455938,
                             48850, 0.0, 0.0, 0.0, 1.0))
    p = tmp_path / "hover.bin"
    p.write_bytes(_fmt(130) + _fmt(131) + b"".join(body))
    d, _ = replay(p, wall_s=20.0)
    assert d.inputs.finished
    health = [x for x in d.publisher.payloads if isinstance(x, Health)]
    c = health[-1].counters
    assert source_accounted(c, "imu.autopilot_log.")
    assert c["imu.autopilot_log.rejected.invalid"] == 1
    assert c["imu.autopilot_log.rejected.time_backwards"] == 1
    assert c["imu.autopilot_log.rejected.no_fix"] == 1
    assert c["imu.autopilot_log.rejected.bad_record"] == 1
    end = d.counters.snapshot()
    assert end["imu.autopilot_log.samples"] == end["samples"] == n_imu - 1
    poses = [x for x in d.publisher.payloads if isinstance(x, Pose)]
    assert poses and all(10.0 <= x.t <= 26.0 for x in poses)
    # No attitude in this log and a hover: GNSS cannot tell the heading, so the daemon stays
    # ALIGNING and never calls the pose valid.
    assert health[-1].state == "ALIGNING" and not any(x.valid for x in poses)
    assert "GNSS accuracy = HDop × 2 m (no GPA records)" in caplog.text


@pytest.mark.realdata
def test_a_damaged_real_ulog_is_counted_and_replayed(real_logs, tmp_path):
    """The real ULog cut at 60 % with 2000 random bytes written over its 30 % mark."""
    data = bytearray(real_log(real_logs, "px4_pixhawk6c_quad_62s.ulg").read_bytes())
    data = data[:len(data) * 6 // 10]
    at = len(data) // 2
    data[at:at + 2000] = np.random.default_rng(0).integers(0, 256, 2000, dtype=np.uint8).tobytes()
    p = tmp_path / "damaged.ulg"
    p.write_bytes(bytes(data))
    d, _ = replay(p)
    end = d.counters.snapshot()
    assert d.inputs.finished and source_accounted(end, "imu.autopilot_log.")
    assert end["imu.autopilot_log.rejected.bad_record"] >= 1
    assert end["imu.autopilot_log.samples"] == end["samples"] > 0
    poses = [x for x in d.publisher.payloads if isinstance(x, Pose)]
    assert len(poses) >= 5 and all(math.isfinite(x.lat_deg) for x in poses)
