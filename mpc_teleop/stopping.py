"""The physical limit of braking: ruckig's time-optimal, jerk-limited stop (1-DoF, along the path).

A braking profile (the analytic law of eqs. 15-16, or the MPC's plan) is compared with the fastest
stop the vehicle can make under a bounded acceleration a_max and jerk j_max. Two questions:

* from speed v_0 and acceleration a_0, how far and how long does the quickest stop take?
  (:func:`quickest_stop`, ruckig's velocity interface with target velocity 0, the maintainer's advice
  for stopping);
* with a distance budget d, what is the time-optimal stop that ends at rest exactly d ahead, and is
  the budget long enough at all? (:func:`stop_within`, ruckig's position interface).

From rest-acceleration (a_0 = 0) the quickest stop has a closed form (:func:`stop_distance`), used by
the MPC for its terminal condition:

* v_0 >= a_max^2 / j_max (trapezoidal acceleration): T = v_0 / a_max + a_max / j_max,
  D = v_0^2 / (2 a_max) + v_0 a_max / (2 j_max);
* otherwise (triangular): T = 2 sqrt(v_0 / j_max), D = v_0 sqrt(v_0 / j_max).

Both profiles are point-symmetric about their middle, so D = v_0 T / 2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Trajectory

from .errors import ConfigError

FloatArray = NDArray[np.float64]


def _check_limits(max_acceleration: float, max_jerk: float) -> None:
    for name, value in (("max_acceleration", max_acceleration), ("max_jerk", max_jerk)):
        if not (math.isfinite(value) and value > 0.0):
            raise ConfigError(f"{name} = {value!r}: must be a positive finite number")


def stop_time(speed: float, max_acceleration: float, max_jerk: float) -> float:
    """Duration of the quickest stop from |speed| with zero initial acceleration, s."""
    _check_limits(max_acceleration, max_jerk)
    v = abs(speed)
    if v >= max_acceleration**2 / max_jerk:
        return v / max_acceleration + max_acceleration / max_jerk
    return 2.0 * math.sqrt(v / max_jerk)


def stop_distance(speed: float, max_acceleration: float, max_jerk: float) -> float:
    """Length of the quickest stop from |speed| with zero initial acceleration, m (closed form)."""
    return 0.5 * abs(speed) * stop_time(speed, max_acceleration, max_jerk)


def max_speed_for_distance(distance: float, max_acceleration: float, max_jerk: float) -> float:
    """The largest speed (zero initial acceleration) that can stop within ``distance``, m/s.

    Inverse of :func:`stop_distance` (monotonic): a bisection on the closed form.
    """
    _check_limits(max_acceleration, max_jerk)
    if distance <= 0.0:
        return 0.0
    lo, hi = 0.0, 1.0
    while stop_distance(hi, max_acceleration, max_jerk) < distance:
        hi *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if stop_distance(mid, max_acceleration, max_jerk) <= distance:
            lo = mid
        else:
            hi = mid
    return lo


@dataclass(frozen=True)
class StopProfile:
    """A time-optimal jerk-limited stop along the path (1-DoF), from ruckig.

    Attributes:
        feasible: the stop ends at rest within the budget (always True for :func:`quickest_stop`).
        duration: time to rest, s.
        distance: path length covered until rest, m (signed like the initial speed).
        result: ruckig's result, as text.
    """

    feasible: bool
    duration: float
    distance: float
    result: str
    _trajectory: Trajectory | None = None

    def at(self, times: FloatArray | float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(position, speed, acceleration) at ``times`` (s, from the start of the stop), m, m/s, m/s^2."""
        t = np.atleast_1d(np.asarray(times, dtype=float))
        out = np.zeros((3, len(t)))
        if self._trajectory is None:
            return out[0], out[1], out[2]
        for k, tk in enumerate(t):
            p, v, a = self._trajectory.at_time(float(min(max(tk, 0.0), self.duration)))
            out[:, k] = (p[0], v[0], a[0])
        return out[0], out[1], out[2]


def _input(speed: float, acceleration: float, max_speed: float, max_acceleration: float, max_jerk: float):
    inp = InputParameter(1)
    inp.current_position = [0.0]
    inp.current_velocity = [float(speed)]
    inp.current_acceleration = [float(acceleration)]
    inp.target_velocity = [0.0]
    inp.target_acceleration = [0.0]
    inp.max_velocity = [max(float(max_speed), abs(float(speed)))]
    inp.max_acceleration = [float(max_acceleration)]
    inp.max_jerk = [float(max_jerk)]
    return inp


def quickest_stop(speed: float, acceleration: float, max_acceleration: float, max_jerk: float) -> StopProfile:
    """The time-optimal stop from (speed, acceleration) under a_max and j_max (velocity interface).

    Args:
        speed: initial path speed, m/s (signed).
        acceleration: initial path acceleration, m/s^2 (signed).
        max_acceleration: a_max, m/s^2.
        max_jerk: j_max, m/s^3.
    """
    _check_limits(max_acceleration, max_jerk)
    inp = _input(speed, acceleration, abs(speed), max_acceleration, max_jerk)
    inp.control_interface = ControlInterface.Velocity
    traj = Trajectory(1)
    result = Ruckig(1).calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        return StopProfile(False, math.nan, math.nan, str(result))
    p, _, _ = traj.at_time(traj.duration)
    return StopProfile(True, float(traj.duration), float(p[0]), str(result), traj)


def stop_within(
    distance: float,
    speed: float,
    max_acceleration: float,
    max_jerk: float,
    *,
    acceleration: float = 0.0,
    max_speed: float | None = None,
) -> StopProfile:
    """The time-optimal profile that comes to rest exactly ``distance`` ahead (position interface).

    A budget shorter than the quickest stop cannot be met: the profile is then the quickest stop
    itself, with ``feasible=False`` (ruckig would otherwise overshoot and come back).

    Args:
        distance: distance budget along the direction of ``speed``, m (>= 0).
        speed: initial speed towards the budget's end, m/s (>= 0).
        max_acceleration: a_max, m/s^2.
        max_jerk: j_max, m/s^3.
        acceleration: initial acceleration, m/s^2.
        max_speed: speed bound on the way, m/s (default: the initial speed).
    """
    _check_limits(max_acceleration, max_jerk)
    if not math.isfinite(distance) or distance < 0.0:
        raise ConfigError(f"distance = {distance!r}: must be a finite number >= 0")
    quickest = quickest_stop(speed, acceleration, max_acceleration, max_jerk)
    if quickest.feasible and quickest.distance > distance + 1e-9:
        return StopProfile(
            False,
            quickest.duration,
            quickest.distance,
            "budget shorter than the quickest stop",
            quickest._trajectory,
        )
    inp = _input(
        speed, acceleration, max_speed if max_speed is not None else abs(speed), max_acceleration, max_jerk
    )
    inp.target_position = [float(distance)]
    traj = Trajectory(1)
    result = Ruckig(1).calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        return StopProfile(False, math.nan, math.nan, str(result))
    return StopProfile(True, float(traj.duration), float(distance), str(result), traj)
