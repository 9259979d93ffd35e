"""Checks of command-line arguments, made before anything is flown.

``argparse`` types (:func:`number`, :func:`integer`, :func:`input_file`) refuse a bad value while
the command line is parsed, so the error is one line naming the option. :func:`output_dir` and
:func:`output_file` are called at the start of a command, before a flight, so that an output that
cannot be written (under a regular file, a file given as a directory, a FIFO that would block, a
read-only place) fails in the first second, not after the whole mission.
"""

from __future__ import annotations

import argparse
import math
import os
import stat
from collections.abc import Callable
from pathlib import Path

#: bounds of a mission or tele-operation duration, s: shorter than a few control steps has nothing
#: to report, longer than a day is a typo (a simulated day is a hundred hours of computing)
MIN_DURATION = 0.1
MAX_DURATION = 86_400.0


class ArgumentError(Exception):
    """An argument that cannot be used; printed as one line (subclassed by the CLI's ``UsageError``)."""


def number(lo: float, hi: float, *, lo_open: bool = False, unit: str = "") -> Callable[[str], float]:
    """An argparse type: a finite float in [lo, hi] (or (lo, hi])."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{_short(text)}' is not a number") from None
        ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
        if not ok:
            left = "(" if lo_open else "["
            raise argparse.ArgumentTypeError(f"{_short(text)}: allowed range is {left}{lo:g}, {hi:g}]{unit}")
        return value

    parse.__name__ = "number"
    return parse


def integer(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse type: an integer in [lo, hi]."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{_short(text)}' is not an integer") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{_short(text)}: allowed range is [{lo}, {hi}]")
        return value

    parse.__name__ = "integer"
    return parse


def duration(text: str) -> float:
    """An argparse type: a duration in [:data:`MIN_DURATION`, :data:`MAX_DURATION`] s."""
    return number(MIN_DURATION, MAX_DURATION, unit=" s")(text)


def input_file(text: str) -> Path:
    """An argparse type: an existing regular file (not a directory, nor a FIFO that would block)."""
    path = Path(text)
    problem = _input_problem(path)
    if problem:
        raise argparse.ArgumentTypeError(problem)
    return path


def _input_problem(path: Path) -> str | None:
    try:
        st = path.stat()
    except FileNotFoundError:
        return f"{_short(str(path))}: no such file"
    except OSError as exc:
        return f"{_short(str(path))}: {exc.strerror or exc}"
    if stat.S_ISDIR(st.st_mode):
        return f"{_short(str(path))}: is a directory, expected a file"
    if not stat.S_ISREG(st.st_mode):
        return f"{_short(str(path))}: not a regular file (a FIFO, socket or device)"
    if not os.access(path, os.R_OK):
        return f"{_short(str(path))}: not readable"
    return None


def output_dir(path: Path, option: str = "--out") -> Path:
    """Check that ``path`` is, or can be made, a writable directory; raise :class:`ArgumentError`
    naming the option otherwise. Nothing is created."""
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            raise ArgumentError(f"{option} {_short(str(path))}: exists and is not a directory")
        if not os.access(path, os.W_OK | os.X_OK):
            raise ArgumentError(f"{option} {_short(str(path))}: directory is not writable")
        return path
    _creatable(path, option)
    return path


def output_file(path: Path, option: str) -> Path:
    """Check that ``path`` can be written as a regular file (an existing file is replaced); raise
    :class:`ArgumentError` naming the option otherwise."""
    path = Path(path)
    if path.exists() or path.is_symlink():
        try:
            st = path.stat()
        except OSError as exc:
            raise ArgumentError(f"{option} {_short(str(path))}: {exc.strerror or exc}") from None
        if stat.S_ISDIR(st.st_mode):
            raise ArgumentError(f"{option} {_short(str(path))}: is a directory, expected a file")
        if not stat.S_ISREG(st.st_mode):
            raise ArgumentError(
                f"{option} {_short(str(path))}: not a regular file (a FIFO, socket or device)"
            )
        if not os.access(path, os.W_OK):
            raise ArgumentError(f"{option} {_short(str(path))}: not writable")
        return path
    _creatable(path.parent, option, target=path)
    return path


def _creatable(path: Path, option: str, target: Path | None = None) -> None:
    """The first existing ancestor of ``path`` must be a writable directory."""
    shown = _short(str(target or path))
    probe = path.absolute()
    while not probe.exists():
        if probe.is_symlink():
            raise ArgumentError(f"{option} {shown}: {probe} is a broken link")
        probe = probe.parent
    if not probe.is_dir():
        raise ArgumentError(f"{option} {shown}: {probe} is a file, not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ArgumentError(f"{option} {shown}: {probe} is not writable")


def _short(text: str, limit: int = 80) -> str:
    s = " ".join(text.split())
    return s if len(s) <= limit else s[: limit - 3] + "..."
