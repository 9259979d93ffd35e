"""The ground station (section IV-C): the operator's web page, fed by a rosbridge-compatible
WebSocket server, beside ``mpc-teleop sim`` and ``mpc-teleop fly``.

A command that flies a mission uses it in three calls::

    gui.add_arguments(parser)                     # --gui, --gui-host, --gui-port, ...
    station = gui.start(args, trajectory, config, name="fly")   # None without --gui
    ...Simulation(sinks=[station.sink]) or the onboard loop calling station.sink(t, state, diag, cmd)
    station.stop()
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from mpc_teleop.params import ControllerConfig
from mpc_teleop.trajectory import Trajectory

from ..extras import require
from .config import GroundStationConfig, GroundStationError, is_loopback
from .live import LiveOperator, RealtimePacer

if TYPE_CHECKING:
    from .rosbridge import RosbridgeServer
    from .station import GroundStation

#: the servers need the ``gui`` extra (websockets); they are imported when first used
_SERVERS = {"GroundStation": "station", "RosbridgeServer": "rosbridge"}

__all__ = [
    "GroundStation",
    "GroundStationConfig",
    "GroundStationError",
    "LiveOperator",
    "RealtimePacer",
    "RosbridgeServer",
    "add_arguments",
    "config_from_args",
    "is_loopback",
    "start",
]


def __getattr__(name: str) -> Any:
    if name in _SERVERS:
        require("websockets", "gui", "the ground station")
        module = __import__(f"{__name__}.{_SERVERS[name]}", fromlist=[name])
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ground-station options of a flying command."""
    d = GroundStationConfig()
    g = p.add_argument_group("ground station (the operator's web page)")
    g.add_argument("--gui", action="store_true", help="serve the operator's page and its telemetry")
    g.add_argument(
        "--gui-host",
        default=d.host,
        help=f"interface to bind (default {d.host}; 0.0.0.0 serves the LAN and then needs the token)",
    )
    g.add_argument(
        "--gui-port", type=int, default=d.http_port, help=f"page HTTP port (default {d.http_port})"
    )
    g.add_argument(
        "--gui-ws-port", type=int, default=d.ws_port, help=f"rosbridge WebSocket port (default {d.ws_port})"
    )
    g.add_argument(
        "--gui-token",
        default=None,
        help="access token for commands (and for everything on the LAN); default: a random one, printed",
    )
    g.add_argument(
        "--gui-origin",
        action="append",
        default=[],
        metavar="ORIGIN",
        help="also let pages from this origin (http://host:port, or '*') open the WebSocket; "
        "default: the page's own origin only",
    )
    g.add_argument(
        "--gui-rate",
        type=float,
        default=d.telemetry_rate_hz,
        help=f"telemetry rate, Hz (default {d.telemetry_rate_hz:g})",
    )


def config_from_args(args: argparse.Namespace) -> GroundStationConfig:
    """The :class:`GroundStationConfig` the options describe (raises GroundStationError)."""
    return GroundStationConfig(
        host=args.gui_host,
        ws_port=args.gui_ws_port,
        http_port=args.gui_port,
        token=args.gui_token or "",
        telemetry_rate_hz=args.gui_rate,
        allowed_origins=tuple(getattr(args, "gui_origin", None) or ()),
    ).with_token()


def start(
    args: argparse.Namespace,
    trajectory: Trajectory,
    controller_config: ControllerConfig | None = None,
    *,
    name: str = "mission",
    world: Any = None,
    operator: LiveOperator | None = None,
    announce: bool = True,
    gui_switch: Any = None,
) -> GroundStation | None:
    """Start the ground station if ``--gui`` was given; None otherwise. The caller adds
    ``station.sink`` to its telemetry sinks and calls ``station.stop()`` at the end."""
    if not getattr(args, "gui", False):
        return None
    require("websockets", "gui", "the ground station (--gui)")
    from .station import GroundStation

    station = GroundStation(
        config_from_args(args),
        trajectory,
        controller_config or ControllerConfig(),
        name=name,
        world=world,
        operator=operator,
        gui_switch=gui_switch,
    ).start()
    if announce:
        station.announce()
    return station
