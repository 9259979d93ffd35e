"""A PX4-style simulated autopilot: the simulator's plant behind real MAVLink on UDP.

What a client sees, as with PX4 SITL:

* **Links and roles.** Two links, each with its own role and its own message rates: the onboard
  link (the companion computer, PX4's offboard-API port 14540) and the ground-station link (PX4's
  port 14550). The autopilot *sends* to those ports (``udpout``) and clients listen (``udpin``),
  so MAVSDK (``udpin://0.0.0.0:14540``), QGroundControl and ``mpc-teleop fly`` with their defaults
  find it. A ``udpin`` link also works (the client must then speak first).
* **Telemetry** per link (Hz, onboard / ground station): HEARTBEAT 1/1, SYS_STATUS 1/1,
  BATTERY_STATUS 0.5/0.5, ATTITUDE 0/20, ATTITUDE_QUATERNION (with body rates) 100/10,
  LOCAL_POSITION_NED 50/10, GLOBAL_POSITION_INT 0/5, HOME_POSITION 0.5/0.5, EXTENDED_SYS_STATE 2/2.
  MAV_CMD_SET_MESSAGE_INTERVAL changes the rate on the link it came from only, and is ACCEPTED only
  for these messages (DENIED otherwise); MAV_CMD_GET_MESSAGE_INTERVAL answers MESSAGE_INTERVAL;
  MAV_CMD_REQUEST_MESSAGE sends one of them, or AUTOPILOT_VERSION, once. PING and TIMESYNC are
  answered; with ``timesync_hz`` it also sends TIMESYNC requests on the onboard link, as ArduPilot
  does, and reports the round trip and the clock offset its client's answers give; the parameter protocol (PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET) serves a
  minimal PX4 parameter set (:func:`default_parameters`). COMMAND_ACK names its requester.
* **Modes** (MAV_CMD_DO_SET_MODE with PX4's custom modes): POSCTL and AUTO.LOITER (HOLD) hold the
  position, AUTO.TAKEOFF climbs to MIS_TAKEOFF_ALT (or MAV_CMD_NAV_TAKEOFF's altitude) and then
  holds, AUTO.LAND descends at MPC_LAND_SPEED and disarms on touchdown, AUTO.RTL climbs to
  RTL_RETURN_ALT, flies home, lands and disarms, OFFBOARD follows setpoints (entered only after
  they have streamed). Every other mode is DENIED. MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_LAND and
  MAV_CMD_NAV_RETURN_TO_LAUNCH select the matching mode.
* **Offboard setpoints**: SET_ATTITUDE_TARGET with attitude (yaw rate as feed-forward or not) or
  body rates, and normalised thrust; SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED) with
  position, velocity and acceleration feed-forward, yaw or yaw rate. With no setpoint for
  COM_OF_LOSS_T the offboard-loss action runs (COM_OBL_RC_ACT: hold, land or RTL).
* **Arming** is refused in AUTO.LAND and AUTO.RTL, in OFFBOARD without a setpoint stream and after a
  crash; disarming is refused in the air unless forced (param2 21196). A disarmed vehicle in the air
  falls.
* **Collisions**: every obstacle of the world (walls, ceiling, crates) and the floor (touching it
  faster than ``crash_speed``) is a crash: the vehicle stops at the surface, disarms, says so
  (STATUSTEXT, critical) and falls; it cannot move into an obstacle.
* MAV_CMD_INJECT_FAILURE cuts the position telemetry or every output (the failsafe tests);
  MANUAL_CONTROL and STATUSTEXT are forwarded between the two links, as a MAVLink router would.

Extension: another module adds telemetry with :meth:`SimulatedAutopilot.add_stream` (a
:class:`Stream` has per-role default rates and obeys SET_MESSAGE_INTERVAL like the built-in ones)
and per-step work with ``step_hooks`` (called after each plant step with the autopilot).

Lockstep (off by default): the plant advances one control step per setpoint received, and free-runs
in real time when none arrives for ``lockstep_timeout``, so a test can fly a mission faster than
real time with exactly one command per step.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from mpc_teleop.guidance import acceleration_to_attitude, pd_feedforward
from mpc_teleop.params import GuidanceParams, VehicleParams
from mpc_teleop.state import AttitudeCommand, wrap_angle

from ..sim.plant import PlantParams, QuadrotorPlant
from ..sim.world import World
from . import messages as m
from .autopilot_params import Parameter, ParameterTable, ParamType, encode_value, param_id
from .connection import Link
from .errors import ParamError
from .frames import controller_quaternion, convert, mavlink_attitude, yaw_rate_from_body_rate
from .sensor_stream import SensorStream

#: PX4's default SITL home (lat, lon in degrees, altitude AMSL in m); the local frame's origin
HOME_GEO = (47.397742, 8.545594, 488.0)
EARTH_RADIUS = 6378137.0  # m
#: COM_OBL_RC_ACT values this autopilot acts on, and what they do
OFFBOARD_LOSS_ACTIONS = {"hold": 5, "land": 4, "rtl": 3}
#: AUTOPILOT_VERSION capabilities: COMMAND_INT, SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED,
#: PARAM_ENCODE_BYTEWISE, MAVLINK2
CAPABILITIES = 8 | 128 | 256 | 4096 | 8192
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0, official release


class Role(StrEnum):
    """What a link is for; each role has its own default rates."""

    ONBOARD = "onboard"
    GCS = "gcs"


@dataclass(frozen=True)
class SitlParams:
    """The simulated autopilot.

    Attributes:
        timestep: plant step, s.
        hover_thrust: normalised thrust that holds the vehicle (PX4 MPC_THR_HOVER), 0..1.
        attitude_hz, position_hz: ATTITUDE_QUATERNION and LOCAL_POSITION_NED rates on the onboard
            link, Hz.
        offboard_loss_timeout: PX4 COM_OF_LOSS_T, s.
        offboard_loss_action: "hold", "land" or "rtl" (PX4 COM_OBL_RC_ACT 5, 4, 3).
        offboard_stream_window: setpoints must have arrived within this before OFFBOARD is accepted, s.
        land_speed: descent speed of its own landing (PX4 MPC_LAND_SPEED), m/s.
        takeoff_altitude: climb of AUTO.TAKEOFF above home (PX4 MIS_TAKEOFF_ALT), m.
        takeoff_speed: climb speed of AUTO.TAKEOFF and RTL (PX4 MPC_TKO_SPEED), m/s.
        return_altitude: height above home at which RTL flies home (PX4 RTL_RETURN_ALT), m.
        cruise_speed: horizontal speed of RTL, m/s.
        timesync_hz: TIMESYNC requests per second on the onboard link (0: none, PX4's way; ArduPilot
            sends them), Hz.
        lockstep: step once per setpoint (see the module docstring).
        lockstep_timeout: in lockstep, free-run in real time after this long without a setpoint, wall s.
        collision_radius: the centre this close to an obstacle is a crash, m.
        crash_speed: touching the floor faster than this is a crash, m/s.
        system_id: our MAVLink system id (MAV_SYS_ID).
    """

    timestep: float = 0.01
    hover_thrust: float = 0.5
    attitude_hz: float = 100.0
    position_hz: float = 50.0
    offboard_loss_timeout: float = 1.0
    offboard_loss_action: str = "hold"
    offboard_stream_window: float = 0.5
    land_speed: float = 0.7
    takeoff_altitude: float = 2.5
    takeoff_speed: float = 1.5
    return_altitude: float = 3.0
    cruise_speed: float = 2.0
    timesync_hz: float = 0.0
    lockstep: bool = False
    lockstep_timeout: float = 0.1
    collision_radius: float = 0.3
    crash_speed: float = 3.0
    system_id: int = 1
    plant: PlantParams = field(default_factory=PlantParams)

    def __post_init__(self) -> None:
        if not 0.0 < self.hover_thrust < 1.0:
            raise ParamError(f"SitlParams.hover_thrust = {self.hover_thrust}: allowed range is (0, 1)")
        for name in (
            "timestep",
            "attitude_hz",
            "position_hz",
            "offboard_loss_timeout",
            "land_speed",
            "takeoff_altitude",
            "takeoff_speed",
            "return_altitude",
            "cruise_speed",
            "crash_speed",
        ):
            if not getattr(self, name) > 0:
                raise ParamError(f"SitlParams.{name} = {getattr(self, name)}: must be positive")
        if self.offboard_loss_action not in OFFBOARD_LOSS_ACTIONS:
            raise ParamError(
                f"SitlParams.offboard_loss_action = {self.offboard_loss_action!r}: "
                f"one of {', '.join(OFFBOARD_LOSS_ACTIONS)}"
            )
        if not 0.0 <= self.timesync_hz <= 100.0:
            raise ParamError(f"SitlParams.timesync_hz = {self.timesync_hz}: allowed range is [0, 100] Hz")
        if not 1 <= self.system_id <= 255:
            raise ParamError(f"SitlParams.system_id = {self.system_id}: allowed range is [1, 255]")


def default_parameters(p: SitlParams) -> ParameterTable:
    """The PX4 parameters this autopilot serves (and reads while it flies)."""
    return ParameterTable(
        [
            Parameter("MPC_THR_HOVER", p.hover_thrust, ParamType.REAL32, 0.1, 0.8),
            Parameter("COM_OF_LOSS_T", p.offboard_loss_timeout, ParamType.REAL32, 0.0, 60.0),
            Parameter("COM_OBL_RC_ACT", OFFBOARD_LOSS_ACTIONS[p.offboard_loss_action], ParamType.INT32, 3, 5),
            Parameter("MIS_TAKEOFF_ALT", p.takeoff_altitude, ParamType.REAL32, 0.5, 20.0),
            Parameter("MPC_TKO_SPEED", p.takeoff_speed, ParamType.REAL32, 0.5, 5.0),
            Parameter("MPC_LAND_SPEED", p.land_speed, ParamType.REAL32, 0.2, 3.0),
            Parameter("RTL_RETURN_ALT", p.return_altitude, ParamType.REAL32, 0.5, 50.0),
            Parameter("MAV_SYS_ID", p.system_id, ParamType.INT32, 1, 255, read_only=True),
        ]
    )


@dataclass(frozen=True)
class Stream:
    """A telemetry message the autopilot can stream.

    Attributes:
        msg_id: its MAVLink id (the key of SET_MESSAGE_INTERVAL).
        name: its MAVLink name.
        build: ``build(mav)`` -> the message to send now, or None (nothing to say, e.g. no data).
        default_hz: the rate per role, Hz (0: off until a client asks).
    """

    msg_id: int
    name: str
    build: Callable[[Any], Any]
    default_hz: dict[Role, float]


class LinkState:
    """One link of the autopilot: its role, its own rates and when each message is next due."""

    def __init__(self, link: Link, role: Role) -> None:
        self.link = link
        self.role = role
        self.rates: dict[int, float] = {}
        self.next_due: dict[int, float] = {}


@dataclass(frozen=True)
class Setpoint:
    """The last offboard setpoint, in the controller's frames (ENU/FLU).

    ``kind`` is "attitude" (roll, pitch, yaw, yaw_rate feed-forward or None, thrust), "rates" (FRD
    body rates and thrust) or "local" (position, velocity, acceleration, each None when ignored;
    yaw or yaw_rate, None when ignored).
    """

    kind: str
    thrust: float = 0.0  # N
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float | None = None
    yaw_rate: float | None = None
    body_rates: tuple[float, float, float] = (0.0, 0.0, 0.0)  # FRD, rad/s
    position: np.ndarray | None = None
    velocity: np.ndarray | None = None
    acceleration: np.ndarray | None = None


class SimulatedAutopilot:
    """The plant, a PX4-like mode logic and its MAVLink links.

    Args:
        world: obstacles (collisions and clearance are measured against its exact geometry).
        start: spawn position, ENU, m (above ``ground``: spawned flying, armed and holding its
            position in POSCTL, as a vehicle a pilot has flown there).
        yaw: spawn yaw, ENU, rad.
        onboard: the link to the companion computer.
        gcs: the link to the ground station, or None.
        params: see :class:`SitlParams`.
        seed: seed of the plant's random draws.
        ground: height of the floor, m.
        sensors: the simulated IMU, telemeter and camera to publish on the onboard link
            (:class:`~hardware.mavlink.sensor_stream.SensorStream`); with an IMU, it also sends the
            onboard link's ATTITUDE_QUATERNION (the IMU's attitude estimate) in place of the plant's.
    """

    def __init__(
        self,
        world: World,
        start: Any,
        yaw: float,
        onboard: Link,
        gcs: Link | None = None,
        params: SitlParams | None = None,
        seed: int = 0,
        ground: float = 0.0,
        sensors: SensorStream | None = None,
    ) -> None:
        self.p = params or SitlParams()
        self.sensors = sensors
        self.world = world
        self._obstacles = world.without("floor")  # the floor is landed on, not collided with
        self.plant = QuadrotorPlant(self.p.plant, np.asarray(start, dtype=float), yaw, seed=seed)
        self.ground = float(ground)
        self.onboard = onboard
        self.gcs = gcs
        self.links = [LinkState(onboard, Role.ONBOARD)] + ([LinkState(gcs, Role.GCS)] if gcs else [])
        self.params = default_parameters(self.p)
        self.mode = m.px4_custom_mode("POSCTL")
        self.landed = bool(self.plant.position[2] <= self.ground + 0.01)
        self.armed = not self.landed
        self.crashed = False
        self.in_contact = False
        self.time = 0.0
        self.setpoint: AttitudeCommand | None = None  # the last attitude-type setpoint, as a command
        self.offboard: Setpoint | None = None
        self.setpoint_time = -math.inf
        self.setpoint_wall = -math.inf
        self.hold_target: np.ndarray | None = None
        self.home = self.plant.position.copy()
        self.home[2] = self.ground
        self.goal: np.ndarray | None = None  # the moving target of takeoff, landing and RTL
        self.takeoff_height = self.p.takeoff_altitude
        self._rate_attitude = (0.0, 0.0)  # integrated roll, pitch of body-rate setpoints
        self._rtl_altitude = 0.0  # height when RTL started, m
        self.position_off = False
        self.output_off = False
        self.flew = False
        self.stop = False
        self.battery_used = 0.0  # mAh
        self.events: list[dict[str, Any]] = []
        self.crashes: list[dict[str, Any]] = []
        self.counts: dict[str, int] = {"setpoints": 0, "odometry_in": 0, "vision_in": 0}
        self._timesync_requests = m.TimesyncRequests()
        self._next_timesync = 0.0  # simulated time of the next request, s
        self.timesync: list[tuple[float, float]] = []  # (round trip, client clock - ours), s
        self.rows: list[tuple[float, ...]] = []
        self.guidance = GuidanceParams()
        self.vehicle = VehicleParams(mass=self.p.plant.mass, gravity=self.p.plant.gravity, max_thrust=40.0)
        self.step_hooks: list[Callable[[SimulatedAutopilot], None]] = []
        self.streams: dict[int, Stream] = {}
        for stream in self._standard_streams():
            self.add_stream(stream)

    # -- streams -------------------------------------------------------------------------------
    def add_stream(self, stream: Stream) -> None:
        """Stream a message on every link at its role's default rate (see :class:`Stream`)."""
        self.streams[stream.msg_id] = stream
        for ls in self.links:
            ls.rates[stream.msg_id] = float(stream.default_hz.get(ls.role, 0.0))
            ls.next_due[stream.msg_id] = self.time

    def _standard_streams(self) -> list[Stream]:
        on, gcs = Role.ONBOARD, Role.GCS
        return [
            Stream(0, "HEARTBEAT", self._heartbeat, {on: 1.0, gcs: 1.0}),
            Stream(1, "SYS_STATUS", self._sys_status, {on: 1.0, gcs: 1.0}),
            Stream(147, "BATTERY_STATUS", self._battery_status, {on: 0.5, gcs: 0.5}),
            # position first: the attitude sample is the onboard runner's lockstep tick
            Stream(32, "LOCAL_POSITION_NED", self._local_position, {on: self.p.position_hz, gcs: 10.0}),
            Stream(30, "ATTITUDE", self._attitude, {on: 0.0, gcs: 20.0}),
            Stream(31, "ATTITUDE_QUATERNION", self._attitude_quaternion, {on: self.p.attitude_hz, gcs: 10.0}),
            Stream(33, "GLOBAL_POSITION_INT", self._global_position, {on: 0.0, gcs: 5.0}),
            Stream(242, "HOME_POSITION", self._home_position, {on: 0.5, gcs: 0.5}),
            Stream(245, "EXTENDED_SYS_STATE", self._extended_sys_state, {on: 2.0, gcs: 2.0}),
        ]

    # -- modes ---------------------------------------------------------------------------------
    @property
    def mode_name(self) -> str:
        return m.mode_name(m.Autopilot.PX4, self.mode)

    def _log(self, text: str, severity: int = m.MAV_SEVERITY_INFO) -> None:
        self.events.append({"t": round(self.time, 3), "event": text})
        self._statustext(text, severity)

    def _statustext(self, text: str, severity: int = m.MAV_SEVERITY_INFO) -> None:
        for ls in self.links:
            if not self.output_off:
                ls.link.send(lambda mav: mav.statustext_encode(severity, text[:50].encode()))

    def _set_mode(self, custom: int, why: str) -> None:
        if custom != self.mode:
            before = self.mode_name
            self.mode = custom
            name = self.mode_name
            if name in ("AUTO.LOITER", "POSCTL"):
                self.hold_target = self.plant.position.copy()
            if name in ("AUTO.TAKEOFF", "AUTO.LAND", "AUTO.RTL"):
                self.goal = self.plant.position.copy()
                self._rtl_altitude = float(self.plant.position[2])
            if name == "OFFBOARD":
                self._rate_attitude = (self.plant.roll, self.plant.pitch)
            self._log(f"mode {before} -> {name} ({why})")

    def _arm_refusal(self) -> str | None:
        """Why arming is refused now, or None."""
        if self.crashed:
            return "vehicle crashed"
        if self.mode_name in ("AUTO.LAND", "AUTO.RTL"):
            return f"not allowed in {self.mode_name}"
        if self.mode_name == "OFFBOARD" and self.wall() - self.setpoint_wall > self.p.offboard_stream_window:
            return "no offboard setpoint stream"
        return None

    def _arm(self) -> None:
        self.armed = True
        self.home = self.plant.position.copy()  # PX4 sets home where it arms
        self._log("armed")

    def _disarm(self, why: str) -> None:
        self.armed = False
        self._log(f"disarmed ({why})")

    # -- inputs --------------------------------------------------------------------------------
    def _send(self, link: Link, build: Callable[[Any], Any]) -> None:
        """Send ``build(mav)`` unless the output is cut or it builds nothing (None)."""
        if self.output_off:
            return
        msg = build(link.mav)
        if msg is not None:
            link.send(lambda _mav: msg)

    def _ack(self, link: Link, msg: Any, command: int, result: int) -> None:
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        self._send(link, lambda mav: mav.command_ack_encode(command, result, 0, 0, src, comp))

    def _for_us(self, msg: Any, system_field: str = "target_system", component_field: str = "") -> bool:
        if getattr(msg, system_field, 0) not in (0, self.p.system_id):
            return False
        return not component_field or getattr(msg, component_field, 0) in (0, m.MAV_COMP_ID_AUTOPILOT1)

    def _state(self, link: Link) -> LinkState:
        return next(ls for ls in self.links if ls.link is link)

    def _command(self, link: Link, msg: Any, params: tuple[float, ...]) -> None:
        c = int(msg.command)
        if not self._for_us(msg, "target_system", "target_component"):
            link.counters.unexpected += 1
            return
        result = self._run_command(link, msg, c, params)
        if result is not None:
            self._ack(link, msg, c, result)

    def _run_command(self, link: Link, msg: Any, c: int, params: tuple[float, ...]) -> int | None:
        p1, p2, p3, _p4, _p5, _p6, p7 = params
        if c == m.CMD_ARM_DISARM:
            if p1 >= 0.5:
                why = self._arm_refusal()
                if why is not None:
                    self._log(f"arming denied: {why}", m.MAV_SEVERITY_CRITICAL)
                    return m.MAV_RESULT_DENIED
                if not self.armed:
                    self._arm()
                return m.MAV_RESULT_ACCEPTED
            if self.landed or int(p2) == m.FORCE_DISARM or not self.armed:
                if self.armed:
                    self._disarm("forced in the air" if not self.landed else "commanded")
                return m.MAV_RESULT_ACCEPTED
            self._log("disarming denied: not landed", m.MAV_SEVERITY_CRITICAL)
            return m.MAV_RESULT_DENIED
        if c == m.CMD_DO_SET_MODE:
            return self._mode_command(int(p1), int(p2), int(p3))
        if c == m.CMD_NAV_TAKEOFF:
            if not self.armed:
                self._log("takeoff denied: disarmed", m.MAV_SEVERITY_CRITICAL)
                return m.MAV_RESULT_DENIED
            height = self.params["MIS_TAKEOFF_ALT"]
            if math.isfinite(p7) and p7 - HOME_GEO[2] > 0.5:
                height = p7 - HOME_GEO[2]  # param7 is AMSL
            self.takeoff_height = float(height)
            self._set_mode(m.px4_custom_mode("AUTO", "TAKEOFF"), "takeoff command")
            return m.MAV_RESULT_ACCEPTED
        if c == m.CMD_NAV_LAND:
            self._set_mode(m.px4_custom_mode("AUTO", "LAND"), "land command")
            return m.MAV_RESULT_ACCEPTED
        if c == m.CMD_NAV_RETURN_TO_LAUNCH:
            self._set_mode(m.px4_custom_mode("AUTO", "RTL"), "return command")
            return m.MAV_RESULT_ACCEPTED
        if c == m.CMD_SET_MESSAGE_INTERVAL:
            ls, mid, us = self._state(link), int(p1), float(p2)
            if mid not in self.streams or not math.isfinite(us):
                return m.MAV_RESULT_DENIED
            if us < 0:
                ls.rates[mid] = 0.0
            elif us == 0:
                ls.rates[mid] = float(self.streams[mid].default_hz.get(ls.role, 0.0))
            else:
                ls.rates[mid] = 1e6 / us
            ls.next_due[mid] = self.time
            return m.MAV_RESULT_ACCEPTED
        if c == m.CMD_GET_MESSAGE_INTERVAL:
            ls, mid = self._state(link), int(p1)
            if mid not in self.streams:
                interval = 0  # not available
            else:
                rate = ls.rates[mid]
                interval = int(round(1e6 / rate)) if rate > 0 else -1
            self._send(link, lambda mav: mav.message_interval_encode(mid, interval))
            return m.MAV_RESULT_ACCEPTED
        if c in (m.CMD_REQUEST_MESSAGE, m.CMD_REQUEST_AUTOPILOT_CAPABILITIES, m.CMD_GET_HOME_POSITION):
            mid = {m.CMD_REQUEST_AUTOPILOT_CAPABILITIES: 148, m.CMD_GET_HOME_POSITION: 242}.get(c, int(p1))
            build: Callable[[Any], Any] | None = self._autopilot_version if mid == 148 else None
            if mid in self.streams:
                build = self.streams[mid].build
            if build is None:
                return m.MAV_RESULT_DENIED
            self._ack(link, msg, c, m.MAV_RESULT_ACCEPTED)  # the ACK first, then the message
            self._send(link, build)
            return None
        if c == m.CMD_INJECT_FAILURE:
            return self._inject_failure(link, msg, int(p1), int(p2))
        return m.MAV_RESULT_UNSUPPORTED

    def _mode_command(self, base: int, main: int, sub: int) -> int:
        name = m.mode_name(m.Autopilot.PX4, (main << 16) | (sub << 24))
        allowed = ("POSCTL", "AUTO.LOITER", "AUTO.TAKEOFF", "AUTO.LAND", "AUTO.RTL", "OFFBOARD")
        if not base & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or name not in allowed:
            self._log(f"mode {name} denied: not supported", m.MAV_SEVERITY_WARNING)
            return m.MAV_RESULT_DENIED
        if name == "OFFBOARD" and self.wall() - self.setpoint_wall > self.p.offboard_stream_window:
            self._log("offboard refused: no setpoint stream", m.MAV_SEVERITY_WARNING)
            return m.MAV_RESULT_DENIED
        if name == "AUTO.TAKEOFF":
            self.takeoff_height = self.params["MIS_TAKEOFF_ALT"]
        self._set_mode((main << 16) | (sub << 24), "commanded")
        return m.MAV_RESULT_ACCEPTED

    def _inject_failure(self, link: Link, msg: Any, unit: int, kind: int) -> int | None:
        off = kind == m.FAILURE_TYPE_OFF
        if unit == m.FAILURE_UNIT_SENSOR_VIO:
            self.position_off = off
            self._log(f"failure injected: position telemetry {'off' if off else 'on'}")
            return m.MAV_RESULT_ACCEPTED
        if unit == m.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL:
            self._ack(link, msg, m.CMD_INJECT_FAILURE, m.MAV_RESULT_ACCEPTED)  # before the output stops
            self.events.append(
                {"t": self.time, "event": f"failure injected: all output {'off' if off else 'on'}"}
            )
            self.output_off = off
            return None
        return m.MAV_RESULT_UNSUPPORTED

    def _attitude_target(self, link: Link, msg: Any) -> bool:
        q = list(msg.q)
        mask = int(msg.type_mask)
        rates = (float(msg.body_roll_rate), float(msg.body_pitch_rate), float(msg.body_yaw_rate))
        ok = all(math.isfinite(x) for x in [msg.thrust]) and 0.0 <= msg.thrust <= 1.0
        ok = ok and not mask & m.IGNORE_THRUST
        use_attitude = not mask & m.IGNORE_ATTITUDE
        if use_attitude:
            ok = ok and all(math.isfinite(x) for x in q) and 0.9 < math.sqrt(sum(x * x for x in q)) < 1.1
        else:
            ok = ok and (mask & m.IGNORE_BODY_RATES) == 0 and all(math.isfinite(x) for x in rates)
        if use_attitude and not mask & m.IGNORE_YAW_RATE:
            ok = ok and math.isfinite(rates[2])
        if not ok:
            link.counters.invalid += 1
            return False
        thrust = msg.thrust / self.params["MPC_THR_HOVER"] * self.p.plant.mass * self.p.plant.gravity
        if use_attitude:
            roll, pitch, yaw_q = mavlink_attitude(q)
            ff = None if mask & m.IGNORE_YAW_RATE else yaw_rate_from_body_rate(rates[2], q)
            sp = Setpoint("attitude", thrust, roll, pitch, yaw=yaw_q, yaw_rate=ff)
            self.setpoint = self._attitude_command(sp)
        else:
            sp = Setpoint("rates", thrust, body_rates=rates)
        self._accept_setpoint(sp)
        return True

    def _position_target(self, link: Link, msg: Any) -> bool:
        mask = int(msg.type_mask)
        if int(msg.coordinate_frame) != m.MAV_FRAME_LOCAL_NED or mask & m.POS_FORCE:
            link.counters.invalid += 1
            return False

        def vec(names: tuple[str, str, str], ignore: int) -> np.ndarray | None:
            if mask & ignore == ignore:
                return None
            v = np.array([float(getattr(msg, n)) for n in names])
            return convert(vector=v)[0] if np.all(np.isfinite(v)) else np.full(3, np.nan)

        pos = vec(("x", "y", "z"), m.POS_IGNORE_POSITION)
        vel = vec(("vx", "vy", "vz"), m.POS_IGNORE_VELOCITY)
        acc = vec(("afx", "afy", "afz"), m.POS_IGNORE_ACCELERATION)
        yaw = None if mask & m.POS_IGNORE_YAW else -float(msg.yaw) + math.pi / 2  # NED -> ENU heading
        yaw_rate = None if mask & m.POS_IGNORE_YAW_RATE else -float(msg.yaw_rate)
        values = [x for x in (pos, vel, acc) if x is not None]
        scalars = [x for x in (yaw, yaw_rate) if x is not None]
        if (
            not values
            or not all(np.all(np.isfinite(v)) for v in values)
            or not all(map(math.isfinite, scalars))
        ):
            link.counters.invalid += 1
            return False
        self._accept_setpoint(
            Setpoint("local", yaw=yaw, yaw_rate=yaw_rate, position=pos, velocity=vel, acceleration=acc)
        )
        return True

    def _accept_setpoint(self, sp: Setpoint) -> None:
        if self.offboard is None or self.offboard.kind != sp.kind:
            self._rate_attitude = (self.plant.roll, self.plant.pitch)
        self.offboard = sp
        self.setpoint_time = self.time
        self.setpoint_wall = self.wall()
        self.counts["setpoints"] += 1

    def _params_message(self, link: Link, kind: str, msg: Any) -> None:
        if kind == "PARAM_REQUEST_LIST":
            if self._for_us(msg, "target_system", "target_component"):
                for each in self.params.all():
                    self._param_value(link, each)
            return
        if not self._for_us(msg, "target_system", "target_component"):
            return
        prm: Parameter | None
        if kind == "PARAM_REQUEST_READ":
            prm = self.params.find(param_id(msg.param_id), int(msg.param_index))
        else:  # PARAM_SET
            prm, changed = self.params.set(param_id(msg.param_id), float(msg.param_value))
            if changed and prm is not None:
                self._log(f"param {prm.name} = {prm.value:g}")
        if prm is not None:  # PX4 answers a refused set with the value kept; an unknown name: nothing
            self._param_value(link, prm)

    def _param_value(self, link: Link, prm: Parameter) -> None:
        wire = encode_value(prm.value, prm.type)
        n, i = len(self.params), self.params.index(prm)
        self._send(link, lambda mav: mav.param_value_encode(prm.name.encode(), wire, int(prm.type), n, i))

    def handle(self, link: Link, msg: Any) -> bool:
        """Act on one message; True if it is a setpoint (a lockstep step)."""
        kind = msg.get_type()
        if kind in ("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED"):
            if not self._for_us(msg, "target_system", "target_component"):
                link.counters.unexpected += 1
                return False
            if kind == "SET_ATTITUDE_TARGET":
                return self._attitude_target(link, msg)
            return self._position_target(link, msg)
        if kind == "COMMAND_LONG":
            self._command(link, msg, tuple(float(getattr(msg, f"param{i}")) for i in range(1, 8)))
        elif kind == "COMMAND_INT":
            ps = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
            self._command(link, msg, tuple(float(x) for x in ps))
        elif kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            self._params_message(link, kind, msg)
        elif kind == "PING":
            if msg.target_system == 0 and msg.target_component == 0:  # a request: answer its sender
                src, comp = msg.get_srcSystem(), msg.get_srcComponent()
                t_us, seq = int(msg.time_usec), int(msg.seq)
                self._send(link, lambda mav: mav.ping_encode(t_us, seq, src, comp))
        elif kind == "TIMESYNC":
            ts1 = int(msg.ts1)
            if int(msg.tc1) == 0:
                self._send(link, lambda mav: mav.timesync_encode(int(self.time * 1e9) + 1, ts1))
            else:
                self._timesync_answer(ts1, int(msg.tc1))
        elif kind == "HEARTBEAT":
            pass
        elif kind in ("MANUAL_CONTROL", "STATUSTEXT"):
            for ls in self.links:
                if ls.link is not link:
                    ls.link.send(lambda _mav: msg)
        elif kind == "ODOMETRY":
            self.counts["odometry_in"] += 1
        elif kind == "VISION_POSITION_ESTIMATE":
            self.counts["vision_in"] += 1
        else:
            link.counters.unexpected += 1
        return False

    # -- the vehicle ---------------------------------------------------------------------------
    def _own_control(
        self, target: np.ndarray, velocity: np.ndarray | None = None, acceleration: np.ndarray | None = None
    ) -> AttitudeCommand:
        p = self.plant
        v = np.zeros(3) if velocity is None else velocity
        a = np.zeros(3) if acceleration is None else acceleration
        u = pd_feedforward(target, v, a, p.position, p.velocity, self.guidance)
        thrust, roll, pitch = acceleration_to_attitude(u, p.yaw, self.vehicle, self.guidance)
        return AttitudeCommand(thrust, roll, pitch, 0.0)

    def _towards(self, end: np.ndarray, speed: float) -> AttitudeCommand:
        """Fly to ``end`` at ``speed`` (m/s): a goal point moves there and the vehicle follows it."""
        if self.goal is None:
            self.goal = self.plant.position.copy()
        d = end - self.goal
        n = float(np.linalg.norm(d))
        step = speed * self.p.timestep
        vel = np.zeros(3)
        if n > step:
            vel = d / n * speed
            self.goal = self.goal + d / n * step
        else:
            self.goal = end.copy()
        return self._own_control(self.goal, vel)

    def _attitude_command(self, sp: Setpoint) -> AttitudeCommand:
        if sp.kind == "attitude":
            err = float(wrap_angle((sp.yaw or 0.0) - self.plant.yaw))
            rate = 2.0 * err if sp.yaw_rate is None else sp.yaw_rate + 1.0 * err
            return AttitudeCommand(sp.thrust, sp.roll, sp.pitch, rate)
        if sp.kind == "rates":
            roll, pitch = self._rate_attitude
            droll, dpitch, dyaw = m.euler_rates_flu(roll, pitch, *sp.body_rates)
            tilt = self.p.plant.max_tilt
            self._rate_attitude = (
                float(np.clip(roll + droll * self.p.timestep, -tilt, tilt)),
                float(np.clip(pitch + dpitch * self.p.timestep, -tilt, tilt)),
            )
            return AttitudeCommand(sp.thrust, *self._rate_attitude, dyaw)
        p = self.plant
        target = p.position if sp.position is None else sp.position
        cmd = self._own_control(target, sp.velocity, sp.acceleration)
        rate = 0.0
        if sp.yaw is not None:
            rate = 2.0 * float(wrap_angle(sp.yaw - p.yaw))
        if sp.yaw_rate is not None:
            rate = sp.yaw_rate
        return AttitudeCommand(cmd.thrust, cmd.roll, cmd.pitch, rate)

    def _loss_action(self) -> None:
        action = int(self.params["COM_OBL_RC_ACT"])
        if action == OFFBOARD_LOSS_ACTIONS["land"]:
            self._set_mode(m.px4_custom_mode("AUTO", "LAND"), "offboard setpoints lost")
        elif action == OFFBOARD_LOSS_ACTIONS["rtl"]:
            self._set_mode(m.px4_custom_mode("AUTO", "RTL"), "offboard setpoints lost")
        else:
            self._set_mode(m.px4_custom_mode("AUTO", "LOITER"), "offboard setpoints lost")

    def _command_now(self) -> AttitudeCommand | None:
        name = self.mode_name
        if not self.armed:
            return None
        p = self.plant
        if name == "OFFBOARD":
            if self.time - self.setpoint_time > self.params["COM_OF_LOSS_T"] or self.offboard is None:
                self._loss_action()
                return self._command_now()
            return self._attitude_command(self.offboard)
        if self.goal is None:
            self.goal = p.position.copy()
        if name == "AUTO.LAND":  # down through the floor: touchdown ends it
            end = np.array([self.goal[0], self.goal[1], self.ground - 1.0])
            return self._towards(end, self.params["MPC_LAND_SPEED"])
        if name == "AUTO.TAKEOFF":
            end = np.array([self.goal[0], self.goal[1], self.home[2] + self.takeoff_height])
            if abs(p.position[2] - end[2]) < 0.1 and float(np.linalg.norm(p.velocity)) < 0.3:
                self._set_mode(m.px4_custom_mode("AUTO", "LOITER"), "takeoff complete")
                return self._command_now()
            return self._towards(end, self.params["MPC_TKO_SPEED"])
        if name == "AUTO.RTL":
            return self._return_home()
        if self.landed:
            return None
        if self.hold_target is None:
            self.hold_target = p.position.copy()
        return self._own_control(self.hold_target)

    def _return_home(self) -> AttitudeCommand | None:
        """RTL: climb to RTL_RETURN_ALT above home (or stay higher), fly over home, land (the
        touchdown disarms). The phases follow the goal point, so they do not chatter."""
        if self.landed:
            return None
        goal = self.goal if self.goal is not None else self.plant.position.copy()
        altitude = max(self.home[2] + self.params["RTL_RETURN_ALT"], self._rtl_altitude)
        hx, hy = float(self.home[0]), float(self.home[1])
        if float(np.hypot(goal[0] - hx, goal[1] - hy)) > 1e-6:
            if goal[2] < altitude - 1e-6:
                return self._towards(np.array([goal[0], goal[1], altitude]), self.params["MPC_TKO_SPEED"])
            return self._towards(np.array([hx, hy, altitude]), self.p.cruise_speed)
        return self._towards(np.array([hx, hy, self.ground - 1.0]), self.params["MPC_LAND_SPEED"])

    def _crash(self, what: str) -> None:
        self.crashed = True
        self.crashes.append(
            {"t": round(self.time, 3), "what": what, "position": self.plant.position.tolist()}
        )
        self._log(f"crash: {what}", m.MAV_SEVERITY_CRITICAL)
        if self.armed:
            self._disarm("crash")

    def step(self) -> None:
        """One plant step with the command of the current mode, then the floor and the obstacles."""
        ts = self.p.timestep
        cmd = self._command_now()
        p = self.plant
        weight = p.p.mass * p.p.gravity
        if self.landed and (cmd is None or cmd.thrust <= weight):
            p.velocity[:] = 0.0
            p.roll = p.pitch = p.roll_rate = p.pitch_rate = p.yaw_rate = 0.0
            p.time += ts
            if self.armed and self.mode_name in ("AUTO.LAND", "AUTO.RTL"):
                self._disarm("landed")
        else:
            if cmd is None:  # disarmed in the air: the rotors stop and it falls
                cmd = AttitudeCommand(0.0, p.roll, p.pitch, 0.0)
            before = p.position.copy()
            p.step(cmd, ts)
            self._contact(before)
            if p.position[2] <= self.ground:
                impact = -float(p.velocity[2])
                p.position[2] = self.ground
                if p.velocity[2] <= 0:
                    p.velocity[:] = 0.0
                    if impact > self.p.crash_speed:
                        self._crash(f"hit the floor at {impact:.1f} m/s")
                    if not self.landed:
                        self.landed = True
                        self._log("touchdown")
            elif self.landed and p.position[2] > self.ground + 0.05:
                self.landed = False
                self.flew = True
                self._log("airborne")
        if self.armed:
            amps = 0.3 + 12.0 * (p.thrust / weight if not self.landed else 0.05)
        else:
            amps = 0.3
        self.battery_used += amps * ts / 3.6  # mAh
        self.time = round(self.time + ts, 9)
        clear = float(self._obstacles.signed_distance(p.position[None, :])[0])
        self.rows.append(
            (
                self.time,
                *p.position,
                *p.velocity,
                p.yaw,
                clear,
                float(self.armed),
                float(self.mode_name == "OFFBOARD"),
            )
        )
        for hook in self.step_hooks:
            hook(self)

    def _clearance(self, point: np.ndarray) -> float:
        return float(self._obstacles.signed_distance(point[None, :])[0])

    def _contact(self, before: np.ndarray) -> None:
        """The vehicle cannot move into an obstacle: the part of a step (and of the velocity) that
        goes into the surface is removed, so it stops there or slides along it (a disarmed vehicle
        slides down a wall). The first contact is a crash."""
        p = self.plant
        r = self.p.collision_radius
        clear = self._clearance(p.position)
        if clear >= r:
            if clear > r + 0.05:  # hysteresis: sliding along a surface is one contact
                self.in_contact = False
            return
        speed = float(np.linalg.norm(p.velocity))
        eps = 1e-3
        normal = np.array(
            [self._clearance(p.position + e) - self._clearance(p.position - e) for e in np.eye(3) * eps]
        )
        n = float(np.linalg.norm(normal))
        normal = normal / n if n > 0 else np.zeros(3)
        move = p.position - before
        p.position[:] = before + move - min(0.0, float(move @ normal)) * normal
        p.velocity -= min(0.0, float(p.velocity @ normal)) * normal
        if self._clearance(p.position) < min(r, self._clearance(before)) - 1e-9 or n == 0:
            p.position[:] = before  # a corner: stay
            p.velocity[:] = 0.0
        if not self.in_contact:
            self.in_contact = True
            self._crash(f"hit an obstacle at {speed:.1f} m/s")

    # -- telemetry -----------------------------------------------------------------------------
    def _t_ms(self) -> int:
        return int(round(self.time * 1000)) & 0xFFFFFFFF

    def _heartbeat(self, mav: Any) -> Any:
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        if self.crashed:
            state = m.MAV_STATE_EMERGENCY
        else:
            state = m.MAV_STATE_ACTIVE if self.armed else m.MAV_STATE_STANDBY
        return mav.heartbeat_encode(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, base, self.mode, state)

    def _battery(self) -> tuple[float, float, int]:
        """(voltage V, current A, remaining %) of a 4S 5000 mAh pack."""
        remaining = max(0.0, 1.0 - self.battery_used / 5000.0)
        weight = self.p.plant.mass * self.p.plant.gravity
        amps = 0.3 + (12.0 * self.plant.thrust / weight if self.armed and not self.landed else 0.0)
        volts = 4 * (3.5 + 0.7 * remaining) - 0.01 * amps
        return volts, amps, int(round(100 * remaining))

    def _sys_status(self, mav: Any) -> Any:
        # gyro, accelerometer, magnetometer, absolute pressure, angular rate, attitude, z/altitude,
        # x/y position, motor outputs, battery
        sensors = 1 | 2 | 4 | 8 | 1024 | 2048 | 4096 | 8192 | 32768 | (1 << 25)
        health = sensors & ~(1 << 25) if self.crashed else sensors
        volts, amps, remaining = self._battery()
        return mav.sys_status_encode(
            sensors, sensors, health, 100, int(volts * 1000), int(amps * 100), remaining, 0, 0, 0, 0, 0, 0
        )

    def _battery_status(self, mav: Any) -> Any:
        volts, amps, remaining = self._battery()
        cells = [int(volts * 1000 / 4)] * 4 + [65535] * 6
        return mav.battery_status_encode(
            0, 0, 1, 32767, cells, int(amps * 100), int(self.battery_used), -1, remaining
        )

    def _local_position(self, mav: Any) -> Any:
        if self.position_off:
            return None
        pos, _ = convert(vector=self.plant.position)
        vel, _ = convert(vector=self.plant.velocity)
        return mav.local_position_ned_encode(self._t_ms(), *pos, *vel)

    def _body_rates(self) -> tuple[float, float, float]:
        p = self.plant
        return m.body_rates_frd(p.roll, p.pitch, p.roll_rate, p.pitch_rate, p.yaw_rate)

    def _attitude(self, mav: Any) -> Any:
        p = self.plant
        # MAVLink's Euler angles are NED/FRD ones: those of the FRD -> NED quaternion
        q = controller_quaternion(p.roll, p.pitch, p.yaw)
        w, x, y, z = (float(v) for v in q)
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return mav.attitude_encode(self._t_ms(), roll, pitch, yaw, *self._body_rates())

    def _attitude_quaternion(self, mav: Any) -> Any:
        p = self.plant
        q = controller_quaternion(p.roll, p.pitch, p.yaw)
        return mav.attitude_quaternion_encode(self._t_ms(), *q, *self._body_rates())

    def _geo(self, position: np.ndarray) -> tuple[int, int, int]:
        """(lat, lon in 1e-7 deg, altitude AMSL in mm) of an ENU position (flat earth about home)."""
        lat0, lon0, alt0 = HOME_GEO
        lat = lat0 + math.degrees(position[1] / EARTH_RADIUS)
        lon = lon0 + math.degrees(position[0] / (EARTH_RADIUS * math.cos(math.radians(lat0))))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((alt0 + position[2]) * 1000))

    def _global_position(self, mav: Any) -> Any:
        if self.position_off:
            return None
        p = self.plant
        lat, lon, alt = self._geo(p.position)
        vel, _ = convert(vector=p.velocity)
        hdg = int(round(math.degrees(wrap_angle(math.pi / 2 - p.yaw)) % 360 * 100))
        rel = int(round((p.position[2] - self.home[2]) * 1000))
        cm = [int(round(v * 100)) for v in vel]
        return mav.global_position_int_encode(self._t_ms(), lat, lon, alt, rel, *cm, hdg)

    def _home_position(self, mav: Any) -> Any:
        lat, lon, alt = self._geo(self.home)
        home, _ = convert(vector=self.home)
        return mav.home_position_encode(
            lat, lon, alt, *home, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(self.time * 1e6)
        )

    def _extended_sys_state(self, mav: Any) -> Any:
        if self.landed:
            landed = m.MAV_LANDED_STATE_ON_GROUND
        elif self.mode_name == "AUTO.TAKEOFF":
            landed = m.MAV_LANDED_STATE_TAKEOFF
        elif self.mode_name == "AUTO.LAND":
            landed = m.MAV_LANDED_STATE_LANDING
        else:
            landed = m.MAV_LANDED_STATE_IN_AIR
        return mav.extended_sys_state_encode(0, landed)

    def _autopilot_version(self, mav: Any) -> Any:
        uid = 0x4D50435445 + self.p.system_id  # fixed per system id
        return mav.autopilot_version_encode(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid
        )

    def _timesync_request(self) -> None:
        """A TIMESYNC request on the onboard link when one is due (``timesync_hz``)."""
        if self.p.timesync_hz <= 0 or self.time + 1e-9 < self._next_timesync:
            return
        self._next_timesync = self.time + 1.0 / self.p.timesync_hz
        ts1 = int(round(self.time * 1e9)) + 1
        self._timesync_requests.sent(ts1, self.wall())
        self._send(self.onboard, lambda mav: mav.timesync_encode(0, ts1))

    def _timesync_answer(self, ts1: int, tc1: int) -> None:
        """An answer to one of our requests: its round trip (wall clock) and the client's clock
        minus ours at the request's midpoint."""
        rtt = self._timesync_requests.round_trip(ts1, self.wall())
        if rtt is None:
            return
        self.timesync.append((rtt, tc1 * 1e-9 - ((ts1 - 1) * 1e-9 + 0.5 * rtt)))

    def telemetry(self) -> None:
        """Send what is due on each link, at that link's rates."""
        if self.output_off:
            return
        self._timesync_request()
        for ls in self.links:
            for mid, stream in self.streams.items():
                if mid == 31 and ls.role is Role.ONBOARD and self.sensors is not None:
                    # the sensors go out every step, just before the attitude (the lockstep tick)
                    self.sensors.publish(self.plant, self.time, ls.link)
                    if self.sensors.attitude:
                        continue
                rate = ls.rates.get(mid, 0.0)
                if rate <= 0 or self.time + 1e-9 < ls.next_due[mid]:
                    continue
                ls.next_due[mid] = max(ls.next_due[mid] + 1.0 / rate, self.time)
                self._send(ls.link, stream.build)

    # -- the loop ------------------------------------------------------------------------------
    def wall(self) -> float:
        return time.monotonic()

    def _drain(self, timeout: float) -> int:
        """Handle what arrived on both links (waiting up to ``timeout`` on the onboard link)."""
        setpoints = 0
        for i, ls in enumerate(self.links):
            for msg in ls.link.poll(timeout if i == 0 else 0.0):
                setpoints += self.handle(ls.link, msg)
        return setpoints

    def run(self, duration: float | None = None, exit_after_landing: bool = False) -> None:
        """Fly until ``stop`` is set, ``duration`` (simulated s) passes, or after landing."""
        ts = self.p.timestep
        next_tick = self.wall()
        last_step_wall = last_setpoint_wall = self.wall()
        self.telemetry()
        while not self.stop:
            if duration is not None and self.time >= duration:
                break
            if exit_after_landing and self.flew and self.landed and not self.armed:
                break
            if self.p.lockstep:
                idle = self.wall() - last_setpoint_wall > self.p.lockstep_timeout
                got = self._drain(
                    min(ts, self.p.lockstep_timeout / 4) if idle else self.p.lockstep_timeout / 4
                )
                if got:
                    last_setpoint_wall = self.wall()
                # no setpoint for lockstep_timeout: free-run at the wall clock's pace, so that the
                # heartbeat and telemetry go on (a client connecting late, through a router, hears it)
                if got or (idle and self.wall() - last_step_wall >= ts):
                    self.step()
                    self.telemetry()
                    last_step_wall = self.wall()
            else:
                self._drain(max(next_tick - self.wall(), 0.0))
                now = self.wall()
                if now >= next_tick:
                    self.step()
                    self.telemetry()
                    next_tick += ts
                    if now - next_tick > 0.5:  # fell far behind (a stalled machine): do not race
                        next_tick = now + ts

    def summary(self) -> dict[str, Any]:
        """Truth of the flight: clearance, collisions (contacts with an obstacle), crashes (those and
        hard touchdowns), the final state, link counters and events."""
        arr = np.asarray(self.rows) if self.rows else np.zeros((0, 11))
        clear = arr[:, 8] if len(arr) else np.zeros(0)
        airborne = arr[:, 3] > self.ground + 0.2 if len(arr) else np.zeros(0, bool)
        return {
            "duration_s": float(self.time),
            "min_obstacle_distance_m": float(np.min(clear[airborne])) if np.any(airborne) else math.inf,
            "collisions": sum(1 for c in self.crashes if "obstacle" in c["what"]),
            "crashes": self.crashes,
            "final_position": self.plant.position.tolist(),
            "mode": self.mode_name,
            "armed": self.armed,
            "landed": self.landed,
            "counts": self.counts,
            "timesync": self._timesync_summary(),
            "onboard_link": self.onboard.counters.as_dict(),
            "gcs_link": self.gcs.counters.as_dict() if self.gcs else None,
            "events": self.events,
        }

    def _timesync_summary(self) -> dict[str, Any]:
        """Our TIMESYNC requests' answers: how many, and the medians of their round trip and of
        the client's clock offset (s; None without an answer)."""
        n = len(self.timesync)
        rtt, offset = np.median(np.asarray(self.timesync), axis=0).tolist() if n else (None, None)
        return {"answers": n, "round_trip_s": rtt, "offset_s": offset}

    def write(self, out: Path) -> None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "sitl_summary.json").write_text(json.dumps(self.summary(), indent=2) + "\n")
        with (out / "sitl_series.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t", "x", "y", "z", "vx", "vy", "vz", "yaw", "clearance", "armed", "offboard"])
            for row in self.rows:
                w.writerow([f"{x:.6g}" for x in row])
