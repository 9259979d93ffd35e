"""The paper's speed filter and early-braking law, eqs. (15)-(16) (section III).

Given the MAV speed v_c and the distance d_mav_obs from the MAV to the obstacle found along the
path ahead, the printed law is:

* d_stop = max(v_c^2 / (2 a_stop), d_act - d_des)                          (eq. 15)
* d_mav_obs > d_stop + d_des: v_f unchanged;
* d_des < d_mav_obs <= d_stop + d_des: v_f = s (v_c - v_c^2 t_s / (2 d_stop))  (eq. 16);
* d_mav_obs <= d_des: v_f = 0.

Eq. (16) is one step of a constant deceleration a = v_c^2 / (2 d_stop) from the speed the MAV has
now. Taken literally (``AvoidanceParams.literal_eq16 = True``) it misbehaves on a real vehicle:

* each step asks for a speed a hair under the MAV's *current* speed, so a vehicle that lags its
  reference never accumulates braking and reaches d_des near full speed, where the hard stop
  v_f = 0 takes over (late, hard braking above a_stop);
* with the fixed d_stop the speed only decays exponentially, v' = -v^2 / (2 d_stop);
* from rest inside the zone (v_c = 0) it allows no speed at all: the MAV is stuck short of d_des.

By default (``literal_eq16 = False``) the law is the closed form of the same braking: the speed
envelope of Fig. 2, the largest speed from which a constant deceleration a_env still comes to rest
at d_des,

    v_f = s min(|v_f|, sqrt(2 a_env (d_mav_obs - d_des))),  a_env = min(a_stop, v_max^2 / (2 (d_act - d_des))),

which is eq. (16) integrated (dv/dt = -v^2 / (2 (d_mav_obs - d_des)) along it). Entering at v_max the
envelope starts exactly at d_act (the early-braking profile v1 of Fig. 2); when a_stop binds it
starts at d_stop + d_des with v_max^2 / (2 a_stop) = d_stop (profile v2). It depends on the distance
only, so it neither stalls where the trajectory itself is slow (corners, ramps) nor traps a MAV at
rest, and it never exceeds a_stop. The braking benchmark compares both.
"""

from __future__ import annotations

import dataclasses
import math

from ..params import ControllerConfig
from .base import LawInput, Reason, SpeedDecision, SpeedLaw, Status


def stopping_distance(
    mav_speed: float, braking_acceleration: float, activation: float, desired: float, delay: float = 0.0
) -> float:
    """Eq. (15) with the reaction delay tau: d_stop = max(v_c tau + v_c^2 / (2 a_stop), d_act - d_des), m.

    The MAV covers v_c tau before a braking decided now acts (the map's age, the estimate's delay,
    the command latency); tau = 0 is the printed eq. (15).
    """
    return max(mav_speed * delay + mav_speed**2 / (2.0 * braking_acceleration), activation - desired)


def braking_speed(mav_speed: float, stop_distance: float, timestep: float) -> float:
    """Eq. (16) without the sign: v_c - v_c^2 t_s / (2 d_stop), m/s (never negative)."""
    return max(mav_speed - mav_speed**2 * timestep / (2.0 * stop_distance), 0.0)


def envelope_deceleration(
    max_speed: float, braking_acceleration: float, activation: float, desired: float
) -> float:
    """a_env = min(a_stop, v_max^2 / (2 (d_act - d_des))), m/s^2."""
    return min(braking_acceleration, max_speed**2 / (2.0 * (activation - desired)))


def envelope_speed(distance_left: float, deceleration: float, delay: float = 0.0) -> float:
    """The fastest speed that still stops at d_des, m/s: v tau + v^2 / (2 a_env) = d_mav_obs - d_des,
    v = sqrt((a_env tau)^2 + 2 a_env (d_mav_obs - d_des)) - a_env tau (tau = 0: sqrt(2 a_env d))."""
    at = deceleration * delay
    return math.sqrt(at * at + 2.0 * deceleration * max(distance_left, 0.0)) - at


