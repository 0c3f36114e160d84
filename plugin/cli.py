"""The ``orthoap`` command: thin sub-commands over library calls.

Exit codes: 0 success (and every QA threshold held), 1 a QA threshold failed
or the adjustment did not converge, 2 bad input or options (a typed orthoap
error, message on stderr), 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from .errors import OrthoapError

__all__ = ["main", "COMMANDS"]

# Each module in orthoap.commands defines NAME, HELP, add_arguments(parser) and run(args) -> int.
COMMANDS = ["demo", "simulate", "adjust", "report", "study"]
OPTIONAL_COMMANDS = ["compare", "export"]


def _modules():
    mods = [importlib.import_module(f"orthoap.commands.{n}") for n in COMMANDS]
    for n in OPTIONAL_COMMANDS:
        try:
            mods.append(importlib.import_module(f"orthoap.commands.{n}"))
        except ModuleNotFoundError as exc:
            if exc.name != f"orthoap.commands.{n}":
                raise
    return mods


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="orthoap", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    sub = parser.add_subparsers(dest="command", required=True)
    for mod in _modules():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: bad usage is bad input
        return 0 if exc.code == 0 else 2
    level = logging.WARNING if args.quiet else (logging.DEBUG if args.verbose > 1 else logging.INFO)
    logging.basicConfig(level=level, format="%(message)s", stream=sys.stderr)
    try:
        return int(args._run(args))
    except OrthoapError as exc:
        print(f"orthoap {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"orthoap {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
