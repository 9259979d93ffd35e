"""The speed-law interface: what filters the operator's speed against obstacles ahead.

A law gets, each control step, the operator's filtered speed (eq. 2) and the closest obstacle along
the path in the current direction (:class:`~mpc_teleop.obstacles.PathScan`), and returns the speed
to fly. Both laws share the geometry of :mod:`mpc_teleop.obstacles`; the controller applies the
emergency stop under d_safe and the stale-map stop on top of whichever law runs, so those hold for
both. A law's ``step`` never raises: a failure is a decision with a status and a reason.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from ..obstacles import PathScan
from ..params import ControllerConfig
from ..records import fast_frozen
from ..trajectory import Trajectory

FloatArray = NDArray[np.float64]


class Status(StrEnum):
    """What the step is doing: a law's decision, or the supervisor's stop on top of it.

    The order is that of :data:`STATUS_CODES` (the number logged in the series): the first three are
    what a speed law decides, the rest what the supervisor imposes.
    """

    FREE = "free"  # the operator's speed is flown
    BRAKING = "braking"  # the law limits the speed (eq. 16 or the MPC's plan)
    HOLD = "hold"  # at rest before the obstacle, at d_des
    EMERGENCY = "emergency"  # closer than d_safe: stabilisation at a point out of it
    LATE_OBSTACLE_STOP = "late_obstacle_stop"  # an obstacle just mapped inside the braking distance
    STALE_MAP_STOP = "stale_map_stop"  # the distance field is too old or cannot be read
    ESTIMATE_LOST_STOP = "estimate_lost_stop"  # the state estimate is unhealthy
    LAW_FAILED_STOP = "law_failed_stop"  # the speed law (and its fallback) failed this step


#: the number of each status in the logged series
STATUS_CODES: dict[Status, int] = {s: k for k, s in enumerate(Status)}


class Reason(StrEnum):
    """Why the step has its status (one per step; the numbers behind it are in ``detail``)."""

    NO_OBSTACLE = "no_obstacle"  # nothing ahead within reach of the braking law
    SLOWER_THAN_ENVELOPE = "slower_than_envelope"  # obstacle ahead, the operator is slow enough
    BRAKING_ENVELOPE = "braking_envelope"  # eq. (16): the speed is capped to stop at d_des
    PLAN_LIMITED = "plan_limited"  # the MPC's plan is bounded by the obstacle
    WITHIN_DESIRED = "within_desired"  # the obstacle is within d_des along the path
    WITHIN_SAFETY = "within_safety"  # the obstacle is within d_safe
    LATE_OBSTACLE = "late_obstacle"  # just mapped, too close to brake at a_stop before d_des
    MAP_TOO_OLD = "map_too_old"  # the field's stamp is older than max_map_age
    MAP_UNREADABLE = "map_unreadable"  # the field raised when queried
    ESTIMATE_LOST = "estimate_lost"  # the estimator reports itself unhealthy
    LAW_ERROR = "law_error"  # the law raised or returned a non-finite speed
    PATH_NOT_SEEN = "path_not_seen"  # the path ahead is unknown space: speed bounded to stop before it


#: the number of each reason in the logged series
REASON_CODES: dict[Reason, int] = {r: k for k, r in enumerate(Reason)}


class FallbackKind(StrEnum):
    """Why the MPC handed a step to its fallback law."""

    NOT_SOLVED = "QP not solved"
    NON_FINITE = "QP returned non-finite values"
    INFEASIBLE = "infeasible"
    DEADLINE = "deadline"
    ERROR = "error"


@fast_frozen
@dataclass(frozen=True)
class LawInput:
    """Everything a speed law may use at step k.

    Attributes:
        time: s.
        filtered_speed: v_f(k) after eq. (2), signed, m/s.
        direction: s, +1 or -1.
        mav_speed: v_c(k) = |v_k|, m/s.
        mav_path_speed: the MAV's velocity projected on the path tangent, signed like s, m/s.
        index: current fractional trajectory index.
        scan: closest obstacle along the path ahead.
        previous_speed: the speed the controller flew at step k-1 (the law's output then), m/s.
        mav_position: xi_k, world ENU, m.
        tracking_lag: how far the MAV trails its reference along the path in direction s, m
            (negative when it is ahead of it).
        reaction_delay: how old what the step acts on is by the time its command acts: the map's
            age, the state estimate's delay and the command latency, s. The MAV covers
            v_c * reaction_delay before any braking decided now begins, so both laws add it to
            their stopping distance.
    """

    time: float
    filtered_speed: float
    direction: int
    mav_speed: float
    mav_path_speed: float
    index: float
    scan: PathScan
    previous_speed: float
    mav_position: FloatArray
    tracking_lag: float
    reaction_delay: float = 0.0


@fast_frozen
@dataclass(frozen=True)
class SpeedDecision:
    """A law's output.

    Attributes:
        speed: v_f to fly, signed, m/s.
        acceleration: planned rate of change of that speed, m/s^2 (None: the controller
            differentiates ``speed``).
        avoidance_active: the law limited the operator's speed.
        stopping_distance: d_stop(k) of eq. (15), m (nan when not computed).
        status: what the law decided (:class:`Status`: free, braking or hold for a law).
        reason: why (:class:`Reason`).
        detail: the same for a human, with the numbers.
        law: name of the law that produced ``speed`` (the fallback's when it was taken).
        fallback: True when the primary law failed and another one decided.
        solve_time: time spent in an optimiser, s (0 for the analytic law).
        fallback_kind: why the primary law failed (None when it did not).
    """

    speed: float
    acceleration: float | None
    avoidance_active: bool
    stopping_distance: float
    status: Status
    reason: Reason
    detail: str
    law: str
    fallback: bool = False
    solve_time: float = 0.0
    fallback_kind: FallbackKind | None = None


class SpeedLaw(ABC):
    """A collision-filtering speed law."""

    name: str = "base"

    def __init__(self, config: ControllerConfig, trajectory: Trajectory) -> None:
        self.config = config
        self.trajectory = trajectory

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Forget any internal state (new mission, or after a law switch)."""

    @abstractmethod
    def step(self, inp: LawInput) -> SpeedDecision:
        """The speed to fly at this step; never raises."""
