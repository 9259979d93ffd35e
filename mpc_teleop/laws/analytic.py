"""The paper's speed filter and early-braking law, eqs. (15)-(16) (section III).

Given the MAV speed v_c and the distance d_mav_obs from the MAV to the obstacle found along the
path ahead:

* d_stop = max(v_c^2 / (2 a_stop), d_act - d_des)                          (eq. 15)
* d_mav_obs > d_stop + d_des: v_f unchanged;
* d_des < d_mav_obs <= d_stop + d_des: v_f = s (v_c - v_c^2 t_s / (2 d_stop))  (eq. 16),
  never faster than the operator asks;
* d_mav_obs <= d_des: v_f = 0.

Two readings of the printed law are ours (``AvoidanceParams.literal_eq16 = False``, the default):

* v_c in eqs. (15)-(16) is min(|v_k|, |v_f(k-1)|). Taken literally (|v_k| alone), each step only
  asks for a speed a hair under the one the MAV has *now*; a vehicle that lags its reference (any
  real one) then never accumulates braking and arrives at d_des near full speed.
* d_stop in eq. (16) is the braking distance left, min(d_stop(k), d_mav_obs - d_des). With the fixed
  d_stop of eq. (15) the speed only decays exponentially (v' = -v^2 / (2 d_stop)), still about
  0.6 v_0 when d_des is reached, where the hard stop v_f = 0 takes over. With the distance left, (16)
  is the constant deceleration that comes to rest exactly at d_des.

``literal_eq16 = True`` restores the printed law; the braking benchmark compares both.
"""

from __future__ import annotations

import math

from .base import LawInput, SpeedDecision, SpeedLaw


def stopping_distance(
    mav_speed: float, braking_acceleration: float, activation: float, desired: float
) -> float:
    """Eq. (15): d_stop = max(v_c^2 / (2 a_stop), d_act - d_des), m."""
    return max(mav_speed**2 / (2.0 * braking_acceleration), activation - desired)


def braking_speed(mav_speed: float, stop_distance: float, timestep: float) -> float:
    """Eq. (16) without the sign: v_c - v_c^2 t_s / (2 d_stop), m/s (never negative)."""
    return max(mav_speed - mav_speed**2 * timestep / (2.0 * stop_distance), 0.0)


class AnalyticLaw(SpeedLaw):
    """Eqs. (15)-(16)."""

    name = "analytic"

    def step(self, inp: LawInput) -> SpeedDecision:
        av = self.config.avoidance
        scan = inp.scan
        vc = inp.mav_speed
        d_stop = stopping_distance(vc, av.braking_acceleration, av.activation_distance, av.desired_distance)
        if not scan.found or scan.mav_distance > d_stop + av.desired_distance:
            return SpeedDecision(
                inp.filtered_speed, None, False, d_stop, "free", "no obstacle within reach", self.name
            )
        if scan.mav_distance > av.desired_distance:
            if av.literal_eq16:
                v = braking_speed(vc, d_stop, self.config.timestep)
            else:
                v_now = min(vc, abs(inp.previous_speed))
                left = min(d_stop, scan.mav_distance - av.desired_distance)
                v = braking_speed(v_now, left, self.config.timestep)
            speed = inp.direction * min(abs(inp.filtered_speed), v)
            if math.copysign(1.0, inp.filtered_speed) != inp.direction:
                speed = inp.filtered_speed
            return SpeedDecision(
                speed,
                None,
                True,
                d_stop,
                "braking",
                f"obstacle {scan.mav_distance:.2f} m ahead, braking over {d_stop:.2f} m (eq. 16)",
                self.name,
            )
        return SpeedDecision(
            0.0,
            None,
            True,
            d_stop,
            "hold",
            f"obstacle {scan.mav_distance:.2f} m ahead, within d_des",
            self.name,
        )
