"""What ``mpc-teleop sim`` adds around a simulated mission: the MCAP log, the ground station,
wall-clock pacing and the live operator.

``sim`` calls :func:`add_sim_arguments` on its parser, then::

    session = SimSession(args, scenario, config, out)
    Simulation(session.scenario, config, options, sinks=session.sinks, operator=session.operator)
    ... run ...
    session.close(result)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

from hardware import arguments, logs
from mpc_teleop.params import ControllerConfig

from ..extras import available, require
from . import add_arguments as add_gui_arguments
from . import start as start_station
from .config import GroundStationError
from .live import LiveOperator, RealtimePacer


def add_sim_arguments(p: argparse.ArgumentParser) -> None:
    """``--gui`` and its options, ``--realtime``, ``--duration``, ``--log``, ``--no-log``,
    ``--foxglove-port``."""
    add_gui_arguments(p)
    p.add_argument(
        "--realtime",
        action="store_true",
        help="pace the loop at 100 Hz of wall clock; with --gui the page's controls (or a keyboard or "
        "gamepad on the page) fly the MAV instead of the scripted operator",
    )
    p.add_argument(
        "--duration",
        type=arguments.duration,
        default=None,
        help="mission length, s (default: the scenario's)",
    )
    logs.add_arguments(p)


def _mission_options(args: argparse.Namespace) -> dict[str, Any]:
    keep = {}
    for k, v in vars(args).items():
        if k.startswith("_") or k in ("gui_token",) or callable(v):
            continue
        keep[k] = str(v) if isinstance(v, Path) else v
    return keep


class SimSession:
    """The sinks and the operator of one simulated mission, and their clean-up.

    Args:
        args: the parsed ``sim`` options.
        scenario: the mission.
        config: the controller configuration.
        out: the output directory (the log goes to ``out/mission.mcap`` unless ``--log``).
    """

    def __init__(self, args: argparse.Namespace, scenario: Any, config: ControllerConfig, out: Path) -> None:
        if args.duration is not None:
            if not args.duration > 0:
                raise GroundStationError(f"--duration must be positive, got {args.duration}")
            scenario = dataclasses.replace(scenario, duration=float(args.duration))
        self.scenario = scenario
        self.sinks: list[Any] = []
        self.live: LiveOperator | None = None
        interactive = bool(args.realtime and args.gui)
        source = scenario.operator.at
        if interactive:
            self.live = LiveOperator()
            source = self.live
        self.log: logs.MissionLog | None = None
        self.log_path: Path | None = None
        if args.gui:
            require("websockets", "gui", "the ground station (--gui)")
        wants_log = not args.no_log
        if wants_log and args.log is None and args.foxglove_port is None and not available("foxglove"):
            # the default log is skipped on a core install; asking for it by name needs the extra
            print("mission log skipped: the MCAP log needs pip install 'mpc-teleop[gui]'", file=sys.stderr)
            wants_log = False
        if wants_log:
            require("foxglove", "gui", "the MCAP mission log")
            self.log_path = args.log or out / "mission.mcap"
            self.log = logs.MissionLog(
                self.log_path,
                mission={
                    "name": scenario.name,
                    "kind": "sim",
                    "scenario": scenario.name,
                    "law": config.law,
                    "seed": args.seed,
                    "duration": scenario.duration,
                    "interactive": interactive,
                    "config": config.to_dict(),
                    "options": _mission_options(args),
                },
                trajectory=scenario.trajectory,
                world=scenario.world,
                foxglove_port=args.foxglove_port,
            )
            self.sinks.append(self.log.sink)
            source = self.log.record_operator(source)
        self.operator = source
        self.station = None
        try:
            self.station = start_station(
                args,
                scenario.trajectory,
                config,
                name=scenario.name,
                world=scenario.world,
                operator=self.live,
            )
        except Exception:
            if self.log is not None:
                self.log.close()
            raise
        if self.station is not None:
            self.sinks.append(self.station.sink)
        self.pacer: RealtimePacer | None = None
        if args.realtime:
            # every control period is paced (the runtime's pacer), not only tele-operation's
            self.pacer = RealtimePacer(config.timestep)
            if self.station is not None:
                pacer = self.pacer
                self.station.late_steps = lambda: pacer.late_steps
            if not interactive:
                print(
                    "realtime: the scripted operator flies (add --gui to fly from the page)", file=sys.stderr
                )

    @property
    def pace(self) -> Any:
        """The runtime's pacer (``RealtimePacer.wait``) with ``--realtime``, else None."""
        return self.pacer.wait if self.pacer is not None else None

    def add_figures(self, summary: dict[str, Any]) -> None:
        """With ``--realtime``: the pacing's figures into the run's summary (``late_steps`` and
        ``realtime``: see :meth:`RealtimePacer.stats`)."""
        if self.pacer is not None:
            stats = self.pacer.stats()
            summary["late_steps"] = stats["late_steps"]
            summary["realtime"] = stats

    def close(self, result: Any = None) -> None:
        """Stop the ground station and finish the log (with the summary when given)."""
        if self.station is not None:
            self.station.stop()
            self.station = None
        if self.log is not None:
            summary = dict(result.summary) if result is not None else None
            if summary is not None:
                self.add_figures(summary)
            self.log.close(summary, t=self.scenario.duration)
            self.log = None
