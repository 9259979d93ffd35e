"""The ``mpc-teleop`` command.

Each subcommand is a module of :mod:`hardware.commands` with ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``; modules are found, not listed, so adding a
subcommand touches no other file. Errors a user can fix (bad configuration, trajectory file or
scenario name) end in one line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

from mpc_teleop.errors import MpcTeleopError


class UsageError(Exception):
    """A command-line mistake; printed as one line."""


def _user_errors() -> tuple[type[BaseException], ...]:
    errors: list[type[BaseException]] = [MpcTeleopError, UsageError, FileNotFoundError, ValueError]
    try:
        from perception.errors import PerceptionError

        errors.append(PerceptionError)
    except ImportError:
        pass
    return tuple(errors)


def build_parser() -> argparse.ArgumentParser:
    from . import commands

    parser = argparse.ArgumentParser(
        prog="mpc-teleop",
        description="Assisted tele-operation of a MAV along an inspection trajectory.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        if not hasattr(module, "run"):
            continue
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("mpc-teleop: interrupted", file=sys.stderr)
        return 130
    except _user_errors() as exc:
        print(f"mpc-teleop {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
