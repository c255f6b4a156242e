"""``sinsd replay FILE [--gnss TLOG] [--config FILE] [--speed 1|max]``: the daemon's exact
pipeline over a recorded log — a python-can log of the bridge, a MAVLink .tlog, a PX4 ULog
(.ulg) or an ArduPilot DataFlash log (.bin) — publishing as live.

The configuration is the given one (or the embedded default) with ``imu.source = "replay"``
and recording off. A config naming only ``[vehicle]`` and ``[zenoh]`` is enough for an
autopilot log: the file decides the format, the IMU instance, the GNSS messages, the time
base (the autopilot's boot time, which the estimates' ``t`` then uses) and the IMU rate, and
the initial conditions come from its GNSS fixes and its own attitude solution (see
:func:`replay_config`). GNSS comes from ``--gnss`` (the .tlog ``[record]`` wrote for a
separate GNSS link, merged by recorded time), from the log itself or from ``[gnss.config]``.
``--mcap FILE`` writes the payloads to an MCAP file for Foxglove instead of publishing them
(``docs/view.md``).

``--compare`` replays an autopilot log as fast as possible without publishing and prints the
RMSE of the valid poses against the log's own solution (:func:`compare_replay`)."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from sinsd.cli.run import run_daemon, setup_logging

# Initial attitude 1-σ (deg, roll pitch yaw) of a replay whose config does not give one: the
# config's Euler angles are then a guess (a log's own attitude priors replace them).
REPLAY_ATTITUDE_SD_DEG = (10.0, 10.0, 60.0)
DATAFLASH_MAX_DOP = 2.5  # the HDop limit a DataFlash replay checks (as PX4's EKF2_REQ_PDOP)
# The sensor prior of an autopilot log's IMU (ULog, DataFlash, .tlog) where the config gives
# none: the autopilot logs its IMU already calibrated (offsets, scales, temperature), so the
# prior means of the residual errors are zero; their SDs, noise and correlation times stay
# the configured ones (the embedded default: the paper's Table 1), which bound what a
# calibration leaves.
CALIBRATED_IMU_MEANS = ("accel_scale_mean", "gyro_scale_mean", "accel_bias_mean",
                        "gyro_bias_mean")
AUTOPILOT_FORMATS = ("ulog", "dataflash", "tlog")
log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE",
                   help="recorded log (.blf .asc .log .trc .csv .tlog), PX4 ULog (.ulg) or "
                        "ArduPilot DataFlash log (.bin)")
    p.add_argument("--gnss", metavar="TLOG",
                   help="MAVLink .tlog of a separate GNSS link, merged by recorded time")
    p.add_argument("--config", metavar="FILE", help="TOML configuration (default: embedded SITL)")
    p.add_argument("--speed", default="1", metavar="1|max",
                   help="real-time factor, or 'max' for as fast as possible (default 1)")
    p.add_argument("--imu-instance", type=int, metavar="N",
                   help="IMU instance of a ULog/DataFlash log (default: the lowest)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--estimates", metavar="FILE",
                   help="also write each epoch's state and covariance as JSON lines")
    p.add_argument("--mcap", metavar="FILE",
                   help="write the payloads to this MCAP file (Foxglove) instead of Zenoh")
    p.add_argument("--compare", action="store_true",
                   help="replay as fast as possible without publishing and print the RMSE "
                        "against the log's own navigation solution (autopilot logs)")
    p.add_argument("--log-level", default="INFO")


def replay_format(path: str) -> str:
    """``"ulog"``, ``"dataflash"``, ``"tlog"`` or ``"can"``: by magic bytes when the file can
    be read, else by name (ValueError for a name no format claims)."""
    from drivers.logformat import log_format
    from drivers.replay import log_kind

    try:
        return log_format(path)
    except OSError:
        name = Path(path).name.lower()
        if name.endswith(".ulg"):
            return "ulog"
        if name.endswith(".bin"):
            return "dataflash"
        try:
            return log_kind(path)
        except ValueError:
            raise ValueError(f"{path}: unknown log format; expected a PX4 ULog (.ulg), an "
                             "ArduPilot DataFlash log (.bin), a MAVLink .tlog or a python-can "
                             "log (.asc .blf .log .trc .csv)") from None


def replay_config(cfg, path: str, speed: str, gnss_path: str | None = None, *,
                  imu_instance: int | None = None, explicit: bool = True):
    """``cfg`` reading ``path`` at ``speed``: imu.source = replay, recording off, and GNSS:

    - from ``gnss_path`` (``gnss.source = "mavlink"``) when given;
    - for a log with its own fixes (ULog, DataFlash, .tlog): from the log
      (``gnss.source = "log"``) unless the config chose ``config`` (kept) or, for a .tlog,
      ``mavlink`` (kept: the same fixes); ``explicit = False`` (the embedded default, not a
      user's file) or a ``gnss.source`` the file leaves unset counts as no choice;
    - for a CAN log: ``[gnss.config]``.

    When the replay chose ``gnss.source = "log"`` and the config gives no
    ``gnss.config.attitude_sigma_deg``, the initial attitude σ is ``REPLAY_ATTITUDE_SD_DEG``
    (the log's attitude priors, when it has some, replace it); a config whose own GNSS source
    is kept replays with its own σ, as it ran live. A ULog's IMU (``sensor_combined``: each
    sample the mean over its interval) sets ``sensor.sample_kind = "mean"`` unless the config
    sets it; a DataFlash log sets ``gnss.max_h_acc_m`` to ``DATAFLASH_MAX_DOP`` × the assumed
    range error unless the config sets it (its accuracy may be derived from HDop). An
    autopilot log (ULog, DataFlash, .tlog) sets the ``CALIBRATED_IMU_MEANS`` the config does
    not set to zero: its IMU is logged calibrated, so no scale or bias is expected. Raises
    ConfigError for a bad speed, a GNSS log that is not a .tlog or a log of no
    known format."""
    from sinsd.config import (
        ConfigError,
        GnssConfig,
        ImuConfig,
        RecordConfig,
        ReplayConfig,
        parse_section,
    )

    sp: float | str = "max" if speed == "max" else speed
    try:
        sp = float(sp) if sp != "max" else sp
    except ValueError:
        raise ConfigError([("--speed", f"expected a number > 0 or 'max' (got {speed!r})")],
                          source="sinsd replay") from None
    if gnss_path and not gnss_path.lower().removesuffix(".gz").endswith(".tlog"):
        raise ConfigError([("--gnss", f"expected a MAVLink .tlog (got {gnss_path!r})")],
                          source="sinsd replay")
    try:
        fmt = replay_format(path)
    except ValueError as exc:
        raise ConfigError([("FILE", str(exc))], source="sinsd replay") from None
    rep = parse_section(ReplayConfig, {"path": path, "speed": sp, "gnss_path": gnss_path or "",
                                       "imu_instance": imu_instance},
                        path="imu.replay", source="sinsd replay")
    imu: ImuConfig = cfg.imu.model_copy(update={"source": "replay", "replay": rep})
    gnss: GnssConfig = cfg.gnss
    chosen = explicit and "source" in gnss.model_fields_set
    if gnss_path:
        src = "mavlink"
    elif fmt in ("ulog", "dataflash", "tlog"):
        keep = gnss.source == "config" or (gnss.source == "mavlink" and fmt == "tlog")
        src = gnss.source if chosen and keep else "log"
    else:
        src = "config"
    gnss = gnss.model_copy(update={"source": src})
    if src == "log" and not (explicit and "attitude_sigma_deg" in gnss.config.model_fields_set):
        gnss = gnss.model_copy(update={"config": gnss.config.model_copy(
            update={"attitude_sigma_deg": REPLAY_ATTITUDE_SD_DEG})})
    if fmt == "dataflash" and not (explicit and "max_h_acc_m" in gnss.model_fields_set):
        # Logs without GPA records give h_acc = HDop × UERE_M only: check it against the DOP
        # limit flight stacks use (2.5, PX4's EKF2_REQ_PDOP) rather than a measured 3 m.
        from drivers.dataflash import UERE_M

        limit = DATAFLASH_MAX_DOP * UERE_M
        gnss = gnss.model_copy(update={"max_h_acc_m": limit})
        log.info("gnss.max_h_acc_m = %g m for a DataFlash log (HDop ≤ %g × %g m when the log "
                 "has no GPA accuracies)", limit, DATAFLASH_MAX_DOP, UERE_M)
    sensor = cfg.sensor
    if fmt == "ulog" and not (explicit and "sample_kind" in sensor.model_fields_set):
        sensor = sensor.model_copy(update={"sample_kind": "mean"})
    if fmt in AUTOPILOT_FORMATS:
        unset = [k for k in CALIBRATED_IMU_MEANS
                 if not (explicit and k in sensor.model_fields_set)]
        sensor = sensor.model_copy(update=dict.fromkeys(unset, (0.0, 0.0, 0.0)))
        if unset:
            log.info("sensor prior: %s = 0 (an autopilot logs its IMU calibrated)",
                     ", ".join(unset))
    return cfg.model_copy(update={"imu": imu, "gnss": gnss, "sensor": sensor,
                                  "record": RecordConfig()})


class KeptPoses:
    """A publisher that keeps the ``Pose`` payloads it is given instead of sending them."""

    def __init__(self) -> None:
        self.poses: list = []
        self.last: object = None  # the last payload of any kind

    def publish(self, payload) -> None:
        from sinsd.publish.payloads import Pose

        if isinstance(payload, Pose):
            self.poses.append(payload)
        self.last = payload

    def counters(self) -> dict[str, int]:
        return {"published": len(self.poses)}

    def close(self, timeout_s: float = 1.0) -> None:
        pass


class _Until:
    """Inputs that end at the first item later than ``t_end_s`` (log time, s): that item and
    all after it are not handed out, and the inputs report eof."""

    def __init__(self, inner, t_end_s: float) -> None:
        self._inner, self._t_end, self._done = inner, t_end_s, False

    def poll(self, timeout_s: float) -> list:
        items = [] if self._done else self._inner.poll(timeout_s)
        for k, it in enumerate(items):
            if it.t_s > self._t_end:
                self._done = True
                return items[:k]
        return items

    @property
    def eof(self) -> bool:
        return self._done or self._inner.eof

    def __getattr__(self, name: str):
        return getattr(self._inner, name)


def compare_replay(cfg, *, config_path=None, duration_s: float | None = None,
                   until_s: float | None = None):
    """Replay ``cfg`` (a :func:`replay_config` of an autopilot log at speed ``max``) through
    the daemon's own loop, in process and without publishing, and compare its valid poses
    with the log's own solution (:func:`drivers.reference.accuracy`). ``duration_s`` stops
    after that long (wall clock), ``until_s`` at the log's first item later than that (log
    time: deterministic). Returns (Accuracy, the daemon's final counters, the poses)."""
    import numpy as np

    from drivers.reference import accuracy, read_reference
    from sinsd.daemon.sdnotify import Notifier
    from sinsd.daemon.wiring import Daemon

    class _Daemon(Daemon):
        def _open_publisher(self, cfg):
            return KeptPoses()

        def _open_inputs(self, cfg):
            inputs = super()._open_inputs(cfg)
            return inputs if until_s is None else _Until(inputs, until_s)

    d = _Daemon(cfg, config_path=config_path, duration_s=duration_s, notifier=Notifier(None))
    d.run()
    poses = d.publisher.poses
    valid = [p for p in poses if p.valid]
    if not valid:
        raise ValueError(f"{cfg.imu.replay.path}: no valid pose in {len(poses)} to compare")
    ref = read_reference(cfg.imu.replay.path)
    acc = accuracy(np.array([p.t for p in valid]), np.array([p.lat_deg for p in valid]),
                   np.array([p.lon_deg for p in valid]), np.array([p.alt_m for p in valid]),
                   np.radians([p.euler_deg for p in valid]), ref)
    return acc, d.counters.snapshot(), poses


def run(args: argparse.Namespace) -> int:
    from sinsd.config import ConfigError, load_config

    setup_logging(args.log_level)
    compare = getattr(args, "compare", False)

    def derive(c):
        return replay_config(c, args.file, "max" if compare else args.speed, args.gnss,
                             imu_instance=args.imu_instance, explicit=args.config is not None)

    try:
        cfg = derive(load_config(args.config))
    except ConfigError as exc:
        print(f"sinsd: {exc}", file=sys.stderr)
        return 2
    if compare:
        try:
            acc, _, poses = compare_replay(cfg, config_path=args.config,
                                           duration_s=args.duration)
        except ValueError as exc:
            print(f"sinsd: {exc}", file=sys.stderr)
            return 1
        print(f"{args.file}: {acc.row()}; {sum(p.valid for p in poses)} of {len(poses)} "
              "poses valid")
        return 0
    log.info("replay %s: IMU samples are %s values (sensor.sample_kind)", args.file,
             cfg.sensor.sample_kind)
    log.info("replay %s: initial fix from %s", args.file, {
        "log": "the log's GNSS fixes", "mavlink": "the .tlog's GNSS messages",
        "config": "[gnss.config]"}[cfg.gnss.source])
    mcap = getattr(args, "mcap", None)
    if mcap:
        from sinsd.view import require_foxglove

        missing = require_foxglove("sinsd replay --mcap")
        if missing:
            print(f"sinsd: {missing}", file=sys.stderr)
            return 2
    return run_daemon(cfg, args, config_path=args.config, derive=derive,
                      daemon_cls=mcap_daemon(mcap) if mcap else None)


def mcap_daemon(path: str):
    """A ``Daemon`` whose publisher writes the MCAP file ``path`` (no Zenoh session): one
    file for the whole run, which a reload keeps writing (under the new prefix)."""
    from sinsd.daemon.wiring import Daemon
    from sinsd.publish.mcap import McapPublisher

    class McapDaemon(Daemon):
        sink: McapPublisher | None = None

        def _open_publisher(self, cfg):
            if self.sink is None:
                self.sink = McapPublisher(path, prefix=cfg.prefix)
            return self.sink.segment(cfg.prefix)

        def shutdown(self) -> None:
            try:
                super().shutdown()
            finally:
                if self.sink is not None:
                    self.sink.close()

    return McapDaemon
