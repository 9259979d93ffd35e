"""The ground station: the rosbridge server, the page's HTTP server and the telemetry sink."""

from __future__ import annotations

import math
import socket
import sys
from collections import deque
from collections.abc import Callable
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

CONTROL_TOPIC = "/mpc_teleop/control"
CONTROL_TYPE = "mpc_teleop/Control"
GET_CONTROL_SERVICE = "/mpc_teleop/get_control"
TAKE_CONTROL_SERVICE = "/mpc_teleop/take_control"
RELEASE_CONTROL_SERVICE = "/mpc_teleop/release_control"
GUI_SWITCH_TOPIC = "/mpc_teleop/gui_switch"
GUI_SWITCH_TYPE = "mpc_teleop/GuiSwitch"


class ControlArbiter:
    """One page flies at a time. A page takes control when nobody has it (by asking, or by flying
    first); taking it from the page that has it is explicit (``takeover: true``, the page's "take over" button) and is announced to
    every page; a page releases it with its button or by closing. Runs in the server thread.

    Args:
        announce: called with the control message (``holder``, ``address``, ``handovers``) at every
            change, for the latched control topic.
    """

    def __init__(self, announce: Any) -> None:
        self.announce = announce
        self.holder: int | None = None
        self.address = ""
        self.handovers = 0

    def message(self) -> dict[str, Any]:
        return {"holder": self.holder, "address": self.address, "handovers": self.handovers}

    def allows(self, client: ClientInfo) -> bool:
        return self.holder == client.id

    def get(self, args: dict[str, Any], client: ClientInfo) -> dict[str, Any]:
        return {**self.message(), "you": client.id, "authorized": client.authorized}

    def take(self, args: dict[str, Any], client: ClientInfo) -> dict[str, Any]:
        takeover = args.get("takeover", False)
        if not isinstance(takeover, bool):
            raise ValueError("takeover must be true or false")
        if self.holder is not None and self.holder != client.id:
            if not takeover:
                raise ValueError(f"page {self.holder} has control; take it over explicitly")
            self.handovers += 1
        if self.holder != client.id:
            self.holder, self.address = client.id, client.address
            self.announce(self.message())
        return self.get(args, client)

    def release(self, args: dict[str, Any], client: ClientInfo) -> dict[str, Any]:
        if self.holder == client.id:
            self.holder, self.address = None, ""
            self.announce(self.message())
        return self.get(args, client)

    def disconnected(self, client: ClientInfo) -> None:
        self.release({}, client)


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
        gui_switch: the remote's GUI switch (``fly`` with MANUAL_CONTROL or RC_CHANNELS), read at
            the telemetry rate; None: no remote.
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
        gui_switch: Callable[[], bool] | None = None,
    ) -> None:
        self.config = config.with_token()
        self.gui_switch = gui_switch
        self._switch_on: bool | None = None
        self.trajectory = trajectory
        self.operator = operator
        self.mission = mission_message(
            name, trajectory, controller_config, world=world, interactive=operator is not None
        )
        self.server = RosbridgeServer(self.config)
        self.server.advertise(TELEMETRY_TOPIC, TELEMETRY_TYPE)
        self.server.advertise(MISSION_TOPIC, MISSION_TYPE, latched=True)
        self.server.advertise(GUI_SWITCH_TOPIC, GUI_SWITCH_TYPE, latched=True)
        self.control = ControlArbiter(lambda msg: self.server.publish(CONTROL_TOPIC, msg))
        self.server.advertise(CONTROL_TOPIC, CONTROL_TYPE, latched=True)
        self.server.add_service(GET_CONTROL_SERVICE, CONTROL_TYPE, self.control.get, protected=False)
        self.server.add_service(TAKE_CONTROL_SERVICE, CONTROL_TYPE, self.control.take, protected=True)
        self.server.add_service(RELEASE_CONTROL_SERVICE, CONTROL_TYPE, self.control.release, protected=True)
        self.server.on_disconnect(self.control.disconnected)
        if operator is not None:
            self.server.on_publish(OPERATOR_TOPIC, OPERATOR_TYPE, self._operator_input, protected=True)
        self.server.add_service(MISSION_SERVICE, MISSION_TYPE, lambda a, c: self.mission, protected=False)
        self.server.add_service(TRACK_SERVICE, "mpc_teleop/Track", self._track_service, protected=False)
        self.server.add_service(STATUS_SERVICE, "mpc_teleop/Status", self._status_service, protected=False)
        self.period = 1.0 / self.config.telemetry_rate_hz
        self._next_t = -math.inf
        self._seq = 0
        self._fallbacks = 0
        # the loop's late-step count (a real-time run's pacer), shown on the page; None: not paced
        self.late_steps: Callable[[], int] | None = None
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
        self.server.publish(CONTROL_TOPIC, self.control.message())
        try:
            self.page = PageServer(
                self.config.host,
                self.config.http_port,
                self._page_config,
                timeout=self.config.http_timeout,
                backlog=self.config.http_backlog,
            )
        except Exception:
            self.server.stop()
            raise
        self.http_port = self.page.start()
        self.server.page_port = self.http_port  # the page's own origin may open the WebSocket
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
        late = self.late_steps() if self.late_steps is not None else None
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
                late_steps=late,
            )
        except Exception as exc:  # telemetry must never break the loop
            self.server.stats.errors.append(f"telemetry: {exc!r}"[:200])
            return
        self._seq += 1
        self.last_message = msg
        self.publish_gui_switch()
        if msg["position"] is not None:
            self._track.append([round(v, 3) for v in msg["position"]])
        self.server.publish(TELEMETRY_TOPIC, msg)

    def publish_gui_switch(self) -> None:
        """The remote's second switch (section IV-C: it modifies the behaviour of the GUI), on the
        latched GUI-switch topic whenever it changes; the page then shows its map view."""
        if self.gui_switch is None:
            return
        try:
            on = bool(self.gui_switch())
        except Exception as exc:  # the switch's source must never break the loop
            self.server.stats.errors.append(f"gui switch: {exc!r}"[:200])
            return
        if on != self._switch_on:
            self._switch_on = on
            self.server.publish(GUI_SWITCH_TOPIC, {"on": on})

    # --- services and handlers (server thread) -----------------------------------------------------
    def _operator_input(self, msg: dict[str, Any], client: ClientInfo) -> None:
        """Operator input flies only from the page that has control; the first page to fly takes
        it when nobody has it (taking it from another page is explicit: ``take_control``)."""
        if self.control.holder is None:
            self.control.take({}, client)
        if not self.control.allows(client):
            raise ValueError(f"page {self.control.holder} has control; take it over first")
        if self.operator is not None:  # registered only with an operator
            self.operator.receive(msg, client)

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
            "control_topic": CONTROL_TOPIC,
            "gui_switch_topic": GUI_SWITCH_TOPIC,
            "get_control_service": GET_CONTROL_SERVICE,
            "take_control_service": TAKE_CONTROL_SERVICE,
            "release_control_service": RELEASE_CONTROL_SERVICE,
        }
