"""An autopilot over MAVLink as the on-board runtime's vehicle link (:mod:`hardware.links`).

What it does on the wire:

- heartbeats as an onboard controller (MAV_TYPE_ONBOARD_CONTROLLER, component 191, 1 Hz), waits for
  the autopilot's heartbeat and refuses a different autopilot than configured;
- before the control mode, streams the attitude the autopilot reports at hover thrust (PX4 needs
  a stream before OFFBOARD; a pilot switching in the air keeps attitude and height until the
  runtime takes over), and with ``request_mode`` switches the mode and arms by itself;
- takes a mode or arming change from the COMMAND_ACK of its own request at once, and from the next
  heartbeat otherwise;
- hands the runtime, each period, what came in decoded into :mod:`perception.messages`:
  LOCAL_POSITION_NED (or ODOMETRY) -> :class:`PoseSample`, ATTITUDE_QUATERNION ->
  :class:`AttitudeSample`, HIGHRES_IMU -> :class:`ImuSample`, a downward DISTANCE_SENSOR ->
  :class:`RangeSample`; MANUAL_CONTROL and RC_CHANNELS as they are, for the operator source;
- streams SET_ATTITUDE_TARGET in the form each autopilot expects
  (:func:`hardware.mavlink.messages.attitude_target`);
- as an observer of the runtime's steps, sends the on-board estimate to the autopilot as external
  vision (:mod:`hardware.mavlink.vision`) when ``vision_output`` says so;
- stops streaming when the autopilot's heartbeat is lost (``connected`` False: the autopilot's own
  offboard-loss failsafe takes over);
- measures the command latency: once a second a TIMESYNC request (``tc1 = 0``, ``ts1`` our clock,
  ns); the autopilot's answer echoes ``ts1``, and half the round trip is the one-way latency
  (:attr:`MavlinkLink.command_latency`: the median of the last round trips; the runtime hands it to
  the controller's stopping distance). Not in lockstep: there the autopilot's clock, not the wall's,
  is the vehicle's time. Answers that echo a ``ts1`` we never sent (another client's, behind a
  router: TIMESYNC answers are broadcast) are counted and ignored. A TIMESYNC request of the
  autopilot (ArduPilot sends them) is answered with our clock, which is the autopilot's as we
  estimate it: the external-vision stamps are on that clock, so the offset it estimates is ours.

Clock: the runtime's clock is the autopilot's (``time_boot`` of its messages), so that sensor stamps,
the camera's and the control clock agree. In lockstep each new ATTITUDE_QUATERNION is a period; in
real time a period is ``timestep`` of wall time, and the clock is the newest attitude stamp plus the
wall time since it arrived.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from mpc_teleop.params import ControllerConfig
from mpc_teleop.state import AttitudeCommand, euler, quaternion_matrix
from perception.errors import FrameError
from perception.messages import AttitudeSample, ImuSample, PoseSample, RangeSample

from ..links import VehicleStatus
from . import messages as m
from . import vision
from .connection import Link
from .errors import ConnectError, ModeError, ParamError
from .sensor_stream import decode_distance_sensor, decode_highres_imu

OPERATOR_MESSAGES = ("MANUAL_CONTROL", "RC_CHANNELS")
_ROUND_TRIPS = 9  # TIMESYNC round trips the latency is the median of


@dataclass(frozen=True)
class LinkParams:
    """The MAVLink vehicle link.

    Attributes:
        autopilot: "px4" (OFFBOARD) or "ardupilot" (GUIDED_NOGPS).
        hover_thrust: normalised thrust that holds the vehicle (PX4 MPC_THR_HOVER; ArduPilot
            MOT_THST_HOVER), 0..1.
        request_mode: switch the mode and arm from here (simulated autopilot, bench); in flight the
            safety pilot does both on the radio.
        mode_timeout: wait this long for arming and the mode, then refuse to start, s.
        connect_timeout: wait this long for the autopilot's heartbeat, s.
        heartbeat_timeout: no autopilot heartbeat this long and the link is lost, s.
        lockstep: one period per new attitude sample, on the autopilot's clock.
        ardupilot_rates: ArduPilot type_mask 0 (body rates as feed-forward) instead of 7.
        vision_output: "none", "odometry" or "vision_position_estimate".
        target_system: the vehicle's MAVLink system id.
    """

    autopilot: m.Autopilot = m.Autopilot.PX4
    hover_thrust: float = 0.5
    request_mode: bool = False
    mode_timeout: float = 10.0
    connect_timeout: float = 10.0
    heartbeat_timeout: float = 2.0
    lockstep: bool = False
    ardupilot_rates: bool = False
    vision_output: str = "none"
    target_system: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "autopilot", m.Autopilot(self.autopilot))
        if not 0.0 < self.hover_thrust < 1.0:
            raise ParamError(f"LinkParams.hover_thrust = {self.hover_thrust}: allowed range is (0, 1)")
        for name in ("mode_timeout", "connect_timeout", "heartbeat_timeout"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ParamError(f"LinkParams.{name} = {v!r}: must be positive")
        if self.vision_output not in ("none", "odometry", "vision_position_estimate"):
            raise ParamError(
                f"LinkParams.vision_output = {self.vision_output!r}: none, odometry or vision_position_estimate"
            )


class MavlinkLink:
    """The runtime's vehicle link to an autopilot (see the module docstring).

    Args:
        link: the MAVLink connection to the autopilot.
        config: the controller's configuration (vehicle mass and gravity for the thrust, timestep).
        params: see :class:`LinkParams`.
        operator_links: more links whose MANUAL_CONTROL / RC_CHANNELS reach the operator source.
    """

    def __init__(
        self,
        link: Link,
        config: ControllerConfig,
        params: LinkParams | None = None,
        operator_links: tuple[Link, ...] = (),
    ) -> None:
        self.link = link
        self.config = config
        self.p = params or LinkParams()
        self.operator_links = operator_links
        self.mode = -1
        self.armed = False
        self.autopilot_type = -1
        self.landed_state = 0
        self.attitude: AttitudeSample | None = None
        self.pose: PoseSample | None = None
        self.counts = {
            "setpoints": 0,
            "vision_sent": 0,
            "mode_from_ack": 0,
            "invalid_sensor": 0,
            "timesync_round_trips": 0,  # answers to our own requests
            "timesync_foreign": 0,  # answers to requests we never sent (another client's)
            "timesync_answered": 0,  # the autopilot's requests we answered
        }
        self._inbox: list[Any] = []
        self._t0 = time.monotonic()
        self._last_hb_sent = -math.inf
        self._heartbeat_seen = -math.inf
        self._heartbeat_clock = -math.inf  # the autopilot's clock at its last heartbeat
        self._heard = -math.inf  # wall time of the last message from the autopilot
        self._attitude_wall = -math.inf
        self._new_attitude = False
        self._next_tick = -math.inf
        self._mode_request: int | None = None
        self._arm_request: bool | None = None
        self._streaming = True
        self.lost = False
        #: the estimate's position covariance now (3x3, m^2), for ODOMETRY; None: a third of the trace
        self.position_covariance: Callable[[], Any] | None = None
        #: controller-to-autopilot latency measured by TIMESYNC, s (None: no round trip yet)
        self.command_latency: float | None = None
        self._timesync_requests = m.TimesyncRequests()
        self._round_trips: list[float] = []
        self._last_timesync = -math.inf

    # -- clock ---------------------------------------------------------------------------------
    def wall(self) -> float:
        return time.monotonic() - self._t0

    def now(self) -> float:
        """The autopilot's clock now, s (0 before its first attitude sample)."""
        a = self.attitude
        if a is None:
            return 0.0
        return a.time if self.p.lockstep else a.time + max(self.wall() - self._attitude_wall, 0.0)

    def autopilot_time(self, monotonic: float) -> float:
        """A ``time.monotonic()`` stamp (a camera driver's) on the autopilot's clock, s."""
        a = self.attitude
        if a is None:
            return monotonic - self._t0
        return a.time + (monotonic - self._t0 - self._attitude_wall)

    # -- state of the autopilot ------------------------------------------------------------------
    def in_control_mode(self) -> bool:
        return m.mode_name(self.p.autopilot, self.mode) in m.CONTROL_MODES[self.p.autopilot]

    def mode_text(self) -> str:
        return m.mode_name(self.p.autopilot, self.mode) if self.mode >= 0 else "unknown"

    def _status(self) -> VehicleStatus:
        msgs, self._inbox = tuple(self._inbox), []
        on_ground = {m.MAV_LANDED_STATE_ON_GROUND: True, m.MAV_LANDED_STATE_IN_AIR: False}.get(
            self.landed_state
        )
        return VehicleStatus(
            self.now(),
            msgs,
            armed=self.armed,
            in_control_mode=self.in_control_mode(),
            mode=self.mode_text(),
            connected=not self.lost,
            on_ground=on_ground,
        )

    # -- input ---------------------------------------------------------------------------------
    def _handle(self, source: Link, msg: Any) -> None:
        kind = msg.get_type()
        src = msg.get_srcSystem()
        if kind in OPERATOR_MESSAGES:
            target = getattr(msg, "target", src)
            if kind == "MANUAL_CONTROL" and target not in (0, self.p.target_system):
                source.counters.unexpected += 1
            else:
                self._inbox.append(msg)
            return
        if source is not self.link or src != self.p.target_system:
            if kind not in ("HEARTBEAT", "STATUSTEXT"):
                source.counters.unexpected += 1
            return
        try:
            self._decode(kind, msg)
        except FrameError:  # finite-looking but unusable values: counted, never raised
            self.counts["invalid_sensor"] += 1
            source.counters.invalid += 1

    def _decode(self, kind: str, msg: Any) -> None:
        if kind == "HEARTBEAT":
            if msg.get_srcComponent() != m.MAV_COMP_ID_AUTOPILOT1 or msg.autopilot == m.MAV_AUTOPILOT_INVALID:
                return
            self._heartbeat_seen = self.wall()
            self._heartbeat_clock = self.now()
            self.mode = int(msg.custom_mode)
            self.armed = bool(msg.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)
            self.autopilot_type = int(msg.autopilot)
        elif kind == "ATTITUDE_QUATERNION":
            att = m.decode_attitude(msg)
            if att is None:
                raise FrameError("ATTITUDE_QUATERNION: not a rotation")
            if self.attitude is None or att.time > self.attitude.time:
                self.attitude = AttitudeSample(att.time, att.roll, att.pitch, att.yaw)
                self._attitude_wall = self.wall()
                self._new_attitude = True
                self._inbox.append(self.attitude)
        elif kind == "LOCAL_POSITION_NED":
            pose = m.decode_local_position(msg)
            if pose is None:
                raise FrameError("LOCAL_POSITION_NED: not finite")
            self.pose = PoseSample(pose.time, pose.position, pose.velocity)
            self._inbox.append(self.pose)
        elif kind == "ODOMETRY":
            dec = m.decode_odometry(msg)
            if dec is None:
                raise FrameError("ODOMETRY: not finite")
            p, a = dec
            self.pose = PoseSample(p.time, p.position, p.velocity)
            self._inbox.append(self.pose)
            if self.attitude is None or a.time > self.attitude.time:
                self.attitude = AttitudeSample(a.time, a.roll, a.pitch, a.yaw)
                self._attitude_wall = self.wall()
                self._new_attitude = True
                self._inbox.append(self.attitude)
        elif kind == "HIGHRES_IMU":
            r = decode_highres_imu(msg)
            if r is not None:
                self._inbox.append(ImuSample(r.time, r.specific_force, r.angular_rate))
        elif kind == "DISTANCE_SENSOR":
            d = decode_distance_sensor(msg)
            if d is not None:
                self._inbox.append(RangeSample(d.time, d.range))
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        elif kind == "COMMAND_ACK":
            self._command_ack(int(msg.command), int(msg.result))
        elif kind == "TIMESYNC":
            self._timesync(msg)
        elif kind in ("STATUSTEXT", "SYS_STATUS", "PARAM_VALUE"):
            pass
        else:
            self.link.counters.unexpected += 1

    def _timesync(self, msg: Any) -> None:
        """A TIMESYNC: the autopilot's request (``tc1`` 0) is answered with our clock in ``tc1``;
        an answer to our own request (``ts1`` ours) gives half its round trip."""
        ts1 = int(msg.ts1)
        if int(msg.tc1) == 0:
            tc1 = max(int(self.now() * 1e9), 1)  # never 0: that would read as a request
            self.link.send(lambda mav: mav.timesync_encode(tc1, ts1))
            self.counts["timesync_answered"] += 1
            return
        rtt = self._timesync_requests.round_trip(ts1, self.wall())
        if rtt is None:
            self.counts["timesync_foreign"] += 1
            return
        self.counts["timesync_round_trips"] += 1
        self._round_trips = [*self._round_trips[-(_ROUND_TRIPS - 1) :], rtt]
        rt = sorted(self._round_trips)
        self.command_latency = 0.5 * rt[len(rt) // 2]

    def _command_ack(self, command: int, result: int) -> None:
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

    def _pump(self, timeout: float) -> None:
        for msg in self.link.poll(timeout):
            self._heard = self.wall()
            self._handle(self.link, msg)
        for link in self.operator_links:
            for msg in link.poll(0.0):
                self._handle(link, msg)
        if self._heartbeat_lost() and self.autopilot_type >= 0:
            if not self.lost:
                print(
                    f"[{self.now():8.2f}] failsafe: autopilot heartbeat lost: setpoint stream stopped",
                    file=sys.stderr,
                    flush=True,
                )
            self.lost = True
            self._streaming = False

    def _heartbeat_lost(self) -> bool:
        """No heartbeat for ``heartbeat_timeout``: of wall time in real time; in lockstep of the
        autopilot's clock (a loaded machine slows the simulated time, not the link), or no message
        at all for five times as long of wall time."""
        timeout = self.p.heartbeat_timeout
        if not self.p.lockstep:
            return self.wall() - self._heartbeat_seen > timeout
        return self.now() - self._heartbeat_clock > timeout or self.wall() - self._heard > 5 * timeout

    # -- output --------------------------------------------------------------------------------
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

    def _request_timesync(self) -> None:
        w = self.wall()
        if self.p.lockstep or w - self._last_timesync < 1.0:
            return
        self._last_timesync = w
        ts1 = int(w * 1e9) + 1  # never 0
        self._timesync_requests.sent(ts1, w)
        self.link.send(lambda mav: mav.timesync_encode(0, ts1))

    def _command_long(self, command: int, *params: float) -> None:
        ps = (list(params) + [0.0] * 7)[:7]
        self.link.send(lambda mav: mav.command_long_encode(self.p.target_system, 1, command, 0, *ps))

    def _setpoint(self, cmd: AttitudeCommand, yaw: float) -> None:
        v = self.config.vehicle
        tgt = m.attitude_target(
            cmd,
            self.p.autopilot,
            mass=v.mass,
            gravity=v.gravity,
            hover_thrust=self.p.hover_thrust,
            yaw=yaw,
            ardupilot_rates=self.p.ardupilot_rates,
        )
        t_ms = int(self.now() * 1000) & 0xFFFFFFFF
        self.link.send(
            lambda mav: mav.set_attitude_target_encode(
                t_ms, self.p.target_system, 1, tgt.type_mask, tgt.q, *tgt.body_rates, tgt.thrust
            )
        )
        self.counts["setpoints"] += 1

    def _standby(self) -> None:
        v = self.config.vehicle
        a = self.attitude
        roll, pitch, yaw = (a.roll, a.pitch, a.yaw) if a is not None else (0.0, 0.0, 0.0)
        self._setpoint(AttitudeCommand(v.mass * v.gravity, roll, pitch, 0.0), yaw)

    def _request_mode(self) -> None:
        if self.p.autopilot is m.Autopilot.PX4:
            self._mode_request = m.px4_custom_mode("OFFBOARD")
        else:
            self._mode_request = int(m.control_mode_request(self.p.autopilot)[1])
        self._command_long(m.CMD_DO_SET_MODE, *m.control_mode_request(self.p.autopilot))

    def _request_arming(self, arm: bool) -> None:
        self._arm_request = arm
        self._command_long(m.CMD_ARM_DISARM, 1.0 if arm else 0.0)

    # -- the VehicleLink interface -------------------------------------------------------------
    def start(self) -> VehicleStatus:
        """Connect, then stream standby setpoints until armed in the control mode with attitude
        telemetry; raises :class:`ConnectError` or :class:`ModeError` (a message a user can act on)."""
        deadline = self.wall() + self.p.connect_timeout
        while self.autopilot_type < 0:
            self._heartbeat()
            self._pump(0.05)
            if self.wall() > deadline:
                raise ConnectError(
                    f"no autopilot heartbeat on {self.link.url} within {self.p.connect_timeout:.0f} s "
                    "(is the autopilot running, and does it know where to send? a udpin side must hear first)"
                )
        if self.autopilot_type != self.p.autopilot.mav_autopilot:
            names = {m.MAV_AUTOPILOT_PX4: "PX4", m.MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot"}
            found = names.get(self.autopilot_type, f"autopilot type {self.autopilot_type}")
            raise ConnectError(
                f"the autopilot reports {found}, but --autopilot {self.p.autopilot.value} was given"
            )
        if self.p.autopilot is m.Autopilot.ARDUPILOT:  # PX4 streams these on an onboard link by itself
            for msg_id, hz in ((31, 100.0), (32, 50.0)):
                self._command_long(m.CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
        deadline = self.wall() + self.p.mode_timeout
        stream_start = requested = self.wall()
        requested = -math.inf
        needed = " or ".join(m.CONTROL_MODES[self.p.autopilot])
        while True:
            self._heartbeat()
            self._pump(self.config.timestep)
            self._standby()
            if self.p.request_mode and self.wall() - requested > 1.0 and self.wall() - stream_start > 0.6:
                requested = self.wall()
                if not self.in_control_mode():
                    self._request_mode()
                elif not self.armed:
                    self._request_arming(True)
            if self.armed and self.in_control_mode() and self.attitude is not None:
                break
            if self.wall() > deadline:
                state = "armed" if self.armed else "disarmed"
                why = f"autopilot is {state} in mode {self.mode_text()}; mpc-teleop fly needs it armed in {needed}"
                if self.attitude is None:
                    why += ", and sends no attitude telemetry"
                hint = (
                    " (the mode and arming requests were refused)"
                    if self.p.request_mode
                    else ": switch it from the radio (or pass --request-mode on a bench)"
                )
                raise ModeError(why + hint)
        self._new_attitude = False
        self._next_tick = self.wall()
        return self._status()

    def next(self) -> VehicleStatus | None:
        """The next period's status; None when none came (a lockstep autopilot that went quiet)."""
        self._heartbeat()
        self._request_timesync()
        if self.p.lockstep:
            t_end = self.wall() + 0.2
            while not self._new_attitude and self.wall() < t_end and not self.lost:
                self._pump(0.02)
            if not self._new_attitude:
                return self._status() if self.lost else None
            self._new_attitude = False
            return self._status()
        ts = self.config.timestep
        self._next_tick += ts
        if self.wall() - self._next_tick > 0.5:  # fell far behind (a stalled machine): do not race
            self._next_tick = self.wall()
        while True:
            wait = self._next_tick - self.wall()
            self._pump(max(wait, 0.0))
            if wait <= 0 or self.lost:
                break
        return self._status()

    def send(self, command: AttitudeCommand, yaw: float) -> None:
        if self._streaming:
            self._setpoint(command, yaw)

    def land(self) -> None:
        """The autopilot lands by itself (MAV_CMD_NAV_LAND); the stream stops."""
        self._command_long(m.CMD_NAV_LAND)
        self._streaming = False

    def disarm(self) -> None:
        """After touch-down, with ``request_mode``: disarm, asking again until the autopilot says so
        (it refuses while it does not see the vehicle on the ground yet), for at most 3 s."""
        if not self.p.request_mode:
            return
        deadline = self.wall() + 3.0
        asked = -math.inf
        while self.armed and not self.lost and self.wall() < deadline:
            if self.wall() - asked > 0.3:
                asked = self.wall()
                self._request_arming(False)
            self._heartbeat()
            self._setpoint(AttitudeCommand(0.0, 0.0, 0.0, 0.0), self.attitude.yaw if self.attitude else 0.0)
            self._pump(self.config.timestep)

    # -- the estimate out ------------------------------------------------------------------------
    def observe(self, record: Any) -> None:
        """A runtime observer: the step's state goes to the autopilot as external vision."""
        state = getattr(record, "vehicle", None)
        if self.p.vision_output == "none" or state is None or not self._streaming:
            return
        variance = None
        if self.position_covariance is not None:  # the estimator's per-axis variances, world frame
            variance = [float(x) for x in self.position_covariance().diagonal()]
        odo = vision.odometry(state, variance)
        if self.p.vision_output == "odometry":
            self.link.send(lambda mav: vision.encode_odometry(mav, odo))
        else:
            roll, pitch, yaw = euler(quaternion_matrix(odo.q))  # of body FRD in the local FRD frame
            cov = list(odo.pose_covariance)
            self.link.send(
                lambda mav: mav.vision_position_estimate_encode(
                    odo.time_usec, *odo.position, roll, pitch, yaw, cov, odo.reset_counter
                )
            )
        self.counts["vision_sent"] += 1

    def close(self) -> None:
        self.link.close()
        for x in self.operator_links:
            x.close()
