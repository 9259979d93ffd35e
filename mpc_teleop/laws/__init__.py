"""Speed laws, selected by name (``ControllerConfig.law`` or ``--law``)."""

from __future__ import annotations

from collections.abc import Callable

from ..errors import ConfigError
from ..params import ControllerConfig
from ..trajectory import Trajectory
from .analytic import AnalyticLaw
from .base import LawInput, SpeedDecision, SpeedLaw

LawFactory = Callable[[ControllerConfig, Trajectory], SpeedLaw]


def _mpc(config: ControllerConfig, trajectory: Trajectory) -> SpeedLaw:
    from .mpc import MpcLaw  # imported on demand: it loads the QP solvers

    return MpcLaw(config, trajectory)


def available_laws() -> dict[str, LawFactory]:
    """Name -> factory of every speed law that can be built here."""
    laws: dict[str, LawFactory] = {"analytic": AnalyticLaw}
    try:
        from . import mpc  # noqa: F401
    except ImportError:
        pass
    else:
        laws["mpc"] = _mpc
    return laws


def make_law(name: str, config: ControllerConfig, trajectory: Trajectory) -> SpeedLaw:
    """Build the law called ``name``; an unknown name raises :class:`ConfigError` listing the known ones."""
    laws = available_laws()
    if name not in laws:
        raise ConfigError(f"unknown speed law '{name}' (available: {', '.join(sorted(laws))})")
    return laws[name](config, trajectory)


__all__ = ["AnalyticLaw", "LawInput", "SpeedDecision", "SpeedLaw", "available_laws", "make_law"]
