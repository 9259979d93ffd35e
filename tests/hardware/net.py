"""Helpers of the tests that talk over loopback: a free UDP port, the command line as a subprocess."""

from __future__ import annotations

import socket
import sys


def free_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cli(*args: str) -> list[str]:
    """``mpc-teleop ARGS`` run by this interpreter."""
    return [sys.executable, "-m", "hardware", *args]
