"""The on-board runtime: the one loop that ``mpc-teleop sim``, ``mpc-teleop fly`` and the tests run.

Each control period (:meth:`Runtime.tick`):

1. the vehicle link (:mod:`hardware.links`) gives the clock and what the vehicle reported; the
   sensor sources add their messages (:mod:`perception.messages`: stereo frames, IMU samples,
   attitude, telemeter ranges, the autopilot's pose);
2. the messages go to their consumers: the **state source** (the autopilot's pose, or the on-board
   estimator), the **map source** (a given map, or the map built online from the stereo frames,
   placed with the state), the **operator source** (a script, MANUAL_CONTROL / RC_CHANNELS, the
   page);
3. the mission state machine (:mod:`hardware.mavlink.mission`, the paper's mission management)
   decides the phase: take-off on the downward telemeter to the trajectory start, tele-operation
   (the controller's step), landing on the telemeter, and the failsafes (position lost: level
   hover, then the autopilot's own landing; the pilot taking over; the link lost);
4. one attitude command goes to the link, one row to the series (:data:`SERIES`), the step to
   the telemetry sinks (ground station, MCAP log) and to the observers (the simulator's
   evaluator, which alone sees the truth).

Everything comes in through the constructor; nothing here knows whether the vehicle is the
simulator's plant or an autopilot over MAVLink, or whether the state is estimated on board.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from mpc_teleop.collector import tune_for_control_loop
from mpc_teleop.controller import Controller, Diagnostics
from mpc_teleop.field import DistanceField
from mpc_teleop.guidance import acceleration_to_attitude, pd_feedforward
from mpc_teleop.laws.base import REASON_CODES, STATUS_CODES
from mpc_teleop.operator import OperatorInput
from mpc_teleop.params import ControllerConfig, VehicleParams, check_range
from mpc_teleop.state import AttitudeCommand, VehicleState, wrap_angle
from mpc_teleop.trajectory import Trajectory
from perception.distance_field import GridDistanceField
from perception.messages import AttitudeSample, PoseSample, RangeSample

from .links import VehicleLink, VehicleStatus
from .mavlink.dead_reckoning import DeadReckoning
from .mavlink.mission import STATE_CODES, Event, Mission, State

FloatArray = NDArray[np.float64]


# -- the inputs ----------------------------------------------------------------------------------
class StateSource(Protocol):
    """The vehicle's state: the autopilot's pose (:class:`AutopilotState`) or the on-board
    estimator (:class:`perception.estimator.Estimator`)."""

    def feed(self, message: Any) -> None:
        """Take one message (ignore those it does not use)."""
        ...

    def state(self, now: float) -> VehicleState | None:
        """The state at ``now`` (s); None when there is none (not yet, or lost)."""
        ...


class MapSource(Protocol):
    """The controller's distance field: a given map (:class:`FixedMap`) or the map built online
    (:class:`perception.pipeline.PerceivedMap`)."""

    def feed(self, message: Any, state: VehicleState | None) -> None:
        """Take one message; ``state`` is the vehicle's state at this period (it places clouds)."""
        ...

    def field(self, now: float) -> DistanceField:
        """The field to read at ``now``; its ``stamp`` says how old its data is."""
        ...


class OperatorSource(Protocol):
    """The tele-operator: a script (:class:`ScriptOperator`), MANUAL_CONTROL / RC_CHANNELS, or
    the ground station's page."""

    def feed(self, message: Any, now: float) -> bool:
        """Offer a message that came over the link; True when it was an operator input."""
        ...

    def sample(self, teleop_time: float, now: float) -> OperatorInput | None:
        """The input at tele-operation time ``teleop_time``; None when it is missing or stale."""
        ...

    @property
    def end(self) -> float | None:
        """Tele-operation time at which the operator is done (None: never)."""
        ...


class SensorSource(Protocol):
    """Sensors that are not behind the vehicle link (a camera driver, the simulator's sensors)."""

    def poll(self, now: float) -> Sequence[Any]:
        """The messages due by ``now`` (s)."""
        ...


