"""``sinsd echo [KEY] [--connect ENDPOINT] [--json]``: print what the daemon publishes.

The Zenoh subscriber a user starts first. By default a peer on loopback connecting to
``tcp/127.0.0.1:7447`` (the daemon's default listener), scouting off, subscribed to
``sinsd/**``; ``--zenoh-config FILE`` opens the session from a json5 Zenoh config instead
(TLS, user/password: ``config/zenoh/ground.json5``, ``docs/zenoh.md``). Pretty output
shows one block per sample; ``--json`` prints one JSON object per line:
``{"key": ..., "payload": ...}``.

Exit status: 0 on ``--count`` reached, on ``--timeout`` without ``--count``, on Ctrl-C,
or when the reader of its output goes away (``sinsd echo | head``);
1 if ``--timeout`` expires before ``--count`` samples; 2 on a bad argument or Zenoh setup.
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time
from typing import Any, TextIO

DEFAULT_KEY = "sinsd/**"
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


def add_session_arguments(parser: argparse.ArgumentParser) -> None:
    """``--mode`` and ``--zenoh-config``, shared with ``sinsd view``."""
    parser.add_argument("--mode", choices=["peer", "client"], default=None,
                        help="Zenoh mode (default peer, or the config file's; a client fails "
                             "at once if nobody listens)")
    parser.add_argument("--zenoh-config", metavar="FILE", default="",
                        help="json5 Zenoh config (TLS, user/password, ...; config/zenoh/); "
                             "--connect/--listen/--mode given here override it")


def session_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The ``[zenoh]`` table of a subscriber's command line. Without ``--zenoh-config``: a
    peer, scouting off, connecting to ``--connect`` (default ``DEFAULT_CONNECT``). With it:
    the file, overridden only by the options given."""
    fields: dict[str, Any] = {"config_file": args.zenoh_config}
    if args.mode or not args.zenoh_config:
        fields["mode"] = args.mode or "peer"
    if args.connect or not args.zenoh_config:
        fields["connect"] = args.connect or [DEFAULT_CONNECT]
    if args.listen or not args.zenoh_config:
        fields["listen"] = args.listen
    return fields


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("key", nargs="?", default=DEFAULT_KEY,
                        help=f"key expression to subscribe to (default {DEFAULT_KEY})")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help=f"endpoint to connect to, repeatable (default {DEFAULT_CONNECT})")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT", default=[],
                        help="endpoint to listen on as well (peer mode), repeatable")
    add_session_arguments(parser)
    parser.add_argument("--json", action="store_true", help="one JSON object per line")
    parser.add_argument("--count", type=int, metavar="N", help="stop after N samples")
    parser.add_argument("--timeout", type=float, metavar="S", help="stop after S seconds")


def run(args: argparse.Namespace) -> int:
    from sinsd.config import ConfigError, ZenohConfig, parse_section
    from sinsd.publish.zenoh_pub import open_session

    if args.count is not None and args.count < 1:
        print("sinsd echo: --count must be >= 1", file=sys.stderr)
        return 2
    try:
        zcfg = parse_section(ZenohConfig, session_fields(args), source="sinsd echo")
        session = open_session(zcfg)
    except (ConfigError, RuntimeError) as exc:
        print(exc if isinstance(exc, ConfigError) else f"sinsd echo: {exc}", file=sys.stderr)
        return 2

    samples: queue.Queue[tuple[str, bytes]] = queue.Queue()
    try:
        # The callback runs on a Zenoh thread; an unbounded queue never blocks it.
        session.declare_subscriber(
            args.key, lambda s: samples.put((str(s.key_expr), s.payload.to_bytes())))
        return _print_loop(samples, count=args.count, timeout_s=args.timeout,
                           as_json=args.json, out=sys.stdout)
    except KeyboardInterrupt:
        return 0
    except BrokenPipeError:  # the reader went away (``sinsd echo | head``): stop quietly
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        session.close()


def _print_loop(samples: queue.Queue[tuple[str, bytes]], *, count: int | None,
                timeout_s: float | None, as_json: bool, out: TextIO) -> int:
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    seen = 0
    while count is None or seen < count:
        wait = None if deadline is None else deadline - time.monotonic()
        if wait is not None and wait <= 0:
            break
        try:
            key, data = samples.get(timeout=wait)
        except queue.Empty:
            break
        out.write(format_json_line(key, data) if as_json else format_pretty(key, data))
        out.flush()
        seen += 1
    if count is not None and seen < count:
        print(f"sinsd echo: timeout after {seen} of {count} samples", file=sys.stderr)
        return 1
    return 0


def _decode(data: bytes) -> Any:
    try:
        return json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError):
        return data.decode("utf-8", errors="replace")


def format_json_line(key: str, data: bytes) -> str:
    """``{"key": ..., "payload": ...}`` and a newline; a non-JSON payload becomes a string."""
    return json.dumps({"key": key, "payload": _decode(data)}, separators=(",", ":")) + "\n"


def format_pretty(key: str, data: bytes) -> str:
    """A header ``key [schema t=… epoch=… filter]`` then one indented line per field."""
    obj = _decode(data)
    if not isinstance(obj, dict):
        return f"{key}\n  {obj}\n"
    head = []
    if "schema" in obj:
        head.append(str(obj["schema"]))
    if "t" in obj:
        head.append(f"t={_short(obj['t'])}")
    if "epoch" in obj:
        head.append(f"epoch={obj['epoch']}")
    if "filter" in obj:
        head.append(str(obj["filter"]))
    lines = [f"{key}  [{' '.join(head)}]" if head else key]
    for k, v in obj.items():
        if k not in ("schema", "t", "epoch", "filter"):
            lines.append(f"  {k}: {_short(v)}")
    return "\n".join(lines) + "\n"


def _short(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list):
        return "[" + ", ".join(_short(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_short(x)}" for k, x in v.items()) + "}"
    return json.dumps(v)


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m sinsd.cli.echo``), same as ``sinsd echo``."""
    parser = argparse.ArgumentParser(prog="sinsd echo", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
