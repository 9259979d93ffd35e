"""Failsafes of the onboard runner, as pure logic on timestamps (tested without a link).

- operator input stale (no MANUAL_CONTROL / RC_CHANNELS for ``operator_timeout``): the speed input
  becomes zero and the yaw rate zero, so the controller brakes and holds on the trajectory;
- autopilot heartbeat lost for ``heartbeat_timeout``: stop streaming setpoints and report (the
  autopilot's own offboard-loss failsafe, PX4 COM_OF_LOSS_T / ArduPilot GUID_TIMEOUT, takes over);
- pose lost (no position telemetry for ``pose_timeout``): hold on the position predicted from the
  autopilot's attitude and the commanded thrust (:mod:`hardware.mavlink.dead_reckoning`), braking
  along the path in tele-operation; after ``pose_hold_time`` more without pose, land through the
  autopilot (MAV_CMD_NAV_LAND). When the pose is back, tele-operation resumes from where the MAV is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import ParamError


@dataclass(frozen=True)
class FailsafeParams:
    """Timeouts of the failsafes, s."""

    operator_timeout: float = 0.5  # operator input older than this is zero speed, s
    heartbeat_timeout: float = 2.0  # no autopilot heartbeat this long: stop streaming, s
    pose_timeout: float = 0.3  # position telemetry older than this: hold, s
    pose_hold_time: float = 2.0  # holding without pose this long: land, s

    def __post_init__(self) -> None:
        for name in ("operator_timeout", "heartbeat_timeout", "pose_timeout", "pose_hold_time"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0.0 < v <= 600.0):
                raise ParamError(f"FailsafeParams.{name} = {v!r}: allowed range is (0, 600] s")


@dataclass(frozen=True)
class FailsafeStatus:
    """What the failsafes say at one instant."""

    operator_stale: bool
    link_lost: bool
    pose_lost: bool
    land: bool  # pose lost for longer than pose_timeout + pose_hold_time
    operator_age: float  # s (inf before the first input)
    heartbeat_age: float  # s
    pose_age: float  # s


class FailsafeMonitor:
    """Ages of the operator input, the autopilot heartbeat and the pose, against their timeouts.

    Times are whatever clock the caller uses, consistently per source (the runner measures the
    heartbeat on the wall clock and the rest on the control clock).
    """

    def __init__(self, params: FailsafeParams | None = None) -> None:
        self.params = params or FailsafeParams()
        self.operator_time = -math.inf
        self.heartbeat_time = -math.inf
        self.pose_time = -math.inf

    def operator_seen(self, t: float) -> None:
        self.operator_time = max(self.operator_time, t)

    def heartbeat_seen(self, t: float) -> None:
        self.heartbeat_time = max(self.heartbeat_time, t)

    def pose_seen(self, t: float) -> None:
        self.pose_time = max(self.pose_time, t)

    def status(self, now: float, wall: float | None = None) -> FailsafeStatus:
        """The failsafes at control time ``now`` (and wall time ``wall`` for the heartbeat)."""
        p = self.params
        wall = now if wall is None else wall
        op_age = now - self.operator_time
        hb_age = wall - self.heartbeat_time
        pose_age = now - self.pose_time
        return FailsafeStatus(
            operator_stale=op_age > p.operator_timeout,
            link_lost=hb_age > p.heartbeat_timeout,
            pose_lost=pose_age > p.pose_timeout,
            land=pose_age > p.pose_timeout + p.pose_hold_time,
            operator_age=op_age,
            heartbeat_age=hb_age,
            pose_age=pose_age,
        )