TelemetrySink = Callable[[float, VehicleState, Diagnostics, AttitudeCommand], None]


@dataclass(frozen=True)
class StepRecord:
    """One control period, as observers see it (after the decision, before the command is flown).

    Attributes:
        time: mission time, s.
        teleop_time: tele-operation time, s (nan outside tele-operation).
        state: the mission state.
        vehicle: the state the loop used (None: none).
        diagnostics: the controller's step (None outside tele-operation).
        command: what goes to the link.
        height: the height above the floor the loop used, m (nan: none).
    """

    time: float
    teleop_time: float
    state: State
    vehicle: VehicleState | None
    diagnostics: Diagnostics | None
    command: AttitudeCommand
    height: float


Observer = Callable[[StepRecord], None]


# -- simple sources ------------------------------------------------------------------------------
class AutopilotState:
    """The autopilot's own estimate: its last :class:`~perception.messages.PoseSample` and
    :class:`~perception.messages.AttitudeSample`.

    Between two position samples, and through a gap in them, the position is predicted from the
    last sample: with ``vehicle`` by eq. (7) of the controller's model under the commanded thrust
    and the reported attitude (:class:`~hardware.mavlink.dead_reckoning.DeadReckoning`; the
    runtime feeds every command it sends), else along the last velocity. A prediction older than
    ``timeout`` is flagged unhealthy (the runtime holds); older than ``max_gap`` there is no state.

    Args:
        vehicle: the controller's vehicle model, for the prediction (None: constant velocity).
        timeout: age of the last position sample beyond which the state is unhealthy, s.
        max_gap: age beyond which there is no state at all, s.
    """

    def __init__(
        self, vehicle: VehicleParams | None = None, timeout: float = 0.3, max_gap: float = 1.0
    ) -> None:
        if not 0 < timeout <= max_gap:
            raise ValueError(f"AutopilotState: need 0 < timeout ({timeout}) <= max_gap ({max_gap}) s")
        self.timeout = timeout
        self.max_gap = max_gap
        self.reckoning = DeadReckoning(vehicle.mass, vehicle.gravity) if vehicle is not None else None
        self.pose: PoseSample | None = None
        self.attitude: AttitudeSample | None = None
        self.thrust = vehicle.mass * vehicle.gravity if vehicle is not None else 0.0

    def feed(self, message: Any) -> None:
        if isinstance(message, PoseSample):
            self.pose = message
            if self.reckoning is not None:
                self.reckoning.reset(message.time, message.position, message.velocity)
        elif isinstance(message, AttitudeSample):
            self.attitude = message
        elif isinstance(message, AttitudeCommand):
            self.thrust = float(message.thrust)

    def state(self, now: float) -> VehicleState | None:
        p, a = self.pose, self.attitude
        if p is None or a is None:
            return None
        age = max(now - p.time, 0.0)
        if age > self.max_gap:
            return None
        position, velocity = p.position + age * p.velocity, p.velocity
        if self.reckoning is not None and age > 0:
            pred = self.reckoning.predict(now, self.thrust, a.roll, a.pitch, a.yaw)
            if pred is not None:
                position, velocity = pred.position.copy(), pred.velocity.copy()
        return VehicleState(now, position, velocity, a.yaw, a.roll, a.pitch, healthy=age <= self.timeout)


class FixedMap:
    """A map known in advance (the simulator's ground truth, a prior map): always fresh, its stamp
    ``delay`` seconds behind the clock."""

    def __init__(self, field: GridDistanceField, delay: float = 0.0) -> None:
        self.distance_field = field
        self.delay = delay

    def feed(self, message: Any, state: VehicleState | None) -> None:
        pass

    def field(self, now: float) -> DistanceField:
        self.distance_field.stamp = now - self.delay
        return self.distance_field


