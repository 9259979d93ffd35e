"""Yaw reference and control, eqs. (10)-(13), with the turnaround behaviour of section V.

Absolute mode: psi_r = psi_des, with psi_des(0) = psi_c when the mode is entered.
Relative mode: psi_r = psi_des + path heading (eq. 11), with psi_des(0) = 0 when entered; the path
heading is the direction from the current reference point to the one ``h`` seconds ahead in the
current direction s.

Turnaround (section V): in relative mode, when the path heading jumps by more than 90 degrees while
the MAV moves, or has moved faster than ``turnaround_speed`` within the last ``release_after``
seconds (a trajectory turnaround, or the operator reversing),
the reference takes the opposite angle (psi_r + pi) instead of asking for a quick half turn. Once
the MAV has been slower than ``turnaround_speed`` for ``release_after`` seconds, the reference
follows the user input back (at the yaw-rate saturation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .operator import YawMode
from .params import YawParams
from .state import wrap_angle
from .trajectory import Trajectory


def integrate_desired(previous: float, yaw_rate: float, timestep: float) -> float:
    """Eq. (10): psi_des(k) = psi_des(k-1) + omega_des t_s (wrapped)."""
    return float(wrap_angle(previous + yaw_rate * timestep))


def path_heading(trajectory: Trajectory, index: float, direction: int, horizon_samples: float) -> float:
    """Eq. (11)'s atan2(e2^T (xi_{i+s h} - xi_i), e1^T (xi_{i+s h} - xi_i)), rad.

    Where the two points coincide horizontally (a vertical path or an end), looks further, then
    backwards; returns nan if the path has no horizontal extent there.
    """
    x0, y0, _ = trajectory.position_at(index)
    for h in (horizon_samples, 4 * horizon_samples):
        x1, y1, _ = trajectory.position_at(index + direction * h)
        dx, dy = x1 - x0, y1 - y0
        if math.hypot(dx, dy) > 1e-3:
            return math.atan2(dy, dx)
    xb, yb, _ = trajectory.position_at(index - direction * horizon_samples)
    dx, dy = x0 - xb, y0 - yb
    if math.hypot(dx, dy) > 1e-3:
        return math.atan2(dy, dx)
    return float("nan")


def yaw_rate_command(reference: float, current: float, gain: float, max_rate: float) -> float:
    """Eqs. (12)-(13): u_psi = k_psi (psi_r - psi_c), on the wrapped error, saturated."""
    err = float(wrap_angle(reference - current))
    return min(max(gain * err, -max_rate), max_rate)


@dataclass
class YawOutput:
    reference: float  # psi_r, rad
    desired: float  # psi_des, rad
    rate: float  # u_psi, rad/s
    flipped: bool  # the turnaround offset of pi is applied


class YawController:
    """Stateful eqs. (10)-(13) with the turnaround flip."""

    def __init__(self, params: YawParams, timestep: float) -> None:
        self.params = params
        self.timestep = timestep
        self.reset(0.0)

    def reset(self, current_yaw: float, mode: YawMode = YawMode.ABSOLUTE) -> None:
        """Enter ``mode``: psi_des = psi_c (absolute) or 0 (relative). A non-finite ``current_yaw``
        keeps the previous psi_des (0 at first), so one bad sample cannot poison the integrator."""
        self.mode = mode
        previous = getattr(self, "desired", 0.0)
        if mode is not YawMode.ABSOLUTE:
            self.desired = 0.0
        elif math.isfinite(current_yaw):
            self.desired = float(current_yaw)
        else:
            self.desired = previous if math.isfinite(previous) else 0.0
        self.flipped = False
        self._heading: float | None = None
        self._slow_time = 0.0
        self._last_heading = 0.0

    def step(
        self,
        trajectory: Trajectory,
        index: float,
        direction: int,
        yaw_rate: float,
        mode: YawMode,
        current_yaw: float,
        mav_speed: float,
    ) -> YawOutput:
        p = self.params
        if not math.isfinite(current_yaw):  # no yaw measured: command no rate, keep every state
            return YawOutput(reference=self.desired, desired=self.desired, rate=0.0, flipped=self.flipped)
        if mode is not self.mode:
            self.reset(current_yaw, mode)
        rate_in = yaw_rate if math.isfinite(yaw_rate) else 0.0
        self.desired = integrate_desired(self.desired, rate_in, self.timestep)
        if mode is YawMode.ABSOLUTE:
            ref = self.desired
        else:
            heading = path_heading(trajectory, index, direction, p.heading_horizon / self.timestep)
            if math.isnan(heading):
                heading = self._last_heading
            if mav_speed < p.turnaround_speed:
                self._slow_time += self.timestep
            else:
                self._slow_time = 0.0
            recently_moving = self._slow_time < p.release_after
            if self._heading is not None and abs(float(wrap_angle(heading - self._heading))) > math.pi / 2:
                if recently_moving:
                    self.flipped = not self.flipped
            if not recently_moving:
                self.flipped = False
            self._heading = heading
            self._last_heading = heading
            ref = float(wrap_angle(self.desired + heading + (math.pi if self.flipped else 0.0)))
        rate = yaw_rate_command(ref, current_yaw, p.gain, p.max_rate)
        return YawOutput(reference=ref, desired=self.desired, rate=rate, flipped=self.flipped)
