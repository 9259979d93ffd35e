"""Optional dependencies: the package's extras, imported only when a feature needs them.

The core install (``pip install mpc-teleop``) flies simulated missions and talks MAVLink; the ground
station, the MCAP log, the perceived map and the operator devices need an extra. A feature asks for
its module with :func:`require`; when the extra is missing, the user gets one line naming it (the
command line turns :class:`MissingExtraError` into that line and exit status 2), never a traceback.
"""

from __future__ import annotations

import importlib
import importlib.util
from types import ModuleType

from mpc_teleop.errors import MpcTeleopError


class MissingExtraError(MpcTeleopError):
    """A feature needs an optional dependency that is not installed."""


def available(module: str) -> bool:
    """Whether ``module`` (a top-level package name) can be imported, without importing it."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def require(module: str, extra: str, feature: str) -> ModuleType:
    """Import ``module`` for ``feature``, or raise :class:`MissingExtraError` naming ``extra``.

    Args:
        module: the module to import (``websockets``, ``foxglove``...).
        extra: the extra that installs it (``gui``, ``perception``...).
        feature: what needs it, for the message (``the ground station (--gui)``).
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(
            f"{feature} needs the '{extra}' extra ({exc.name or module} is not installed): "
            f"pip install 'mpc-teleop[{extra}]'"
        ) from None