class ScriptOperator:
    """An operator given as a function of tele-operation time (a scripted operator's ``at``, the
    page's live input, a log's recorded input): always fresh."""

    def __init__(self, source: Callable[[float], OperatorInput], end: float | None = None) -> None:
        self.source = source
        self._end = end

    def feed(self, message: Any, now: float) -> bool:
        return False

    def sample(self, teleop_time: float, now: float) -> OperatorInput | None:
        return self.source(max(teleop_time, 0.0))

    @property
    def end(self) -> float | None:
        return self._end


# -- parameters, series --------------------------------------------------------------------------
@dataclass(frozen=True)
class RuntimeParams:
    """The mission around the controller.

    Attributes:
        duration: tele-operation time before landing, s (None: the operator's end, or until a stop
            is requested).
        land: land when tele-operation ends (False: the run ends in the air, as a what-if flight
            starting at the trajectory start does).
        takeoff_speed: climb speed to the trajectory start, m/s.
        takeoff_tolerance: distance (and telemeter height error) to the start at which
            tele-operation may begin, m.
        land_speed: descent speed, m/s (half of it in the last ``flare_height``).
        flare_height: height above the floor under which the descent slows, m.
        touchdown_height: height above the floor (telemeter, tilt-compensated) under which, at
            rest, the vehicle is on the ground, m.
        touchdown_time: on the ground this long and the motors are stopped, s.
        range_timeout: a telemeter reading older than this is not used, s.
        pose_hold_time: without a state this long while holding, the autopilot lands, s.
        airborne_start: the vehicle starts in the air where tele-operation begins (a what-if flight,
            a test): the take-off ends at once, wherever the vehicle is.
    """

    duration: float | None = None
    land: bool = True
    airborne_start: bool = False
    takeoff_speed: float = 0.5
    takeoff_tolerance: float = 0.15
    land_speed: float = 0.4
    flare_height: float = 0.5
    touchdown_height: float = 0.15
    touchdown_time: float = 0.5
    range_timeout: float = 0.2
    pose_hold_time: float = 2.0

    def __post_init__(self) -> None:
        for name, hi in (
            ("takeoff_speed", 3.0),
            ("takeoff_tolerance", 2.0),
            ("land_speed", 3.0),
            ("flare_height", 5.0),
            ("touchdown_height", 2.0),
            ("touchdown_time", 10.0),
            ("range_timeout", 10.0),
            ("pose_hold_time", 600.0),
        ):
            check_range(self, name, 0.0, hi, lo_open=True)
        if self.duration is not None:
            check_range(self, "duration", 0.0, 1e6)


SERIES = (
    "t", "teleop_time", "mission_state", "est_x", "est_y", "est_z", "est_vx", "est_vy", "est_vz",
    "est_speed", "est_yaw", "est_roll", "est_pitch", "healthy", "covariance_trace", "height",
    "ref_x", "ref_y", "ref_z", "operator_speed", "filtered_speed", "commanded_speed", "index",
    "progress", "avoidance_active", "emergency", "fallback", "mav_distance", "clearance_map",
    "stopping_distance", "yaw_reference", "yaw_desired", "yaw_relative", "yaw_flipped", "thrust",
    "cmd_roll", "cmd_pitch", "cmd_yaw_rate", "ux", "uy", "uz", "step_time", "solve_time", "law_mpc",
    "status_code", "reason_code", "operator_stale",
)  # fmt: skip
"""The runtime's series, one row per control period, every phase: mission time and tele-operation
time (s, nan outside it), the mission state (:data:`~hardware.mavlink.mission.STATE_CODES`), the
state the loop used (``est_*``, world ENU, m, m/s, rad; health, covariance trace m^2), the height
above the floor (m), then the controller's diagnostics (nan outside tele-operation) and the
command (thrust N, angles rad, yaw rate rad/s, acceleration m/s^2), the status and reason as their
numbers (:data:`~mpc_teleop.laws.base.STATUS_CODES`, :data:`~mpc_teleop.laws.base.REASON_CODES`)."""

_AIRBORNE = (State.TAKEOFF, State.TELEOP, State.LANDING, State.POSE_HOLD)


