"""The ``mpc-teleop`` command.

Each subcommand is a module of :mod:`hardware.commands` with ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``; modules are found, not listed, so adding a
subcommand touches no other file.

The error policy (``docs/robustness.md``), in one place:

* an error the user can fix (a wrong argument, a bad configuration, trajectory or log file, an
  output that cannot be written, an unknown scenario) ends in **one line** on stderr,
  ``mpc-teleop COMMAND: error: ...``, at most :data:`MAX_MESSAGE` characters, naming the file, line
  and field where they are known, and exit status **2**, never a traceback;
* anything else is a defect: one line ``mpc-teleop COMMAND: internal error: ...`` that says where the
  full report (the traceback) was written, and exit status **1**;
* an interrupt (Ctrl-C) ends with exit status 130, SIGTERM with 143 (after the command's clean-up).
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import signal
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from hardware.arguments import ArgumentError
from mpc_teleop.errors import MpcTeleopError

#: the longest error line printed, characters
MAX_MESSAGE = 300
#: exit status of an error the user can fix, and of a defect
EXIT_USAGE = 2
EXIT_INTERNAL = 1
#: where the full report of a defect goes (default: the system's temporary directory)
REPORT_DIR_ENV = "MPC_TELEOP_REPORT_DIR"


class UsageError(ArgumentError):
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


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are :class:`UsageError` (one line, exit 2), not usage
    text and a ``SystemExit`` of its own."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _user_errors() -> tuple[type[BaseException], ...]:
    errors: list[type[BaseException]] = [MpcTeleopError, ArgumentError, OSError, ValueError]
    for module, name in (
        ("perception.errors", "PerceptionError"),
        ("hardware.mavlink.errors", "MavlinkError"),
    ):
        try:
            errors.append(getattr(importlib.import_module(module), name))
        except (ImportError, AttributeError):  # an optional part not installed
            pass
    return tuple(errors)


def one_line(text: str, limit: int = MAX_MESSAGE) -> str:
    """``text`` on one line (runs of whitespace, newlines included, become one space), cut to
    ``limit`` characters."""
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[: limit - 5] + " ...]"


def describe(exc: BaseException) -> str:
    """What went wrong, for a user: an OS error as ``FILE: reason``, others as their message (or
    their type when they have none)."""
    if isinstance(exc, OSError) and exc.strerror:
        where = exc.filename if exc.filename is not None else ""
        return f"{where}: {exc.strerror}" if where != "" else exc.strerror
    text = str(exc)
    return text if text.strip() else type(exc).__name__


def write_report(command: str, argv: Sequence[str], exc: BaseException) -> Path | None:
    """Write the traceback of a defect to a report file; its path, or None if it cannot be written."""
    directory = Path(os.environ.get(REPORT_DIR_ENV) or Path(tempfile.gettempdir()) / "mpc-teleop-reports")
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=time.strftime("%Y%m%d-%H%M%S-"), suffix=".txt", dir=directory)
        with os.fdopen(fd, "w") as f:
            f.write(f"{command} {' '.join(argv)}\n\n")
            f.write("".join(traceback.format_exception(exc)))
    except OSError:
        return None
    return Path(name)


def build_parser() -> argparse.ArgumentParser:
    from . import commands

    parser = _Parser(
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
    argv = list(sys.argv[1:] if argv is None else argv)
    command = "mpc-teleop"
    previous = None
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        command = f"mpc-teleop {args.command}"
        previous = terminate_on_sigterm()
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print(f"{command}: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print(f"{command}: terminated", file=sys.stderr)
        return 143
    except SystemExit:  # --help and --version exit here on purpose
        raise
    except _user_errors() as exc:
        print(one_line(f"{command}: error: {describe(exc)}"), file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:  # a defect: one line here, the traceback in the report
        report = write_report(command, argv, exc)
        where = f"full report: {report}" if report else "no report could be written"
        prefix = f"{command}: internal error: "
        room = max(MAX_MESSAGE - len(prefix) - len(where) - 2, 20)
        head = one_line(f"{type(exc).__name__}: {describe(exc)}", room)
        print(f"{prefix}{head}; {where}", file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
