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
import signal
import sys
import threading
from collections.abc import Sequence
from typing import Any

from mpc_teleop.errors import MpcTeleopError


class UsageError(Exception):
    """A command-line mistake; printed as one line."""


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that the command's ``finally`` blocks run (the MCAP log
    is finished and stays readable). A BaseException, so no ``except Exception`` swallows it."""


def _terminate(_signum: int, _frame: object) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second SIGTERM must not cut the clean-up short
    raise Terminated


def terminate_on_sigterm() -> Any:
    """Make SIGTERM unwind the command like an exception (commands with their own stop call
    ``signal.signal`` after this and take over); returns the previous handler. Only the main
    thread can set a handler: elsewhere nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _terminate)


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
    previous = terminate_on_sigterm()
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("mpc-teleop: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print(f"mpc-teleop {args.command}: terminated", file=sys.stderr)
        return 143
    except _user_errors() as exc:
        print(f"mpc-teleop {args.command}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
