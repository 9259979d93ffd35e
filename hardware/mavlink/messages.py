"""What the onboard runner and the simulated autopilot say to each other, as plain values.

Flight modes of the two autopilots, the SET_ATTITUDE_TARGET (#82) each expects, and the decoding of
the telemetry the controller reads (ATTITUDE_QUATERNION #31, LOCAL_POSITION_NED #32, ODOMETRY #331).
Frames are converted by :mod:`hardware.mavlink.frames` only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from mpc_teleop.state import AttitudeCommand

from .frames import body_rates_for_yaw_rate, controller_quaternion, convert, mavlink_attitude

FloatArray = NDArray[np.float64]

MAV_TYPE_QUADROTOR = 2
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
MAV_STATE_CRITICAL = 5
MAV_STATE_EMERGENCY = 6
MAV_LANDED_STATE_TAKEOFF = 3
MAV_LANDED_STATE_LANDING = 4
MAV_FRAME_LOCAL_NED = 1
MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_INFO = 6

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_ARM_DISARM = 400
CMD_GET_HOME_POSITION = 410
CMD_INJECT_FAILURE = 420
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
#: COMPONENT_ARM_DISARM param2 that forces a disarm in the air
FORCE_DISARM = 21196
FAILURE_UNIT_SENSOR_VIO = 6
FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL = 105
FAILURE_TYPE_OK = 0
FAILURE_TYPE_OFF = 1

#: what an autopilot streams that the onboard runner reads nothing from
AUTOPILOT_CHATTER = frozenset(
    {
        "STATUSTEXT",
        "SYS_STATUS",
        "TIMESYNC",
        "PARAM_VALUE",
        "ATTITUDE",
        "BATTERY_STATUS",
        "HOME_POSITION",
        "GLOBAL_POSITION_INT",
        "AUTOPILOT_VERSION",
        "MESSAGE_INTERVAL",
        "PING",
    }
)

#: SET_ATTITUDE_TARGET type_mask bits (set = ignore)
IGNORE_ROLL_RATE = 1
IGNORE_PITCH_RATE = 2
IGNORE_YAW_RATE = 4
IGNORE_THRUST = 64
IGNORE_ATTITUDE = 128
IGNORE_BODY_RATES = IGNORE_ROLL_RATE | IGNORE_PITCH_RATE | IGNORE_YAW_RATE

#: SET_POSITION_TARGET_LOCAL_NED type_mask bits (set = ignore)
POS_IGNORE_POSITION = 1 | 2 | 4
POS_IGNORE_VELOCITY = 8 | 16 | 32
POS_IGNORE_ACCELERATION = 64 | 128 | 256
POS_FORCE = 512
POS_IGNORE_YAW = 1024
POS_IGNORE_YAW_RATE = 2048


class Autopilot(StrEnum):
    PX4 = "px4"
    ARDUPILOT = "ardupilot"

    @property
    def mav_autopilot(self) -> int:
        return MAV_AUTOPILOT_PX4 if self is Autopilot.PX4 else MAV_AUTOPILOT_ARDUPILOTMEGA


# PX4: custom_mode = main_mode << 16 | sub_mode << 24 (px4_custom_mode.h)
PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}
# ArduPilot Copter flight modes (mode.h)
ARDUCOPTER = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    9: "LAND",
    16: "POSHOLD",
    17: "BRAKE",
    20: "GUIDED_NOGPS",
}


def px4_custom_mode(main: str, sub: str | None = None) -> int:
    """PX4 custom_mode of a main mode name and optional AUTO sub mode name."""
    main_id = {v: k for k, v in PX4_MAIN.items()}[main]
    sub_id = {v: k for k, v in PX4_AUTO_SUB.items()}[sub] if sub else 0
    return (main_id << 16) | (sub_id << 24)


def mode_name(autopilot: Autopilot, custom_mode: int) -> str:
    """Human name of a heartbeat's custom_mode (``AUTO.LAND``, ``GUIDED_NOGPS``, ``UNKNOWN(n)``)."""
    if autopilot is Autopilot.PX4:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        name = PX4_MAIN.get(main, f"UNKNOWN({custom_mode})")
        if main == 4 and sub in PX4_AUTO_SUB:
            name += "." + PX4_AUTO_SUB[sub]
        return name
    return ARDUCOPTER.get(custom_mode, f"UNKNOWN({custom_mode})")


