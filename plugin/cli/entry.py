"""The ``orthoap`` command: thin sub-commands over library calls.

Exit codes: 0 success (and every QA threshold held), 1 a QA threshold failed
or the adjustment did not converge, 2 bad input or options (a typed orthoap
error, message on stderr), 3 a fault of the environment (disk full, output
not writable, not enough memory), 130 interrupted.

Only the chosen sub-command's module is imported (``orthoap --help`` reads
the others' ``HELP`` from their source), so the help comes without numpy,
scipy or pycolmap.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import importlib.util
import logging
import os
import sys

from ..errors import EnvironmentFault, OrthoapError

__all__ = ["main", "build_parser", "process_defaults", "COMMANDS"]

# Each module in orthoap.cli.commands defines NAME, HELP, add_arguments(parser) and run(args) -> int.
COMMANDS = ["demo", "simulate", "adjust", "report", "study", "batch"]
OPTIONAL_COMMANDS = ["compare", "export"]

_GLOBAL_VALUE_OPTIONS = ("--memory-limit",)


def _available() -> list[str]:
    names = COMMANDS + OPTIONAL_COMMANDS
    return [n for n in names if importlib.util.find_spec(f"orthoap.cli.commands.{n}") is not None]


def _help_of(name: str) -> str:
    """The module's ``HELP`` string, read from its source without importing it (imported when not a literal)."""
    spec = importlib.util.find_spec(f"orthoap.cli.commands.{name}")
    try:
        with open(spec.origin, encoding="utf-8") as f:
            tree = ast.parse(f.read())
        for node in tree.body:
            if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "HELP" for t in node.targets):
                return ast.literal_eval(node.value)
    except (OSError, ValueError, SyntaxError, TypeError):
        pass
    return importlib.import_module(f"orthoap.cli.commands.{name}").HELP


def _common(sub: bool) -> argparse.ArgumentParser:
    """-v, -q and --memory-limit: accepted before and after the sub-command."""
    p = argparse.ArgumentParser(add_help=False)
    suppress = {"default": argparse.SUPPRESS} if sub else {}  # a sub-command's copy leaves the global value alone
    p.add_argument(
        "-v", "--verbose", action="count", help="more log output (-vv: debug)", **({"default": 0} | suppress)
    )
    p.add_argument(
        "-q", "--quiet", action="store_true", help="warnings and errors only", **({"default": False} | suppress)
    )
    p.add_argument(
        "--memory-limit",
        help="refuse a block whose estimated peak memory exceeds this (e.g. 4G, 800M; default: the memory "
        "available, or $ORTHOAP_MEMORY_LIMIT)",
        **({"default": None} | suppress),
    )
    return p


def build_parser(full: set | None = None) -> argparse.ArgumentParser:
    """The parser; sub-commands in ``full`` (None: all) get their arguments, the others only their help line."""
    from .. import __version__

    parser = argparse.ArgumentParser(prog="orthoap", description=__doc__.splitlines()[0], parents=[_common(False)])
    parser.add_argument("--version", action="version", version=f"orthoap {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in _available():
        if full is None or name in full:
            mod = importlib.import_module(f"orthoap.cli.commands.{name}")
            p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP, parents=[_common(True)])
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
        else:
            sub.add_parser(name, help=_help_of(name), parents=[_common(True)])
    return parser


def _command_in(argv: list[str]) -> str | None:
    names = set(_available())
    skip = False
    for tok in argv:
        if skip:
            skip = False
        elif tok in _GLOBAL_VALUE_OPTIONS:
            skip = True
        elif not tok.startswith("-"):
            return tok if tok in names else None
    return None


def process_defaults() -> None:
    """What an ``orthoap`` process sets before numpy is imported; a value the caller set wins.

    NUMPY_MADVISE_HUGEPAGE=0: numpy asks for transparent huge pages for every array of 4 MB and more. Where the
    kernel then compacts memory on the page fault (THP "madvise" with defrag "madvise", a common default), the
    first touches of fresh arrays stall: a 3200-image ebner12 job spent 4.5-5.2 s of system time with it and
    1.2-1.3 s without, and its wall time fell by 15-20 %. The Python API leaves numpy as the caller has it.
    """
    if "numpy" not in sys.modules:
        os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")


def main(argv: list[str] | None = None) -> int:
    process_defaults()
    argv = list(sys.argv[1:] if argv is None else argv)
    command = _command_in(argv)
    parser = build_parser({command} if command else set())
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: bad usage is bad input
        return 0 if exc.code == 0 else 2
    level = logging.WARNING if args.quiet else (logging.DEBUG if args.verbose > 1 else logging.INFO)
    logging.basicConfig(level=level, format="%(message)s", stream=sys.stderr)
    logging.getLogger().setLevel(level)
    name = f"orthoap {args.command}"
    try:
        return int(args._run(args))
    except EnvironmentFault as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 3
    except OrthoapError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print(
            f"{name}: error: not enough memory for this block; thin the tie points (--max-points) or use a smaller "
            "AP set",
            file=sys.stderr,
        )
        return 3
    except OSError as exc:  # an output the writers did not wrap: still one line, the path and the cause
        from ..errors import fault_from_oserror

        print(f"{name}: error: {fault_from_oserror(exc, action='input/output failed')}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
