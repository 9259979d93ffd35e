"""The onboard runner: the controller flying a real (or simulated) autopilot over MAVLink.

It heartbeats as an onboard controller (MAV_TYPE_ONBOARD_CONTROLLER, component 191, 1 Hz), waits for
the autopilot's heartbeat, reads ATTITUDE_QUATERNION and LOCAL_POSITION_NED (or ODOMETRY), streams
SET_ATTITUDE_TARGET at the control rate in the form each autopilot expects
(:func:`hardware.mavlink.messages.attitude_target`), and runs the mission state machine
(:mod:`hardware.mavlink.mission`) and the failsafes (:mod:`hardware.mavlink.failsafe`).

Its parts come in through the constructor: the link, the trajectory and configuration, the distance
field provider (the scenario's ground truth for the simulated autopilot, the on-board perceived map
in flight), the operator source (MANUAL_CONTROL, RC_CHANNELS or a script) and optionally the state
estimator (then its estimate is also sent to the autopilot as ODOMETRY or VISION_POSITION_ESTIMATE).

Clock: real time by default (the control period from the configuration); in lockstep, one step per
new ATTITUDE_QUATERNION with the autopilot's time as the clock (faster than real time against the
lockstep simulated autopilot).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from mpc_teleop.controller import Controller
from mpc_teleop.field import DistanceField
from mpc_teleop.guidance import acceleration_to_attitude, pd_feedforward
from mpc_teleop.laws.base import STATUS_CODES
from mpc_teleop.operator import OperatorInput
from mpc_teleop.params import ControllerConfig
from mpc_teleop.state import AttitudeCommand, VehicleState, euler, quaternion_matrix, wrap_angle
from mpc_teleop.trajectory import Trajectory

from ..operator_input import ChannelMap, OperatorSample, from_manual_control, from_rc_channels
from . import messages as m
from . import vision
from .connection import Link
from .dead_reckoning import DeadReckoning
from .errors import ConnectError, ModeError, ParamError
from .failsafe import FailsafeMonitor, FailsafeParams
from .mission import STATE_CODES, Event, Mission, State


class FieldSource(Protocol):
    """The distance field at time ``now`` (ground truth in the simulated autopilot, the perceived map
    in flight)."""

    def update(self, now: float) -> DistanceField: ...


class OperatorSource(Protocol):
    """Operator input: messages are offered with :meth:`feed`; :meth:`sample` gives the latest."""

    def feed(self, msg: Any, now: float) -> bool: ...

    def sample(self, teleop_time: float) -> OperatorSample | None: ...

    @property
    def end(self) -> float | None: ...


class MavlinkOperator:
    """MANUAL_CONTROL or RC_CHANNELS mapped through a :class:`ChannelMap`."""

    def __init__(self, kind: str, cmap: ChannelMap, max_speed: float, max_yaw_rate: float) -> None:
        if kind not in ("manual", "rc"):
            raise ParamError(f"operator kind {kind!r}: 'manual' (MANUAL_CONTROL) or 'rc' (RC_CHANNELS)")
        self.kind, self.cmap = kind, cmap
        self.max_speed, self.max_yaw_rate = max_speed, max_yaw_rate
        self.last: OperatorSample | None = None
        self.invalid = 0

    def feed(self, msg: Any, now: float) -> bool:
        kind = msg.get_type()
        if self.kind == "manual" and kind == "MANUAL_CONTROL":
            s = from_manual_control(msg, self.cmap, self.max_speed, self.max_yaw_rate)
        elif self.kind == "rc" and kind == "RC_CHANNELS":
            s = from_rc_channels(msg, self.cmap, self.max_speed, self.max_yaw_rate)
        else:
            return False
        if not s.valid:
            self.invalid += 1
            return False
        self.last = s
        return True

    def sample(self, teleop_time: float) -> OperatorSample | None:
        return self.last

    @property
    def end(self) -> float | None:
        return None


class ScriptOperator:
    """A scripted operator (``hardware.sim.operators.ScriptedOperator``), in tele-operation time."""

    def __init__(self, script: Any, end: float | None = None) -> None:
        self.script = script
        self._end = end if end is not None else script.end

    def feed(self, msg: Any, now: float) -> bool:
        return False

    def sample(self, teleop_time: float) -> OperatorSample | None:
        return OperatorSample(self.script.at(max(teleop_time, 0.0)), False, True)

    @property
    def end(self) -> float | None:
        return self._end


@dataclass(frozen=True)
class RunnerParams:
    """The onboard runner.

    Attributes:
        autopilot: "px4" (OFFBOARD) or "ardupilot" (GUIDED_NOGPS).
        hover_thrust: normalised thrust that holds the vehicle (PX4 MPC_THR_HOVER; ArduPilot
            MOT_THST_HOVER), 0..1.
        request_mode: switch the autopilot to its control mode and arm it ourselves (simulated
            autopilot and bench tests); in flight the safety pilot does both on the radio.
        mode_timeout: wait this long for arming and the mode, then refuse to start, s.
        connect_timeout: wait this long for the autopilot's heartbeat, s.
        takeoff_speed: climb speed to the trajectory start, m/s.
        takeoff_tolerance: distance to the start at which tele-operation may begin, m.
        rejoin_tolerance: after a position-telemetry gap, tele-operation resumes once the MAV is
            this close to the path (re-anchored at its closest point), m.
        retry_period: a refused resume is asked again after this long (one event each time), s.
        land_speed: descent speed of the landing, m/s.
        duration: tele-operation time before landing, s (None: the operator script's end, or until
            interrupted).
        lockstep: one step per new attitude sample, on the autopilot's clock.
        ardupilot_rates: ArduPilot type_mask 0 (body rates as feed-forward) instead of 7.
        vision_output: "none", "odometry" or "vision_position_estimate" (only with an estimator).
        failsafe: the failsafe timeouts.
    """

    autopilot: m.Autopilot = m.Autopilot.PX4
    hover_thrust: float = 0.5
    request_mode: bool = False
    mode_timeout: float = 10.0
    connect_timeout: float = 10.0
    takeoff_speed: float = 0.5
    takeoff_tolerance: float = 0.15
    rejoin_tolerance: float = 0.3
    retry_period: float = 0.5
    land_speed: float = 0.4
    duration: float | None = None
    lockstep: bool = False
    ardupilot_rates: bool = False
    vision_output: str = "none"
    target_system: int = 1
    failsafe: FailsafeParams = field(default_factory=FailsafeParams)

    def __post_init__(self) -> None:
        object.__setattr__(self, "autopilot", m.Autopilot(self.autopilot))
        if not 0.0 < self.hover_thrust < 1.0:
            raise ParamError(f"RunnerParams.hover_thrust = {self.hover_thrust}: allowed range is (0, 1)")
        for name in (
            "mode_timeout", "connect_timeout", "takeoff_speed", "takeoff_tolerance", "rejoin_tolerance",
            "retry_period", "land_speed",
        ):  # fmt: skip
            if not getattr(self, name) > 0:
                raise ParamError(f"RunnerParams.{name} = {getattr(self, name)}: must be positive")
        if self.vision_output not in ("none", "odometry", "vision_position_estimate"):
            raise ParamError(f"RunnerParams.vision_output = {self.vision_output!r}")


SERIES = (
    "t", "x", "y", "z", "vx", "vy", "vz", "speed", "yaw", "operator_speed", "commanded_speed",
    "index", "progress", "avoidance_active", "emergency", "status_code", "mav_distance",
    "clearance_map", "thrust_norm", "state", "operator_stale",
)  # fmt: skip


class OnboardRunner:
    """Connect, wait, take off, tele-operate, land; see the module docstring."""

    def __init__(
        self,
        link: Link,
        trajectory: Trajectory,
        config: ControllerConfig,
        field_source: FieldSource,
        operator: OperatorSource,
        params: RunnerParams | None = None,
        *,
        estimator: Callable[[float], VehicleState | None] | None = None,
        operator_links: tuple[Link, ...] = (),
        listeners: tuple[Callable[[Event], None], ...] = (),
        sinks: tuple[Callable[[float, VehicleState, Any, AttitudeCommand], None], ...] = (),
    ) -> None:
        self.link = link
        self.trajectory = trajectory
        self.config = config
        self.field_source = field_source
        self.operator = operator
        self.p = params or RunnerParams()
        self.estimator = estimator
        self.operator_links = operator_links
        self.sinks = sinks  # telemetry consumers (ground station, logs): sink(t, state, diagnostics, command)
        self.controller = Controller(trajectory, config)
        self.monitor = FailsafeMonitor(self.p.failsafe)
        self.mission = Mission(
            guards={State.TAKEOFF: self._guard_takeoff, State.TELEOP: self._guard_teleop},
            listeners=[self._announce, *listeners],
        )
        self.stop_requested = False
        self.attitude: m.Attitude | None = None
        self.pose: m.Pose | None = None
        self.pose_stamp = -math.inf
        self.attitude_stamp = -math.inf
        self.mode = -1
        self.armed = False
        self.autopilot_type = -1
        self.landed_state = 0
        self.rows: dict[str, list[float]] = {k: [] for k in SERIES}
        self.counts = {
            "setpoints": 0, "operator_inputs": 0, "operator_stale_steps": 0, "vision_sent": 0,
            "mode_from_ack": 0, "resume_refused": 0,
        }  # fmt: skip
        self.failsafe_events: list[dict[str, Any]] = []
        self._t0_wall = time.monotonic()
        self._last_hb_sent = -math.inf
        self._streaming = True
        self._now = 0.0
        self._teleop_t0 = 0.0
        self._takeoff: tuple[float, np.ndarray, float] | None = None
        self._land: tuple[float, np.ndarray] | None = None
        self._landed_since: float | None = None
        self._resume = State.TELEOP
        self._hold_ref: np.ndarray | None = None  # where a take-off or landing holds without pose
        self._resume_tried = -math.inf
        self._pose_back: float | None = None  # pose back (in pose-hold) since, s
        self._ground_z = math.nan
        self._stale = False
        self._last_op = OperatorInput()
        vehicle = config.vehicle
        self._dr = DeadReckoning(vehicle.mass, vehicle.gravity)
        self._dr_pose_time = -math.inf  # the pose sample the prediction last started from
        self._thrust = vehicle.mass * vehicle.gravity  # last commanded thrust, N
        self._mode_request: int | None = None  # custom mode asked for, until its COMMAND_ACK
        self._arm_request: bool | None = None

    # -- the operator's display -----------------------------------------------------------------
    def _announce(self, ev: Event) -> None:
        text = ev.text()
        print(f"[{ev.time:8.2f}] {text}", file=sys.stderr, flush=True)
        for link in (self.link, *self.operator_links):
            link.send(lambda mav: mav.statustext_encode(6 if ev.accepted else 4, text[:50].encode()))

    def _failsafe(self, what: str) -> None:
        self.failsafe_events.append({"t": round(self._now, 3), "failsafe": what})
        print(f"[{self._now:8.2f}] failsafe: {what}", file=sys.stderr, flush=True)

    # -- guards ----------------------------------------------------------------------------------
    def _in_control_mode(self) -> bool:
        return m.mode_name(self.p.autopilot, self.mode) in m.CONTROL_MODES[self.p.autopilot]

    def _mode_text(self) -> str:
        return m.mode_name(self.p.autopilot, self.mode) if self.mode >= 0 else "unknown"

    def _guard_takeoff(self) -> tuple[bool, str]:
        needed = " or ".join(m.CONTROL_MODES[self.p.autopilot])
        if not self.armed:
            return False, "autopilot not armed"
        if not self._in_control_mode():
            return False, f"autopilot in {self._mode_text()}, needs {needed}"
        if self.pose is None or self._now - self.pose_stamp > self.p.failsafe.pose_timeout:
            return False, "no position telemetry"
        return True, ""

    def _guard_teleop(self) -> tuple[bool, str]:
        if self.pose is None:
            return False, "no position"
        if self.mission.state is State.POSE_HOLD:  # resuming: from where the MAV is on the path
            ref = self.trajectory.sample(self.controller.index)[0]
            d = float(np.linalg.norm(self.pose.position - ref))
            if d > self.p.rejoin_tolerance:
                return False, f"{d:.2f} m from the path"
            return True, ""
        d = float(np.linalg.norm(self.pose.position - self.trajectory.position[0]))
        if d > 2 * self.p.takeoff_tolerance:
            return False, f"{d:.2f} m from the trajectory start"
        return True, ""

    # -- clock and inputs ------------------------------------------------------------------------
    def wall(self) -> float:
        return time.monotonic() - self._t0_wall

    def _handle(self, link: Link, msg: Any, now: float) -> bool:
        """Act on one message; True if it is a new attitude sample (a lockstep tick)."""
        kind = msg.get_type()
        src = msg.get_srcSystem()
        if kind in ("MANUAL_CONTROL", "RC_CHANNELS"):
            target = getattr(msg, "target", src)
            if kind == "MANUAL_CONTROL" and target not in (0, self.p.target_system):
                link.counters.unexpected += 1
            elif self.operator.feed(msg, now):
                self.monitor.operator_seen(now)
                self.counts["operator_inputs"] += 1
            elif not isinstance(self.operator, ScriptOperator):
                link.counters.invalid += 1
            return False
        if link is not self.link or src != self.p.target_system:
            if kind not in ("HEARTBEAT", "STATUSTEXT"):
                link.counters.unexpected += 1
            return False
        if kind == "HEARTBEAT":
            if msg.get_srcComponent() != m.MAV_COMP_ID_AUTOPILOT1 or msg.autopilot == m.MAV_AUTOPILOT_INVALID:
                return False
            self.monitor.heartbeat_seen(self.wall())
            self.mode = int(msg.custom_mode)
            self.armed = bool(msg.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)
            self.autopilot_type = int(msg.autopilot)
        elif kind == "ATTITUDE_QUATERNION":
            att = m.decode_attitude(msg)
            if att is None:
                link.counters.invalid += 1
                return False
            fresh = self.attitude is None or att.time > self.attitude.time
            self.attitude = att
            self.attitude_stamp = att.time if self.p.lockstep else now
            return fresh
        elif kind == "LOCAL_POSITION_NED":
            pose = m.decode_local_position(msg)
            if pose is None:
                link.counters.invalid += 1
                return False
            self.pose = pose
            self.pose_stamp = pose.time if self.p.lockstep else now
            self.monitor.pose_seen(self.pose_stamp)
        elif kind == "ODOMETRY":
            dec = m.decode_odometry(msg)
            if dec is None:
                link.counters.invalid += 1
                return False
            self.pose, self.attitude = dec
            self.pose_stamp = self.attitude_stamp = dec[0].time if self.p.lockstep else now
            self.monitor.pose_seen(self.pose_stamp)
            return True
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        elif kind == "COMMAND_ACK":
            self._command_ack(int(msg.command), int(msg.result))
        elif kind in m.AUTOPILOT_CHATTER:
            pass
        else:
            link.counters.unexpected += 1
        return False

    def _command_ack(self, command: int, result: int) -> None:
        """A mode or arming request answered: accepted, the runner acts on it at once (the next
        heartbeat, up to a second later, confirms or overrides it)."""
        accepted = result == m.MAV_RESULT_ACCEPTED
        if command == m.CMD_DO_SET_MODE and self._mode_request is not None:
            if accepted:
                self.mode = self._mode_request
                self.counts["mode_from_ack"] += 1
            self._mode_request = None
        elif command == m.CMD_ARM_DISARM and self._arm_request is not None:
            if accepted:
                self.armed = self._arm_request
            self._arm_request = None

    def _pump(self, timeout: float) -> bool:
        """Read both the autopilot and the operator links; True if a new attitude sample arrived."""
        tick = False
        now = self._now if self.p.lockstep else self.wall()
        for msg in self.link.poll(timeout):
            tick |= self._handle(self.link, msg, now)
        for link in self.operator_links:
            for msg in link.poll(0.0):
                self._handle(link, msg, now)
        return tick

    # -- outputs -------------------------------------------------------------------------------
    def _heartbeat(self) -> None:
        w = self.wall()
        if w - self._last_hb_sent >= 1.0:
            self._last_hb_sent = w
            for link in (self.link, *self.operator_links):
                link.send(
                    lambda mav: mav.heartbeat_encode(
                        m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE
                    )
                )

    def _command_long(self, command: int, *params: float) -> None:
        ps = (list(params) + [0.0] * 7)[:7]
        self.link.send(lambda mav: mav.command_long_encode(self.p.target_system, 1, command, 0, *ps))

    def _send_setpoint(self, cmd: AttitudeCommand, yaw: float, yaw_setpoint: float | None = None) -> float:
        v = self.config.vehicle
        tgt = m.attitude_target(
            cmd,
            self.p.autopilot,
            mass=v.mass,
            gravity=v.gravity,
            hover_thrust=self.p.hover_thrust,
            yaw=yaw,
            yaw_setpoint=yaw_setpoint,
            ardupilot_rates=self.p.ardupilot_rates,
        )
        t_ms = int(self._now * 1000) & 0xFFFFFFFF
        self.link.send(
            lambda mav: mav.set_attitude_target_encode(
                t_ms, self.p.target_system, 1, tgt.type_mask, tgt.q, *tgt.body_rates, tgt.thrust
            )
        )
        self.counts["setpoints"] += 1
        self._thrust = tgt.thrust / self.p.hover_thrust * v.mass * v.gravity  # what the autopilot got
        return tgt.thrust

    def _send_vision(self, state: VehicleState) -> None:
        """The estimate to the autopilot as external vision (:mod:`hardware.mavlink.vision`)."""
        odo = vision.odometry(state)
        if self.p.vision_output == "odometry":
            self.link.send(lambda mav: vision.encode_odometry(mav, odo))
        else:
            roll, pitch, yaw = euler(quaternion_matrix(odo.q))
            cov = list(odo.pose_covariance)
            self.link.send(
                lambda mav: mav.vision_position_estimate_encode(
                    odo.time_usec, *odo.position, roll, pitch, yaw, cov, odo.reset_counter
                )
            )
        self.counts["vision_sent"] += 1

    # -- start-up ------------------------------------------------------------------------------
    def connect(self) -> None:
        """Heartbeat until the autopilot answers; refuse a different autopilot than configured."""
        deadline = self.wall() + self.p.connect_timeout
        while self.autopilot_type < 0:
            self._heartbeat()
            self._pump(0.05)
            if self.wall() > deadline:
                self.mission.request(State.ABORTED, self._now, "no autopilot heartbeat")
                raise ConnectError(
                    f"no autopilot heartbeat on {self.link.url} within {self.p.connect_timeout:.0f} s "
                    "(is the autopilot running, and does it know where to send? a udpin side must hear first)"
                )
        if self.autopilot_type != self.p.autopilot.mav_autopilot:
            names = {m.MAV_AUTOPILOT_PX4: "PX4", m.MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot"}
            found = names.get(self.autopilot_type, f"autopilot type {self.autopilot_type}")
            self.mission.request(State.ABORTED, self._now, f"autopilot is {found}")
            raise ConnectError(
                f"the autopilot reports {found}, but --autopilot {self.p.autopilot.value} was given"
            )
        if self.p.autopilot is m.Autopilot.ARDUPILOT:  # PX4 streams these on an onboard link by itself
            for msg_id, hz in ((31, 100.0), (32, 50.0)):
                self._command_long(m.CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
        self.mission.request(
            State.WAITING, self._now, f"{self.p.autopilot.value} heartbeat, mode {self._mode_text()}"
        )

    def _standby_setpoint(self) -> None:
        """What streams before the control mode (PX4 needs a stream before OFFBOARD): the attitude
        the autopilot reports, at hover thrust, no yaw rate. A pilot may switch to the control mode
        in the air; until the runner learns of it (COMMAND_ACK, or the next heartbeat up to a second
        later) the vehicle keeps its attitude and height instead of falling."""
        v = self.config.vehicle
        a = self.attitude
        roll, pitch, yaw = (a.roll, a.pitch, a.yaw) if a is not None else (0.0, 0.0, 0.0)
        self._send_setpoint(AttitudeCommand(v.mass * v.gravity, roll, pitch, 0.0), yaw)

    def _request_mode(self) -> None:
        if self.p.autopilot is m.Autopilot.PX4:
            self._mode_request = m.px4_custom_mode("OFFBOARD")
        else:
            self._mode_request = int(m.control_mode_request(self.p.autopilot)[1])
        self._command_long(m.CMD_DO_SET_MODE, *m.control_mode_request(self.p.autopilot))

    def _request_arming(self, arm: bool) -> None:
        self._arm_request = arm
        self._command_long(m.CMD_ARM_DISARM, 1.0 if arm else 0.0)

    def wait_ready(self) -> None:
        """Stream standby setpoints until the autopilot is armed in its control mode, else refuse."""
        deadline = self.wall() + self.p.mode_timeout
        requested = -math.inf
        stream_start = self.wall()
        needed = " or ".join(m.CONTROL_MODES[self.p.autopilot])
        while True:
            self._heartbeat()
            self._pump(self.config.timestep)
            self._now = self.attitude.time if (self.p.lockstep and self.attitude) else self.wall()
            self._standby_setpoint()
            if self.p.request_mode and self.wall() - requested > 1.0 and self.wall() - stream_start > 0.6:
                requested = self.wall()
                if not self._in_control_mode():
                    self._request_mode()
                elif not self.armed:
                    self._request_arming(True)
            if self.armed and self._in_control_mode() and self.pose is not None:
                break
            if self.wall() > deadline:
                state = "armed" if self.armed else "disarmed"
                why = (
                    f"autopilot is {state} in mode {self._mode_text()}; mpc-teleop fly needs it armed in {needed}"
                    + ("" if self.pose is not None else ", and sends no position telemetry")
                )
                hint = (
                    " (the runner's mode and arming requests were refused)"
                    if self.p.request_mode
                    else ": switch it from the radio (or pass --request-mode on a bench)"
                )
                self.mission.request(State.ABORTED, self._now, why)
                raise ModeError(why + hint)
        if self.pose is None:  # the loop above leaves only with a pose
            raise ModeError("no position telemetry")
        self._ground_z = (
            float(self.pose.position[2]) if self.landed_state != m.MAV_LANDED_STATE_IN_AIR else math.nan
        )

    # -- the loop ------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Fly the mission; returns the run's summary. Raises only before the first take-off."""
        self.connect()
        self.wait_ready()
        if not self.mission.request(State.TAKEOFF, self._now, "armed in control mode"):
            raise ModeError(self.mission.events[-1].reason)
        self._begin_takeoff()
        ts = self.config.timestep
        next_tick = self.wall()
        while not self.mission.done:
            if self.p.lockstep:
                got = self._pump(0.2)
                if got and self.attitude is not None:
                    self._now = self.attitude.time
                elif not got:
                    self._check_link()
                    continue
            else:
                self._pump(max(next_tick - self.wall(), 0.0))
                if self.wall() < next_tick:
                    continue
                next_tick += ts
                if self.wall() - next_tick > 0.5:
                    next_tick = self.wall() + ts
                self._now = self.wall()
            self._heartbeat()
            self.tick()
        return self.summary()

    def _check_link(self) -> bool:
        fs = self.monitor.status(self._now, self.wall())
        if fs.link_lost and not self.mission.done:
            self._streaming = False
            self._failsafe(f"autopilot heartbeat lost for {fs.heartbeat_age:.1f} s: setpoint stream stopped")
            self.mission.request(State.LINK_LOST, self._now, "autopilot heartbeat lost")
            return True
        return False

    def _state(self) -> VehicleState | None:
        if self.estimator is not None:
            est = self.estimator(self._now)
            if est is not None and self.p.vision_output != "none":
                self._send_vision(est)
            return est
        if self.pose is None or self.attitude is None:
            return None
        a = self.attitude
        if self.pose.time != self._dr_pose_time:  # a new position sample: predict from it
            self._dr_pose_time = self.pose.time
            age = min(max(self._now - self.pose_stamp, 0.0), self.p.failsafe.pose_timeout)
            pred = self._dr.reset(
                self._now, self.pose.position + age * self.pose.velocity, self.pose.velocity
            )
        else:  # none since the last step: the attitude and the commanded thrust carry it on
            pred = self._dr.predict(self._now, self._thrust, a.roll, a.pitch, a.yaw) or self._dr.reset(
                self._now, self.pose.position, self.pose.velocity
            )
        fresh = self._now - self.pose_stamp <= self.p.failsafe.pose_timeout
        return VehicleState(
            self._now, pred.position.copy(), pred.velocity.copy(), a.yaw, a.roll, a.pitch, healthy=fresh
        )

    def _begin_takeoff(self) -> None:
        if self.pose is None:  # _guard_takeoff lets no take-off start without one
            raise ModeError("take-off without position telemetry")
        yaw = self.attitude.yaw if self.attitude else 0.0
        self._takeoff = (self._now, self.pose.position.copy(), yaw)

    def _track(
        self, ref: np.ndarray, vref: np.ndarray, state: VehicleState, yaw_target: float
    ) -> AttitudeCommand:
        cfg = self.config
        u = pd_feedforward(ref, vref, np.zeros(3), state.position, state.velocity, cfg.guidance)
        thrust, roll, pitch = acceleration_to_attitude(u, state.yaw, cfg.vehicle, cfg.guidance)
        rate = float(
            np.clip(cfg.yaw.gain * wrap_angle(yaw_target - state.yaw), -cfg.yaw.max_rate, cfg.yaw.max_rate)
        )
        return AttitudeCommand(thrust, roll, pitch, rate, u)

    def tick(self) -> None:
        """One control period: failsafes, the mission state, one setpoint."""
        now = self._now
        if self._check_link():
            return
        st = self.mission.state
        if st in (State.TAKEOFF, State.TELEOP, State.LANDING, State.POSE_HOLD) and (
            not self.armed or not self._in_control_mode()
        ):
            why = "disarmed" if not self.armed else f"mode changed to {self._mode_text()}"
            self._failsafe(f"pilot took over: {why}")
            self.mission.request(State.ABORTED, now, f"pilot took over ({why})")
            return
        fs = self.monitor.status(now, self.wall())
        state = self._state()
        if st in (State.TAKEOFF, State.TELEOP, State.LANDING) and fs.pose_lost:
            self._resume = st
            self._hold_ref = state.position.copy() if state is not None else None
            self._pose_back = None
            self._failsafe(f"pose lost for {fs.pose_age:.2f} s: holding on the predicted position")
            self.mission.request(State.POSE_HOLD, now, "position telemetry lost")
        elif st is State.POSE_HOLD and not fs.pose_lost:
            self._pose_back = now if self._pose_back is None else self._pose_back
            self._try_resume(now)
        elif st is State.POSE_HOLD and fs.land:
            self._failsafe("pose lost too long: autopilot landing")
            self.mission.request(State.FAILSAFE_LAND, now, "no pose: land")
            self._command_long(m.CMD_NAV_LAND)
            self._streaming = False
        st = self.mission.state
        if st is State.FAILSAFE_LAND:
            if not self.armed:
                self.mission.request(State.LANDED, now, "disarmed after the autopilot's landing")
            return
        if self.stop_requested and st in (State.TAKEOFF, State.TELEOP):
            self._begin_landing("stop requested")
            st = self.mission.state
        yaw = self.attitude.yaw if self.attitude else 0.0
        cmd: AttitudeCommand
        diag = None
        if state is None:  # no attitude or position yet: keep the attitude at hover thrust
            self._standby_setpoint()
            return
        if st is State.POSE_HOLD:
            cmd, diag = self._hold_step(state)
        elif st is State.TAKEOFF:
            cmd = self._takeoff_step(state)
        elif st is State.TELEOP:
            cmd, diag = self._teleop_step(state)
        elif st is State.LANDING:
            cmd = self._landing_step(state)
        else:
            return
        if self._streaming and not self.mission.done:
            thr = self._send_setpoint(cmd, yaw)
            if diag is not None:
                self._record(state, diag, thr, fs.operator_stale)

    def _try_resume(self, now: float) -> None:
        """Position telemetry is back: resume what the gap interrupted, from where the MAV is.

        Tele-operation re-anchors the progress on the path at the MAV's closest point and resumes
        once the MAV is within ``rejoin_tolerance`` of it (meanwhile the controller holds it on the
        path); take-off and landing restart their ramps here. A refused resume is asked again every
        ``retry_period``; still refused after ``pose_hold_time``, the runner lands.
        """
        if now - self._resume_tried < self.p.retry_period:
            return
        self._resume_tried = now
        if self.pose is None:
            return
        if self._resume is State.TELEOP:
            self.controller.reanchor(self.pose.position)
        if not self.mission.request(self._resume, now, "position telemetry back"):
            self.counts["resume_refused"] += 1
            if self._pose_back is not None and now - self._pose_back > self.p.failsafe.pose_hold_time:
                self._begin_landing("could not rejoin the path after the position gap")
            return
        if self._resume is State.TAKEOFF:
            self._begin_takeoff()
        elif self._resume is State.LANDING:
            self._land = (now, self.pose.position.copy())

    def _hold_step(self, state: VehicleState) -> tuple[AttitudeCommand, Any]:
        """Position control through a position gap (on the predicted state). In tele-operation the
        controller brakes along the path (the state is flagged unhealthy while the gap lasts, and
        the operator's input is ignored); in take-off and landing the MAV holds where the gap began."""
        if self._resume is State.TELEOP:
            op = OperatorInput(0.0, 0.0, self._last_op.yaw_mode)
            out = self.controller.step(state, op, self.field_source.update(self._now), now=self._now)
            for sink in self.sinks:
                sink(self._now, state, out.diagnostics, out.command)
            return out.command, out.diagnostics
        ref = self._hold_ref if self._hold_ref is not None else state.position
        yaw0 = self._takeoff[2] if self._takeoff is not None else state.yaw
        return self._track(ref, np.zeros(3), state, yaw0), None

    def _takeoff_step(self, state: VehicleState) -> AttitudeCommand:
        if self._takeoff is None:  # entered without _begin_takeoff: ramp from here
            self._takeoff = (self._now, state.position.copy(), state.yaw)
        t0, p0, yaw0 = self._takeoff
        goal = self.trajectory.position[0]
        d = goal - p0
        length = float(np.linalg.norm(d))
        u = d / length if length > 1e-9 else np.zeros(3)
        s = min(self.p.takeoff_speed * (self._now - t0), length)
        ref = p0 + s * u
        vref = self.p.takeoff_speed * u if s < length else np.zeros(3)
        near = float(np.linalg.norm(state.position - goal)) < self.p.takeoff_tolerance
        if s >= length and near and float(np.linalg.norm(state.velocity)) < 0.1:
            if self.mission.request(State.TELEOP, self._now, "at the trajectory start"):
                self.controller.reset(state)
                self._teleop_t0 = self._now
                cmd, _ = self._teleop_step(state)
                return cmd
        return self._track(ref, vref, state, yaw0)

    def _teleop_step(self, state: VehicleState) -> tuple[AttitudeCommand, Any]:
        t = self._now - self._teleop_t0
        end = self.p.duration if self.p.duration is not None else self.operator.end
        if end is not None and t >= end:
            self._begin_landing("tele-operation time over")
            return self._landing_step(state), None
        fs = self.monitor.status(self._now, self.wall())
        if isinstance(self.operator, ScriptOperator):
            self.monitor.operator_seen(self._now)
            fs = self.monitor.status(self._now, self.wall())
        sample = self.operator.sample(t)
        if fs.operator_stale or sample is None:
            if not self._stale:
                self._failsafe(
                    f"operator input stale ({fs.operator_age:.2f} s): speed zero, hold on the trajectory"
                )
            self._stale = True
            self.counts["operator_stale_steps"] += 1
            op = OperatorInput(0.0, 0.0, self._last_op.yaw_mode)
        else:
            if self._stale:
                self._failsafe("operator input back")
            self._stale = False
            op = sample.value
            self._last_op = op
        out = self.controller.step(state, op, self.field_source.update(self._now), now=self._now)
        for sink in self.sinks:
            sink(self._now, state, out.diagnostics, out.command)
        return out.command, out.diagnostics

    def _begin_landing(self, why: str) -> None:
        if self.mission.request(State.LANDING, self._now, why) and self.pose is not None:
            self._land = (self._now, self.pose.position.copy())

    def _landing_step(self, state: VehicleState) -> AttitudeCommand:
        if self._land is None:  # entered without _begin_landing: descend from here
            self._land = (self._now, state.position.copy())
        t0, p0 = self._land
        ground = self._ground_z if math.isfinite(self._ground_z) else p0[2] - 10.0
        z = max(p0[2] - self.p.land_speed * (self._now - t0), ground - 0.3)
        ref = np.array([p0[0], p0[1], z])
        vref = np.array([0.0, 0.0, -self.p.land_speed if z > ground - 0.3 else 0.0])
        yaw = self.attitude.yaw if self.attitude else 0.0
        on_ground = state.position[2] < ground + 0.05 and abs(state.velocity[2]) < 0.1
        if self.landed_state == m.MAV_LANDED_STATE_ON_GROUND or on_ground:
            self._landed_since = self._landed_since if self._landed_since is not None else self._now
        else:
            self._landed_since = None
        if self._landed_since is not None:
            if self._now - self._landed_since > 0.5:
                if self.p.request_mode:
                    self._request_arming(False)
                self.mission.request(State.LANDED, self._now, "touchdown")
            return AttitudeCommand(0.0, 0.0, 0.0, 0.0)
        return self._track(ref, vref, state, yaw)

    # -- records -------------------------------------------------------------------------------
    def _record(self, state: VehicleState, d: Any, thrust: float, stale: bool) -> None:
        p, v = state.position, state.velocity
        values = (
            self._now - self._teleop_t0, p[0], p[1], p[2], v[0], v[1], v[2], float(np.linalg.norm(v)),
            state.yaw, d.operator_speed, d.speed, d.index, d.progress, float(d.avoidance_active),
            float(d.emergency), float(STATUS_CODES[d.status]), d.mav_distance, d.clearance,
            thrust, float(STATE_CODES[self.mission.state]), float(stale),
        )  # fmt: skip
        for k, x in zip(SERIES, values, strict=True):
            self.rows[k].append(float(x))

    def series(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.rows.items()}

    def summary(self) -> dict[str, Any]:
        s = self.series()
        return {
            "autopilot": self.p.autopilot.value,
            "final_state": self.mission.state.value,
            "law": self.config.law,
            "teleop_steps": int(len(s["t"])),
            "final_progress": float(s["progress"][-1]) if len(s["t"]) else 0.0,
            "avoidance_active_s": float(np.sum(s["avoidance_active"] > 0) * self.config.timestep),
            "emergency_steps": int(np.sum(s["emergency"] > 0)),
            "counts": self.counts,
            "link": self.link.counters.as_dict(),
            "operator_links": [x.counters.as_dict() for x in self.operator_links],
            "failsafes": self.failsafe_events,
            "events": [
                {
                    "t": round(e.time, 3),
                    "from": e.source.value,
                    "to": e.target.value,
                    "reason": e.reason,
                    "accepted": e.accepted,
                }
                for e in self.mission.events
            ],
        }
