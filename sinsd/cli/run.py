"""``sinsd run [--config FILE] [--duration S]``: the daemon. Without ``--config`` it runs the
embedded default (the simulated bridge on an in-process ``virtual`` bus, Zenoh on loopback)
and prints one status line per epoch."""

from __future__ import annotations

import argparse
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="TOML configuration (default: embedded SITL)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--estimates", metavar="FILE",
                   help="also write each epoch's state and covariance as JSON lines")
    p.add_argument("--log-level", default="INFO", help="logging level (default INFO)")


def open_estimates(path: str | None):
    return open(path, "w", encoding="utf-8") if path else None


def setup_logging(level: str) -> None:
    import logging

    logging.basicConfig(level=level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def run_daemon(cfg, args: argparse.Namespace, *, config_path, derive=None,
               daemon_cls=None) -> int:
    """Run ``cfg`` with ``daemon_cls`` (default ``Daemon``; ``sinsd replay --mcap`` passes one
    whose publisher is an MCAP file); ``derive`` re-derives a configuration reloaded on SIGHUP
    (see :class:`sinsd.daemon.wiring.Daemon`). Returns the exit status."""
    from sinsd.config import ConfigError
    from sinsd.daemon.wiring import Daemon

    est = open_estimates(args.estimates)
    try:
        d = (daemon_cls or Daemon)(cfg, config_path=config_path, duration_s=args.duration,
                                   status=sys.stdout, estimates=est, derive=derive)
        d.install_signals()
        return d.run()
    except (ConfigError, ValueError) as exc:
        print(f"sinsd: {exc}", file=sys.stderr)
        return 2
    except (OSError, RuntimeError) as exc:  # a bus, link, log or port that cannot be opened
        print(f"sinsd: cannot start: {exc}", file=sys.stderr)
        return 1
    finally:
        if est is not None:
            est.close()


def run(args: argparse.Namespace) -> int:
    from sinsd.config import ConfigError, load_config

    setup_logging(args.log_level)
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(f"sinsd: {exc}", file=sys.stderr)
        return 2
    return run_daemon(cfg, args, config_path=args.config)
