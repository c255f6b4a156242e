"""``sinsd replay FILE [--gnss TLOG] [--config FILE] [--speed 1|max]``: the daemon's exact
pipeline over a recorded log (a python-can log of the bridge, or a MAVLink .tlog), publishing
as live.

The configuration is the given one (or the embedded default) with ``imu.source = "replay"``;
GNSS comes from ``--gnss`` (the .tlog ``[record]`` wrote for a separate GNSS link, merged by
recorded time), from the log itself (a .tlog) or from ``[gnss.config]``; nothing is
recorded."""

from __future__ import annotations

import argparse
import sys

from sinsd.cli.run import run_daemon, setup_logging


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help="recorded log (.blf .asc .log .trc .csv .tlog)")
    p.add_argument("--gnss", metavar="TLOG",
                   help="MAVLink .tlog of a separate GNSS link, merged by recorded time")
    p.add_argument("--config", metavar="FILE", help="TOML configuration (default: embedded SITL)")
    p.add_argument("--speed", default="1", metavar="1|max",
                   help="real-time factor, or 'max' for as fast as possible (default 1)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--estimates", metavar="FILE",
                   help="also write each epoch's state and covariance as JSON lines")
    p.add_argument("--log-level", default="INFO")


def replay_config(cfg, path: str, speed: str, gnss_path: str | None = None):
    """``cfg`` reading ``path`` at ``speed``: imu.source = replay, GNSS from ``gnss_path``,
    the log or the config, recording off. Raises ConfigError for a bad speed or a GNSS log
    that is not a .tlog."""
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
    rep = parse_section(ReplayConfig, {"path": path, "speed": sp,
                                       "gnss_path": gnss_path or ""},
                        path="imu.replay", source="sinsd replay")
    imu: ImuConfig = cfg.imu.model_copy(update={"source": "replay", "replay": rep})
    gnss: GnssConfig = cfg.gnss
    is_tlog = path.lower().removesuffix(".gz").endswith(".tlog")
    if gnss_path:
        gnss = gnss.model_copy(update={"source": "mavlink"})
    elif gnss.source == "sim" or (gnss.source == "mavlink" and not is_tlog):
        gnss = gnss.model_copy(update={"source": "config"})
    return cfg.model_copy(update={"imu": imu, "gnss": gnss, "record": RecordConfig()})


def run(args: argparse.Namespace) -> int:
    from sinsd.config import ConfigError, load_config

    setup_logging(args.log_level)
    try:
        cfg = replay_config(load_config(args.config), args.file, args.speed, args.gnss)
    except ConfigError as exc:
        print(f"sinsd: {exc}", file=sys.stderr)
        return 2
    return run_daemon(cfg, args, config_path=args.config)
