"""The ``sinsd`` command line: one entry point, one module per subcommand.

Each subcommand module exposes ``add_arguments(parser)`` and ``run(args) -> int``; they are
imported only when their subcommand runs, so ``sinsd bench`` does not import Zenoh.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from sinsd import __version__
from sinsd.blas import default_single_thread

# name -> (module, one-line help). Keep sorted by the order a user meets them.
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("sinsd.cli.run", "run the navigation daemon (default: the embedded SITL config)"),
    "replay": ("sinsd.cli.replay", "run the daemon's pipeline over a recorded log"),
    "bench": ("sinsd.bench.filters", "time the filters on the paper and nav models (--model)"),
    "study": ("sinsd.cli.study", "Monte Carlo comparison of the filters (the paper's study)"),
    "sweep": ("sinsd.cli.sweep", "the study over a grid of parameters, on a Dask cluster"),
    "decode": ("sinsd.cli.decode", "decode a bridge CAN log or MAVLink .tlog, one line a sample"),
    "echo": ("sinsd.cli.echo", "subscribe to the daemon's Zenoh keys and print the payloads"),
    "view": ("sinsd.cli.view", "serve the daemon's Zenoh keys to Foxglove (WebSocket, MCAP)"),
    "sim": ("sinsd.cli.sim", "the simulated bridge/autopilot on a pty, a bus, MAVLink or a log"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported (the others stay unloaded)."""
    parser = argparse.ArgumentParser(prog="sinsd", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"sinsd {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(_module=module)
        if name == command:
            importlib.import_module(module).add_arguments(p)
    return parser


def subcommand_main(name: str, argv: list[str] | None = None) -> int:
    """Run one subcommand alone, as ``python -m sinsd.cli.<name>`` does (tests spawn them so)."""
    module = importlib.import_module(COMMANDS[name][0])
    parser = argparse.ArgumentParser(prog=f"sinsd {name}", description=COMMANDS[name][1])
    module.add_arguments(parser)
    return int(module.run(parser.parse_args(argv)) or 0)


def main(argv: list[str] | None = None) -> int:
    default_single_thread()  # before numpy is first imported (sinsd.blas)
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in COMMANDS else None)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    return int(importlib.import_module(args._module).run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
