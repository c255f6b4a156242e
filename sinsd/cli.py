"""The ``sinsd`` command line: one entry point, one module per subcommand.

Each subcommand module exposes ``add_arguments(parser)`` and ``run(args) -> int``; they are
imported only when their subcommand runs, so ``sinsd bench`` does not import Zenoh.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from sinsd import __version__

# name -> (module, one-line help). Keep sorted by the order a user meets them.
COMMANDS: dict[str, tuple[str, str]] = {
    "bench": ("sinsd.bench", "time the filters' predict+update on the 28-state model"),
    "study": ("sinsd.study.cli", "Monte Carlo comparison of the filters (the paper's study)"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sinsd", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"sinsd {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(_module=module)
        try:
            importlib.import_module(module).add_arguments(p)
        except ModuleNotFoundError as e:
            # A subcommand whose module is not in this build (it lands on another branch)
            # must not break the others; running it says so.
            if e.name != module:
                raise
            p.set_defaults(_module=None, _missing=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if args._module is None:
        print(f"sinsd {args.command}: not available in this build ({args._missing} missing)",
              file=sys.stderr)
        return 2
    return int(importlib.import_module(args._module).run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