class FloatRows:
    """Rows of ``width`` floats kept in one growing buffer of C doubles, not as tuples of Python
    floats: a flight's records then do not grow the Python object heap step after step. (With
    tuples, some 60 new float objects a period filled fresh heap pages, and the next allocations
    to touch those pages first, most of them inside the control step, took the page faults: about
    one step in three of the wall mission had one.) The values are the ones ``np.asarray(rows,
    dtype=float)`` gives."""

    def __init__(self, width: int) -> None:
        self.width = width
        self._data = array("d")

    def append(self, values: Sequence[float]) -> None:
        """Add one row; raises ValueError when it is not ``width`` values long."""
        if len(values) != self.width:
            raise ValueError(f"a row of {len(values)} values, expected {self.width}")
        n = len(self._data)
        try:
            self._data.extend(values)
        except TypeError:  # a value that array does not take (None, ...): numpy's conversion
            del self._data[n:]
            self._data.extend(np.asarray(values, dtype=float).tolist())

    def __len__(self) -> int:
        return len(self._data) // self.width

    def array(self) -> FloatArray:
        """The rows so far, (rows, width), a copy."""
        return np.array(self._data, dtype=float).reshape(-1, self.width)


@dataclass
class RunResult:
    """What a run produced: the series (:data:`SERIES`), the mission's figures, its events."""

    series: dict[str, FloatArray]
    summary: dict[str, Any]
    events: list[Event]


