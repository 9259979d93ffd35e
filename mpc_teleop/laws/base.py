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

import numpy as np
from numpy.typing import NDArray

from ..obstacles import PathScan
from ..params import ControllerConfig
from ..trajectory import Trajectory

FloatArray = NDArray[np.float64]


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


@dataclass(frozen=True)
class SpeedDecision:
    """A law's output.

    Attributes:
        speed: v_f to fly, signed, m/s.
        acceleration: planned rate of change of that speed, m/s^2 (None: the controller
            differentiates ``speed``).
        avoidance_active: the law limited the operator's speed.
        stopping_distance: d_stop(k) of eq. (15), m (nan when not computed).
        status: short machine-readable state ("free", "braking", "hold", "fallback", ...).
        reason: human-readable why.
        law: name of the law that produced ``speed`` (the fallback's when it was taken).
        fallback: True when the primary law failed and another one decided.
        solve_time: time spent in an optimiser, s (0 for the analytic law).
    """

    speed: float
    acceleration: float | None
    avoidance_active: bool
    stopping_distance: float
    status: str
    reason: str
    law: str
    fallback: bool = False
    solve_time: float = 0.0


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