#: modes in which the autopilot follows SET_ATTITUDE_TARGET
CONTROL_MODES = {Autopilot.PX4: ("OFFBOARD",), Autopilot.ARDUPILOT: ("GUIDED_NOGPS", "GUIDED")}


def control_mode_request(autopilot: Autopilot) -> tuple[float, float, float]:
    """(param1, param2, param3) of MAV_CMD_DO_SET_MODE that selects the control mode."""
    if autopilot is Autopilot.PX4:
        return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 6.0, 0.0
    return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 20.0, 0.0


@dataclass(frozen=True)
class AttitudeTarget:
    """The fields of one SET_ATTITUDE_TARGET."""

    type_mask: int
    q: tuple[float, float, float, float]  # [w, x, y, z], FRD -> NED
    body_rates: tuple[float, float, float]  # FRD, rad/s
    thrust: float  # 0..1 (see :func:`attitude_target`)


def normalised_thrust(thrust: float, mass: float, gravity: float, hover_thrust: float) -> float:
    """Autopilot thrust 0..1 for a collective thrust in N: ``hover_thrust`` at m g, linear around it."""
    return float(np.clip(hover_thrust * thrust / (mass * gravity), 0.0, 1.0))


def attitude_target(
    cmd: AttitudeCommand,
    autopilot: Autopilot,
    *,
    mass: float,
    gravity: float,
    hover_thrust: float,
    yaw: float,
    yaw_setpoint: float | None = None,
    ardupilot_rates: bool = False,
) -> AttitudeTarget:
    """The SET_ATTITUDE_TARGET that carries a controller command.

    PX4 (OFFBOARD): type_mask 3, roll and pitch in q at the current ``yaw``, the yaw rate as body-rate
    feed-forward, normalised thrust. ArduPilot (GUIDED_NOGPS, GUID_OPTIONS bit 3 so that thrust is
    thrust): body rates are all-or-none, so either type_mask 7 with the yaw in q (``yaw_setpoint``, the
    integrated yaw-rate command) or type_mask 0 with all three body rates as feed-forward.

    Args:
        cmd: thrust (N), roll, pitch (rad, FLU), yaw rate (rad/s about world z up).
        yaw: current yaw, ENU, rad.
        yaw_setpoint: ArduPilot attitude-only mode: the yaw to hold, ENU, rad (default ``yaw``).
    """
    thr = normalised_thrust(cmd.thrust, mass, gravity, hover_thrust)
    if not all(math.isfinite(x) for x in (cmd.roll, cmd.pitch, cmd.yaw_rate, thr)):
        cmd = AttitudeCommand(mass * gravity, 0.0, 0.0, 0.0)
        thr = hover_thrust
    if autopilot is Autopilot.PX4:
        q = controller_quaternion(cmd.roll, cmd.pitch, yaw)
        rates = body_rates_for_yaw_rate(cmd.yaw_rate, q)
        return AttitudeTarget(
            IGNORE_ROLL_RATE | IGNORE_PITCH_RATE, tuple(q), (0.0, 0.0, float(rates[2])), thr
        )
    if ardupilot_rates:
        q = controller_quaternion(cmd.roll, cmd.pitch, yaw)
        rates = body_rates_for_yaw_rate(cmd.yaw_rate, q)
        return AttitudeTarget(0, tuple(q), (float(rates[0]), float(rates[1]), float(rates[2])), thr)
    q = controller_quaternion(cmd.roll, cmd.pitch, yaw if yaw_setpoint is None else yaw_setpoint)
    return AttitudeTarget(
        IGNORE_ROLL_RATE | IGNORE_PITCH_RATE | IGNORE_YAW_RATE, tuple(q), (0.0, 0.0, 0.0), thr
    )


@dataclass(frozen=True)
class Pose:
    """Telemetry in the controller's frames."""

    time: float  # autopilot time, s
    position: FloatArray  # ENU, m
    velocity: FloatArray  # ENU, m/s


@dataclass(frozen=True)
class Attitude:
    time: float  # autopilot time, s
    roll: float  # FLU, rad
    pitch: float  # FLU, rad (positive nose down)
    yaw: float  # ENU, rad