# -- the loop ------------------------------------------------------------------------------------
class Runtime:
    """The on-board loop (see the module docstring).

    Args:
        trajectory: the reference T of eq. (1).
        config: the controller's parameters.
        link: the vehicle.
        state: the state source.
        map: the map source.
        operator: the operator source.
        sensors: sensor sources besides the link.
        params: the mission around the controller.
        sinks: telemetry sinks, called at every tele-operation step ``sink(t, state, diagnostics,
            command)``.
        listeners: called with every mission event (taken or refused).
        observers: called with every :class:`StepRecord`.
        pacer: called with the mission time of each control period as it begins, before anything
            else of the period (``hardware.gui.RealtimePacer.wait``: the simulator paced to the
            wall clock); None: the periods follow each other as fast as they run.
    """

    def __init__(
        self,
        trajectory: Trajectory,
        config: ControllerConfig,
        link: VehicleLink,
        state: StateSource,
        map: MapSource,
        operator: OperatorSource,
        *,
        sensors: Sequence[SensorSource] = (),
        params: RuntimeParams | None = None,
        sinks: Sequence[TelemetrySink] = (),
        listeners: Sequence[Callable[[Event], None]] = (),
        observers: Sequence[Observer] = (),
        pacer: Callable[[float], None] | None = None,
    ) -> None:
        self.trajectory = trajectory
        self.pacer = pacer
        self.config = config
        self.link = link
        self.state_source = state
        self.map_source = map
        self.operator = operator
        self.sensors = list(sensors)
        self.params = params or RuntimeParams()
        self.sinks = list(sinks)
        self.observers = list(observers)
        self.controller = Controller(trajectory, config)
        self.mission = Mission(guards={State.TELEOP: self._guard_teleop}, listeners=list(listeners))
        self.stop_requested = False
        self.now = 0.0
        self._rows = FloatRows(len(SERIES))  # one per control period, in SERIES' order
        self.counts = {"operator_stale_steps": 0, "pose_lost_steps": 0, "teleop_steps": 0}
        self.last_field: DistanceField | None = None
        self._status = VehicleStatus(0.0)
        self._finished = False
        self._teleop_t0 = math.nan
        self._takeoff: tuple[float, FloatArray, float] | None = None
        self._land: tuple[FloatArray, float] | None = None  # (where the descent began, z reference)
        self._ground_z = math.nan
        self._range: RangeSample | None = None
        self._landed_since: float | None = None
        self._lost_since = math.nan
        self._hold_ref: FloatArray | None = None
        self._resume = State.TELEOP
        self._stale = False
        self._last_op = OperatorInput()
        self._hover = AttitudeCommand(config.vehicle.mass * config.vehicle.gravity, 0.0, 0.0, 0.0)

    # -- running -------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.mission.done or self._finished

    def run(self) -> RunResult:
        """Fly the mission to its end. Raises only when the link refuses to start."""
        try:
            status = self.link.start()
        except Exception as exc:
            self.mission.request(State.ABORTED, self.now, f"vehicle not ready: {exc}")
            raise
        self.mission.request(State.WAITING, status.time, "vehicle link up")
        next_status: VehicleStatus | None = status
        tune_for_control_loop()
        while not self.done:
            if next_status is not None:
                if self.pacer is not None:
                    self.pacer(next_status.time)
                self.tick(next_status)
            if not self.done:
                next_status = self.link.next()
        return self.result()

    def tick(self, status: VehicleStatus) -> None:
        """One control period (see the module docstring)."""
        now = self.now = status.time
        self._status = status
        latency = getattr(self.link, "command_latency", None)  # a link that measures it (TIMESYNC)
        if isinstance(latency, float) and latency != self.controller.command_latency:
            self.controller.set_command_latency(latency)
        st = self.mission.state
        if not status.connected:
            if st in _AIRBORNE or st in (State.WAITING, State.FAILSAFE_LAND):
                self.mission.request(State.LINK_LOST, now, "vehicle link lost")
            return
        if st is State.TELEOP and self._teleop_over() and not self.params.land:
            self._finished = True  # the run ends in the air, with tele-operation
            return
        state = self._take_messages(status, now)
        if st in _AIRBORNE and (not status.armed or not status.in_control_mode):
            why = "disarmed" if not status.armed else f"mode changed to {status.mode or 'another mode'}"
            self.mission.request(State.ABORTED, now, f"pilot took over ({why})")
            return
        if st is State.WAITING:
            if status.armed and status.in_control_mode and state is not None:
                if self.mission.request(State.TAKEOFF, now, "armed in control mode"):
                    self._begin_takeoff(state)
            else:
                return
        self._failsafes(state, now)
        st = self.mission.state
        if st is State.FAILSAFE_LAND:
            if not status.armed or status.on_ground:
                self.mission.request(State.LANDED, now, "on the ground after the autopilot's landing")
            return
        if self.stop_requested and st in (State.TAKEOFF, State.TELEOP):
            self._begin_landing(state, "stop requested")
        diag: Diagnostics | None = None
        st = self.mission.state
        if state is None:  # nothing to control on: level at hover thrust
            cmd = self._hover
        elif st is State.POSE_HOLD:
            cmd, diag = self._hold_step(state)
        elif st is State.TAKEOFF:
            cmd, diag = self._takeoff_step(state)
        elif st is State.TELEOP:
            cmd, diag = self._teleop_step(state)
        elif st is State.LANDING:
            cmd = self._landing_step(state)
        else:
            return
        if self._finished:
            return
        self._record(state, diag, cmd)
        yaw = state.yaw if state is not None else 0.0
        self.link.send(cmd, yaw)
        self.state_source.feed(cmd)  # the command flown: a state source may predict with it

    def _take_messages(self, status: VehicleStatus, now: float) -> VehicleState | None:
        """Hand this period's messages to their consumers; returns the state."""
        messages = list(status.messages)
        for source in self.sensors:
            messages.extend(source.poll(now))
        for msg in messages:
            if isinstance(msg, RangeSample):
                self._range = msg
            self.state_source.feed(msg)
            self.operator.feed(msg, now)
        state = self.state_source.state(now)
        for msg in messages:
            self.map_source.feed(msg, state)
        return state

    def _failsafes(self, state: VehicleState | None, now: float) -> None:
        """The state estimate lost (none, or unhealthy: a position gap, the odometry lost) while
        airborne: hold (see :meth:`_hold_step`); back: resume from where the MAV is; lost for
        ``pose_hold_time``: land, on the state if there is one, else through the autopilot."""
        st = self.mission.state
        lost = state is None or not state.healthy
        if lost and (st in (State.TAKEOFF, State.TELEOP) or (st is State.LANDING and state is None)):
            self._resume = st
            self._lost_since = now
            self._hold_ref = None if state is None else np.asarray(state.position, dtype=float).copy()
            why = "no state estimate" if state is None else "state estimate unhealthy"
            self.mission.request(State.POSE_HOLD, now, f"{why}: holding")
        elif st is State.POSE_HOLD and not lost and state is not None:
            if self._resume is State.TELEOP:
                self.controller.reanchor(state.position)
            if self.mission.request(self._resume, now, "state estimate back"):
                if self._resume is State.TAKEOFF:
                    self._begin_takeoff(state)
                elif self._resume is State.LANDING:
                    self._land = None
        elif st is State.POSE_HOLD and now - self._lost_since > self.params.pose_hold_time:
            if state is not None:
                self._begin_landing(
                    state, f"state estimate lost for {self.params.pose_hold_time:g} s: landing"
                )
            else:
                self.mission.request(State.FAILSAFE_LAND, now, "no state estimate: the autopilot lands")
                self.link.land()
        if self.mission.state is State.POSE_HOLD:
            self.counts["pose_lost_steps"] += 1

    def _hold_step(self, state: VehicleState) -> tuple[AttitudeCommand, Diagnostics | None]:
        """Position control through a loss of the estimate, on the state there is (the autopilot's
        prediction, the estimator's dead reckoning). In tele-operation the controller brakes along
        the path whatever the operator asks (it stops on an unhealthy state); in take-off the MAV
        holds where the loss began."""
        if self._resume is State.TELEOP:
            return self._teleop_step(state)
        ref = self._hold_ref if self._hold_ref is not None else np.asarray(state.position, dtype=float)
        yaw = self._takeoff[2] if self._takeoff is not None else float(state.yaw)
        return self._track(ref, np.zeros(3), state, yaw), None

    # -- height on the telemeter ---------------------------------------------------------------
    def _measured_height(self, state: VehicleState) -> float:
        """Height above the floor from a fresh telemeter reading (tilt-compensated), m; nan: none."""
        r = self._range
        if r is None or self.now - r.time > self.params.range_timeout:
            return math.nan
        return float(r.range * math.cos(state.roll) * math.cos(state.pitch))

    def _height(self, state: VehicleState) -> float:
        """Height above the floor: the telemeter's, else the state's above the take-off point, m."""
        h = self._measured_height(state)
        if math.isfinite(h):
            return h
        return float(state.position[2] - self._ground_z) if math.isfinite(self._ground_z) else math.nan

    # -- take-off ------------------------------------------------------------------------------
    def _begin_takeoff(self, state: VehicleState) -> None:
        p = np.asarray(state.position, dtype=float).copy()
        self._takeoff = (self.now, p, float(state.yaw))
        h = self._measured_height(state)
        if not math.isfinite(self._ground_z):
            self._ground_z = float(p[2] - h) if math.isfinite(h) else float(p[2])

    def _guard_teleop(self) -> tuple[bool, str]:
        if self.params.airborne_start and self.mission.state is State.TAKEOFF:
            return True, ""
        if self._resume is State.TELEOP and self.mission.state is State.POSE_HOLD:
            return True, ""  # resuming where the MAV is: the controller re-anchors on the path
        state = self.state_source.state(self.now)
        if state is None:
            return False, "no state estimate"
        d = float(np.linalg.norm(state.position - self.trajectory.position[0]))
        if d > 2 * self.params.takeoff_tolerance:
            return False, f"{d:.2f} m from the trajectory start"
        return True, ""

    def _takeoff_step(self, state: VehicleState) -> tuple[AttitudeCommand, Diagnostics | None]:
        if self._takeoff is None:
            self._begin_takeoff(state)
        t0, p0, yaw0 = self._takeoff if self._takeoff is not None else (self.now, state.position, state.yaw)
        goal = self.trajectory.position[0]
        d = goal - p0
        length = float(np.linalg.norm(d))
        u = d / length if length > 1e-9 else np.zeros(3)
        s = min(self.params.takeoff_speed * (self.now - t0), length)
        ref = p0 + s * u
        vref = self.params.takeoff_speed * u if s < length else np.zeros(3)
        tol = self.params.takeoff_tolerance
        horizontal = float(np.linalg.norm((state.position - goal)[:2]))
        height_error = abs(self._height(state) - (goal[2] - self._ground_z))
        if not math.isfinite(height_error):
            height_error = abs(float(state.position[2] - goal[2]))
        speed = float(np.linalg.norm(state.velocity))
        arrived = s >= length and horizontal < tol and height_error < tol and speed < 0.1
        if arrived or self.params.airborne_start:
            why = "airborne at the start" if self.params.airborne_start else "at the trajectory start"
            if self.mission.request(State.TELEOP, self.now, why):
                self.controller.reset(state)
                self._teleop_t0 = self.now
                return self._teleop_step(state)
        return self._track(ref, vref, state, yaw0), None

    # -- tele-operation ------------------------------------------------------------------------
    def _teleop_over(self) -> bool:
        end = self.params.duration if self.params.duration is not None else self.operator.end
        t = self.now - self._teleop_t0
        return end is not None and t >= end - 0.5 * self.config.timestep

    def _teleop_step(self, state: VehicleState) -> tuple[AttitudeCommand, Diagnostics | None]:
        t = self.now - self._teleop_t0
        if self._teleop_over():
            if not self.params.land:
                self._finished = True
                return self._hover, None
            self._begin_landing(state, "tele-operation time over")
            return self._landing_step(state), None
        op = self.operator.sample(t, self.now)
        if op is None:
            self._stale = True
            self.counts["operator_stale_steps"] += 1
            op = OperatorInput(0.0, 0.0, self._last_op.yaw_mode)
        else:
            self._stale = False
            self._last_op = op
        fld = self.last_field = self.map_source.field(self.now)
        out = self.controller.step(state, op, fld, now=self.now)
        self.counts["teleop_steps"] += 1
        for sink in self.sinks:
            sink(self.now, state, out.diagnostics, out.command)
        return out.command, out.diagnostics

    # -- landing -------------------------------------------------------------------------------
    def _begin_landing(self, state: VehicleState | None, why: str) -> None:
        if self.mission.request(State.LANDING, self.now, why) and state is not None:
            self._land = (np.asarray(state.position, dtype=float).copy(), float(state.position[2]))

    def _landing_step(self, state: VehicleState) -> AttitudeCommand:
        if self._land is None:
            self._land = (np.asarray(state.position, dtype=float).copy(), float(state.position[2]))
        p0, z_ref = self._land
        p = self.params
        height = self._height(state)
        ground = self._ground_z if math.isfinite(self._ground_z) else p0[2] - 10.0
        speed = p.land_speed if not (height < p.flare_height) else 0.5 * p.land_speed
        z_ref = max(z_ref - speed * self.config.timestep, ground - 0.3)
        self._land = (p0, z_ref)
        on_ground = bool(self._status.on_ground) or (
            height < p.touchdown_height and abs(float(state.velocity[2])) < 0.1
        )
        if on_ground:
            self._landed_since = self._landed_since if self._landed_since is not None else self.now
        else:
            self._landed_since = None
        if self._landed_since is not None:
            if self.now - self._landed_since > p.touchdown_time:
                self.link.disarm()
                self.mission.request(State.LANDED, self.now, "touchdown")
            return AttitudeCommand(0.0, 0.0, 0.0, 0.0)
        vref = np.array([0.0, 0.0, -speed if z_ref > ground - 0.3 else 0.0])
        return self._track(np.array([p0[0], p0[1], z_ref]), vref, state, float(state.yaw))

    def _track(self, ref: FloatArray, vref: FloatArray, state: VehicleState, yaw: float) -> AttitudeCommand:
        """Eq. (9)'s PD + feedforward to a position reference, with the yaw held at ``yaw``."""
        cfg = self.config
        u = pd_feedforward(ref, vref, np.zeros(3), state.position, state.velocity, cfg.guidance)
        thrust, roll, pitch = acceleration_to_attitude(u, state.yaw, cfg.vehicle, cfg.guidance)
        rate = float(np.clip(cfg.yaw.gain * wrap_angle(yaw - state.yaw), -cfg.yaw.max_rate, cfg.yaw.max_rate))
        return AttitudeCommand(thrust, roll, pitch, rate, u)

    # -- records -------------------------------------------------------------------------------
    def _record(self, state: VehicleState | None, d: Diagnostics | None, cmd: AttitudeCommand) -> None:
        nan = math.nan
        teleop_t = self.now - self._teleop_t0 if math.isfinite(self._teleop_t0) and d is not None else nan
        height = self._height(state) if state is not None else nan
        if state is not None:
            p, v = state.position, state.velocity
            est = (*p, *v, float(np.linalg.norm(v)), state.yaw, state.roll, state.pitch)
            health = (float(state.healthy), state.covariance_trace)
        else:
            est, health = (nan,) * 10, (0.0, nan)
        if d is not None:
            ctrl: tuple[float, ...] = (
                *d.reference_position, d.operator_speed, d.filtered_speed, d.speed, d.index, d.progress,
                float(d.avoidance_active), float(d.emergency), float(d.fallback), d.mav_distance,
                d.clearance, d.stopping_distance, d.yaw_reference, d.yaw_desired,
                float(d.yaw_mode == "relative"), float(d.yaw_flipped),
            )  # fmt: skip
        else:
            ctrl = (nan,) * 18
        u = cmd.acceleration if cmd.acceleration is not None else (nan, nan, nan)
        values = (
            self.now, teleop_t, float(STATE_CODES[self.mission.state]), *est, *health, height, *ctrl,
            cmd.thrust, cmd.roll, cmd.pitch, cmd.yaw_rate, *u,
            d.step_time if d is not None else nan, d.solve_time if d is not None else nan,
            float(d.law == "mpc") if d is not None else nan,
            float(STATUS_CODES[d.status]) if d is not None else nan,
            float(REASON_CODES[d.reason]) if d is not None else nan, float(self._stale),
        )  # fmt: skip
        self._rows.append(values)
        rec = StepRecord(self.now, teleop_t, self.mission.state, state, d, cmd, height)
        for observer in self.observers:
            observer(rec)

    def series(self) -> dict[str, FloatArray]:
        """The series so far, one array per column of :data:`SERIES`."""
        a = self._rows.array()
        return {k: a[:, i].copy() for i, k in enumerate(SERIES)}

    def _event_time(self, target: State, source: State | None = None) -> float | None:
        for e in self.mission.events:
            if e.accepted and e.target is target and (source is None or e.source is source):
                return e.time
        return None

    def summary(self) -> dict[str, Any]:
        """The mission's own figures: its phases' end times (``takeoff_s``: tele-operation began;
        ``landing_s``: touched down; None when not reached), the final state, counts and events."""
        return {
            "final_state": self.mission.state.value,
            "takeoff_s": self._event_time(State.TELEOP, State.TAKEOFF),
            "landing_s": self._event_time(State.LANDED),
            "teleop_steps": self.counts["teleop_steps"],
            "counts": dict(self.counts),
            "events": [
                {
                    "t": round(e.time, 3),
                    "from": e.source.value,
                    "to": e.target.value,
                    "reason": e.reason,
                    "accepted": e.accepted,
                }
                for e in self.mission.events
            ],  # fmt: skip
        }

    def result(self) -> RunResult:
        return RunResult(self.series(), self.summary(), list(self.mission.events))
