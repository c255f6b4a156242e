"""``sinsd view [--connect ENDPOINT] [--prefix P] [--port 8765] [--mcap FILE]``: the ground
station's Foxglove bridge.

Subscribes to the daemon's Zenoh keys (each ``--prefix``, repeatable, one vehicle each;
default: every vehicle under ``sinsd/**``) and serves them on a Foxglove WebSocket server
(``ws://127.0.0.1:8765``; open it in Foxglove with "Open connection", then import
``config/foxglove/sinsd-layout.json``). ``--mcap FILE`` also records everything received.
The Zenoh session is the same as ``sinsd echo``'s: a peer on loopback connecting to
``tcp/127.0.0.1:7447`` by default, or ``--zenoh-config FILE`` (TLS, user/password).
It queries each vehicle's ``status`` when its liveliness token appears (so a view started
between epochs, or a daemon restarted, shows the vehicle at once), warns when a token goes
and when nothing arrives at all in 5 s, and flushes the MCAP file every 5 s.
Topics, frames and the layout: ``docs/view.md``.

Exit status: 0 on Ctrl-C, SIGTERM or ``--duration``; 2 on a bad argument, Zenoh setup or a
port in use.
"""

from __future__ import annotations

import argparse
import logging
import re
import signal
import sys
import threading

from sinsd.cli.echo import DEFAULT_CONNECT, add_session_arguments, session_fields

_PREFIX = re.compile(r"^[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*$")
log = logging.getLogger(__name__)
QUIET_WARN_S = 5.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help=f"endpoint to connect to, repeatable (default {DEFAULT_CONNECT})")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT", default=[],
                        help="endpoint to listen on as well (peer mode), repeatable")
    add_session_arguments(parser)
    parser.add_argument("--prefix", action="append", metavar="P", default=[],
                        help="a vehicle's key prefix (e.g. sinsd/uav1), repeatable "
                             "(default: every vehicle under sinsd/**)")
    parser.add_argument("--port", type=int, default=8765,
                        help="Foxglove WebSocket port (default 8765; 0: any free port)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address the WebSocket server binds (default 127.0.0.1)")
    parser.add_argument("--mcap", metavar="FILE", help="also record everything to this MCAP")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument("--log-level", default="INFO", help="logging level (default INFO)")


def run(args: argparse.Namespace) -> int:
    stop = threading.Event()  # SIGTERM: stop as Ctrl-C does, finishing the MCAP file
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set()) if main else None
    try:
        return _run(args, stop)
    finally:
        if main:
            signal.signal(signal.SIGTERM, previous)


def _run(args: argparse.Namespace, stop: threading.Event) -> int:
    from sinsd.cli.run import setup_logging
    from sinsd.config import ConfigError, ZenohConfig, parse_section
    from sinsd.publish.zenoh_pub import open_session
    from sinsd.view import require_foxglove

    setup_logging(args.log_level)
    missing = require_foxglove("sinsd view")
    if missing:
        print(missing, file=sys.stderr)
        return 2
    bad = [p for p in args.prefix if not _PREFIX.match(p.strip("/"))]
    if bad:
        print(f"sinsd view: --prefix {bad[0]!r}: expected key chunks of letters, digits, "
              "'_', '.', '-' separated by '/' (no wildcards)", file=sys.stderr)
        return 2
    if not 0 <= args.port <= 65535:
        print(f"sinsd view: --port {args.port}: expected 0..65535", file=sys.stderr)
        return 2
    try:
        zcfg = parse_section(ZenohConfig, session_fields(args), source="sinsd view")
        session = open_session(zcfg)
    except (ConfigError, RuntimeError) as exc:
        print(exc if isinstance(exc, ConfigError) else f"sinsd view: {exc}", file=sys.stderr)
        return 2
    try:
        from sinsd.view.live import View

        try:
            view = View(session, prefixes=args.prefix, port=args.port, host=args.host,
                        mcap=args.mcap)
        except Exception as exc:  # the SDK raises for a port in use or a bad MCAP path
            print(f"sinsd view: cannot start the Foxglove server on {args.host}:{args.port}"
                  f"{' or open ' + args.mcap if args.mcap else ''}: {exc}", file=sys.stderr)
            return 2
        print(f"sinsd view: ws://{args.host}:{view.port} "
              f"({', '.join(args.prefix) or 'every vehicle under sinsd/**'})", flush=True)
        url = view.server.app_url()
        if url:
            print(f"sinsd view: open in Foxglove: {url}", flush=True)
        try:
            _wait(view, stop, args.duration, endpoints=zcfg.connect or [zcfg.config_file])
        except KeyboardInterrupt:
            pass
        st = view.close()
        log.info("sinsd view: %d samples received, %d rejected, %d seeded from status, "
                 "%d Foxglove messages, %d vehicles", st.received, st.rejected, st.seeded,
                 st.messages, st.vehicles)
        return 0
    finally:
        session.close()


def _wait(view, stop: threading.Event, duration: float | None, *, endpoints: list[str],
          quiet_s: float = QUIET_WARN_S) -> None:
    """Until ``stop`` or ``duration`` s; once, after ``quiet_s`` s without a sample or a
    live vehicle, warn that nothing is coming (a wrong endpoint, no daemon yet)."""
    first = quiet_s if duration is None else min(quiet_s, duration)
    if stop.wait(first) or (duration is not None and duration <= quiet_s):
        return
    st = view.stats()
    if st.received == 0 and st.alive == 0:
        keys = ", ".join(f"{p}/*" for p in view.prefixes) or "sinsd/**"
        log.warning("sinsd view: nothing received on %s in %.0f s from %s: is the daemon "
                    "running, and are the endpoint (or the config file) and the prefix the "
                    "right ones? Still waiting.", keys, quiet_s, ", ".join(endpoints))
    stop.wait(None if duration is None else duration - first)


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m sinsd.cli.view``), same as ``sinsd view``."""
    parser = argparse.ArgumentParser(prog="sinsd view", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