def _finite(*values: float) -> bool:
    return all(isinstance(v, int | float) and math.isfinite(v) for v in values)


def decode_attitude(msg: object) -> Attitude | None:
    """ATTITUDE_QUATERNION -> controller angles; None if the values are unusable."""
    q = [getattr(msg, k) for k in ("q1", "q2", "q3", "q4")]
    if not _finite(*q) or not 0.5 < math.sqrt(sum(x * x for x in q)) < 1.5:
        return None
    roll, pitch, yaw = mavlink_attitude(q)
    return Attitude(msg.time_boot_ms / 1e3, roll, pitch, yaw)  # type: ignore[attr-defined]


def decode_local_position(msg: object) -> Pose | None:
    """LOCAL_POSITION_NED -> ENU position and velocity; None if not finite."""
    v = [getattr(msg, k) for k in ("x", "y", "z", "vx", "vy", "vz")]
    if not _finite(*v):
        return None
    p, _ = convert(vector=v[:3])
    vel, _ = convert(vector=v[3:])
    return Pose(msg.time_boot_ms / 1e3, p, vel)  # type: ignore[attr-defined]


def decode_odometry(msg: object) -> tuple[Pose, Attitude] | None:
    """ODOMETRY (frame LOCAL_NED/FRD, velocity in the world frame) -> pose and attitude."""
    v = [msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz]  # type: ignore[attr-defined]
    q = list(msg.q)  # type: ignore[attr-defined]
    if not _finite(*v, *q) or not 0.5 < math.sqrt(sum(x * x for x in q)) < 1.5:
        return None
    t = msg.time_usec / 1e6  # type: ignore[attr-defined]
    p, _ = convert(vector=v[:3])
    vel, _ = convert(vector=v[3:])
    roll, pitch, yaw = mavlink_attitude(q)
    return Pose(t, p, vel), Attitude(t, roll, pitch, yaw)


def body_rates_frd(
    roll: float, pitch: float, roll_rate: float, pitch_rate: float, yaw_rate: float
) -> tuple[float, float, float]:
    """Body rates (p, q, r) in FRD, rad/s, of the controller's Euler angles and their rates (FLU,
    R = Rz(yaw) Ry(pitch) Rx(roll)): omega_body = E(roll, pitch) (roll', pitch', yaw'), then FLU -> FRD
    flips q and r."""
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    p = roll_rate - sp * yaw_rate
    q = cr * pitch_rate + sr * cp * yaw_rate
    r = -sr * pitch_rate + cr * cp * yaw_rate
    return p, -q, -r


def euler_rates_flu(
    roll: float, pitch: float, p: float, q_frd: float, r_frd: float
) -> tuple[float, float, float]:
    """Inverse of :func:`body_rates_frd`: (roll', pitch', yaw') in rad/s of FRD body rates."""
    q, r = -q_frd, -r_frd
    sr, cr = math.sin(roll), math.cos(roll)
    cp = max(math.cos(pitch), 1e-3)
    tp = math.sin(pitch) / cp
    return p + (q * sr + r * cr) * tp, q * cr - r * sr, (q * sr + r * cr) / cp


class TimesyncRequests:
    """Our TIMESYNC (#111) requests in flight: each request's ``ts1`` (ns, never 0) and the wall
    time it was sent, s. An answer pops its request; requests older than ``horizon`` s are dropped
    when the next is sent, so a peer that never answers costs nothing."""

    def __init__(self, horizon: float = 5.0) -> None:
        self.horizon = horizon
        self._sent: dict[int, float] = {}

    def sent(self, ts1: int, wall: float) -> None:
        """Record a request sent at wall time ``wall``."""
        self._sent = {k: t for k, t in self._sent.items() if wall - t < self.horizon}
        self._sent[ts1] = wall

    def round_trip(self, ts1: int, wall: float) -> float | None:
        """The round trip of the request an answer with ``ts1`` answers, received at wall time
        ``wall``, s; None for a request we did not send (another client's) or one older than the
        horizon."""
        sent = self._sent.pop(ts1, None)
        if sent is None:
            return None
        rtt = wall - sent
        return rtt if 0.0 <= rtt < self.horizon else None