def bound_unseen(decision: SpeedDecision, inp: LawInput, config: ControllerConfig) -> SpeedDecision:
    """Unknown space fails closed: the speed is bounded so that the MAV can stop, at a_stop and after
    the reaction delay, d_des before the first point of the path ahead the map has not observed
    (``PathScan.unseen_distance``), as if an obstacle stood there. Off with
    ``AvoidanceParams.unseen_counts_as_free``."""
    av = config.avoidance
    unseen = inp.scan.unseen_distance
    if av.unseen_counts_as_free or not math.isfinite(unseen):
        return decision
    cap = envelope_speed(unseen - av.desired_distance, av.braking_acceleration, inp.reaction_delay)
    if abs(decision.speed) <= cap:
        return decision
    at_rest = cap < config.speed.stabilize_below
    return dataclasses.replace(
        decision,
        speed=math.copysign(cap, decision.speed),
        acceleration=None,
        avoidance_active=True,
        status=Status.HOLD if at_rest else Status.BRAKING,
        reason=Reason.PATH_NOT_SEEN,
        detail=f"path ahead not seen beyond {unseen:.2f} m: speed limited to {cap:.2f} m/s",
    )


class AnalyticLaw(SpeedLaw):
    """Eqs. (15)-(16): the closed-form envelope by default, the printed step with ``literal_eq16``."""

    name = "analytic"

    def step(self, inp: LawInput) -> SpeedDecision:
        return bound_unseen(self._obstacle(inp), inp, self.config)

    def _obstacle(self, inp: LawInput) -> SpeedDecision:
        av = self.config.avoidance
        scan = inp.scan
        vc = inp.mav_speed
        tau = inp.reaction_delay
        d_stop = stopping_distance(
            vc, av.braking_acceleration, av.activation_distance, av.desired_distance, tau
        )
        if not scan.found or scan.mav_distance > d_stop + av.desired_distance:
            return SpeedDecision(
                inp.filtered_speed,
                None,
                False,
                d_stop,
                Status.FREE,
                Reason.NO_OBSTACLE,
                "no obstacle within reach",
                self.name,
            )
        if scan.mav_distance <= av.desired_distance:
            return SpeedDecision(
                0.0,
                None,
                True,
                d_stop,
                Status.HOLD,
                Reason.WITHIN_DESIRED,
                f"obstacle {scan.mav_distance:.2f} m ahead, within d_des",
                self.name,
            )
        if av.literal_eq16:
            cap = braking_speed(vc, d_stop, self.config.timestep)
        else:
            a_env = envelope_deceleration(
                self.config.speed.max_speed,
                av.braking_acceleration,
                av.activation_distance,
                av.desired_distance,
            )
            cap = envelope_speed(scan.mav_distance - av.desired_distance, a_env, tau)
        limited = abs(inp.filtered_speed) > cap
        speed = math.copysign(min(abs(inp.filtered_speed), cap), inp.filtered_speed)
        if limited and cap < self.config.speed.stabilize_below:
            # the envelope has closed (a few mm short of d_des): held there, as under d_des
            return SpeedDecision(
                speed,
                None,
                True,
                d_stop,
                Status.HOLD,
                Reason.WITHIN_DESIRED,
                f"obstacle {scan.mav_distance:.2f} m ahead, at d_des",
                self.name,
            )
        return SpeedDecision(
            speed,
            None,
            limited,
            d_stop,
            Status.BRAKING if limited else Status.FREE,
            Reason.BRAKING_ENVELOPE if limited else Reason.SLOWER_THAN_ENVELOPE,
            f"obstacle {scan.mav_distance:.2f} m ahead, speed limited to {cap:.2f} m/s (eq. 16)"
            if limited
            else f"obstacle {scan.mav_distance:.2f} m ahead, operator slower than the braking envelope",
            self.name,
        )
