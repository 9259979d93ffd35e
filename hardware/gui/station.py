"""The ground station: the rosbridge server, the page's HTTP server and the telemetry sink."""

from __future__ import annotations

import math
import socket
import sys
from collections import deque
from typing import Any

from mpc_teleop.controller import Diagnostics
from mpc_teleop.params import ControllerConfig
from mpc_teleop.state import AttitudeCommand, VehicleState
from mpc_teleop.trajectory import Trajectory

from ..telemetry import (
    MISSION_SERVICE,
    MISSION_TOPIC,
    MISSION_TYPE,
    OPERATOR_TOPIC,
    OPERATOR_TYPE,
    STATUS_SERVICE,
    TELEMETRY_TOPIC,
    TELEMETRY_TYPE,
    TRACK_SERVICE,
    mission_message,
    telemetry_message,
)
from .config import GroundStationConfig
from .live import LiveOperator
from .rosbridge import ClientInfo, RosbridgeServer
from .webpage import PageServer


def _lan_address() -> str:
    """This machine's address on its default route (no packet is sent), else 127.0.0.1."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.connect(("10.255.255.255", 1))
        return str(s.getsockname()[0])
    except OSError:
        return "127.0.0.1"
    finally:
        s.close()


class GroundStation:
    """Serves the operator's page and streams the mission's telemetry to it.

    The control loop calls :meth:`sink` at every step (100 Hz). At ``telemetry_rate_hz`` of mission
    time, the sink builds a telemetry message (a few tens of µs) and hands it to the server
    thread through a bounded inbox; it never waits for the network.

    Args:
        config: servers and limits (a token is generated if none is set).
        trajectory: the reference trajectory T.
        controller_config: thresholds and limits shown on the page.
        name: the mission's name.
        world: the simulator's world, for the top view's obstacles (None: none drawn).
        operator: the live operator fed by the page (interactive simulation); None: the page
            shows telemetry only and refuses operator input.
    """

    def __init__(
        self,
        config: GroundStationConfig,
        trajectory: Trajectory,
        controller_config: ControllerConfig,
        *,
        name: str = "mission",
        world: Any = None,
        operator: LiveOperator | None = None,
    ) -> None:
        self.config = config.with_token()
        self.trajectory = trajectory
        self.operator = operator
        self.mission = mission_message(
            name, trajectory, controller_config, world=world, interactive=operator is not None
        )
        self.server = RosbridgeServer(self.config)
        self.server.advertise(TELEMETRY_TOPIC, TELEMETRY_TYPE)
        self.server.advertise(MISSION_TOPIC, MISSION_TYPE, latched=True)
        if operator is not None:
            self.server.on_publish(OPERATOR_TOPIC, OPERATOR_TYPE, operator.receive, protected=True)
        self.server.add_service(MISSION_SERVICE, MISSION_TYPE, lambda a, c: self.mission, protected=False)
        self.server.add_service(TRACK_SERVICE, "mpc_teleop/Track", self._track_service, protected=False)
        self.server.add_service(STATUS_SERVICE, "mpc_teleop/Status", self._status_service, protected=False)
        self.period = 1.0 / self.config.telemetry_rate_hz
        self._next_t = -math.inf
        self._seq = 0
        self._fallbacks = 0
        self._track: deque[list[float]] = deque(maxlen=5000)
        self.last_message: dict[str, Any] | None = None
        self.page: PageServer | None = None
        self.ws_port = 0
        self.http_port = 0

    # --- life --------------------------------------------------------------------------------------
    def start(self) -> GroundStation:
        """Start both servers (raises :class:`GroundStationError` if a port is taken)."""
        self.ws_port = self.server.start()
        self.server.publish(MISSION_TOPIC, self.mission)
        try:
            self.page = PageServer(self.config.host, self.config.http_port, self._page_config)
        except Exception:
            self.server.stop()
            raise
        self.http_port = self.page.start()
        return self

    def stop(self) -> None:
        """Stop both servers (idempotent)."""
        if self.page is not None:
            self.page.stop()
            self.page = None
        self.server.stop()

    def __enter__(self) -> GroundStation:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    @property
    def url(self) -> str:
        """The page's address, with the token in the fragment (kept out of server logs)."""
        host = self.config.host
        if host in ("0.0.0.0", "::", ""):
            host = _lan_address()
        return f"http://{host}:{self.http_port}/#token={self.config.token}"

    def announce(self, stream: Any = None) -> None:
        """Print where the page is (one line) on ``stream`` (default stderr)."""
        stream = stream or sys.stderr
        where = "on the LAN" if self.config.on_lan else "on this machine only"
        print(
            f"ground station {where}: open {self.url}  (rosbridge ws port {self.ws_port})",
            file=stream,
            flush=True,
        )

    # --- the control loop's side -------------------------------------------------------------------
    def sink(self, t: float, state: VehicleState, diagnostics: Diagnostics, command: AttitudeCommand) -> None:
        """Telemetry sink of the simulator and of ``fly``: ``sink(t, state, diagnostics, command)``."""
        if diagnostics.fallback:
            self._fallbacks += 1
        if t + 1e-9 < self._next_t:
            return
        self._next_t = t + self.period if t - self._next_t > self.period else self._next_t + self.period
        link = self.operator.link_age if self.operator is not None else None
        try:
            msg = telemetry_message(
                t,
                state,
                diagnostics,
                command,
                self.trajectory,
                seq=self._seq,
                fallbacks=self._fallbacks,
                operator_link=link,
            )
        except Exception as exc:  # telemetry must never break the loop
            self.server.stats.errors.append(f"telemetry: {exc!r}"[:200])
            return
        self._seq += 1
        self.last_message = msg
        if msg["position"] is not None:
            self._track.append([round(v, 3) for v in msg["position"]])
        self.server.publish(TELEMETRY_TOPIC, msg)

    # --- services (server thread) ------------------------------------------------------------------
    def _track_service(self, args: dict[str, Any], client: ClientInfo) -> dict[str, Any]:
        return {"points": list(self._track)}

    def _status_service(self, args: dict[str, Any], client: ClientInfo) -> dict[str, Any]:
        s = self.server.stats
        return {
            "published": s.published,
            "inbox_dropped": s.inbox_dropped,
            "clients": s.clients,
            "connections": s.connections,
            "refused_connections": s.refused_connections,
            "refused_messages": s.refused_messages,
            "errors": list(s.errors),
            "operator_inputs": self.operator.received if self.operator is not None else 0,
        }

    def _page_config(self) -> dict[str, Any]:
        return {
            "ws_port": self.ws_port,
            "telemetry_topic": TELEMETRY_TOPIC,
            "mission_topic": MISSION_TOPIC,
            "operator_topic": OPERATOR_TOPIC,
            "mission_service": MISSION_SERVICE,
            "track_service": TRACK_SERVICE,
            "rate_hz": self.config.telemetry_rate_hz,
            "interactive": self.operator is not None,
            "token_required_for_read": self.config.read_needs_token,
            "deadman_timeout": self.config.deadman_timeout,
        }
