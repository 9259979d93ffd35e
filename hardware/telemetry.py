"""The telemetry of a mission step as a message: the ground station's topics and the content of
their messages, also written to the mission log's ``/telemetry`` (:mod:`hardware.logs`).

Topics (rosbridge names and types):

- ``/mpc_teleop/telemetry`` (``mpc_teleop/Telemetry``), published at ``telemetry_rate_hz``; the
  fields of :func:`telemetry_message` (SI units, world ENU; ``null`` for "none" or infinite);
- ``/mpc_teleop/mission`` (``mpc_teleop/Mission``), latched: trajectory, thresholds, limits and the
  world's footprints for the top view (:func:`mission_message`); also the service
  ``/mpc_teleop/get_mission``;
- ``/mpc_teleop/operator_input`` (``mpc_teleop/OperatorInput``), published by the page (token
  required): ``{speed (m/s), yaw_rate (rad/s), yaw_mode ("absolute"|"relative")}``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mpc_teleop.controller import Diagnostics
from mpc_teleop.params import ControllerConfig
from mpc_teleop.state import AttitudeCommand, VehicleState
from mpc_teleop.trajectory import Trajectory

TELEMETRY_TOPIC = "/mpc_teleop/telemetry"
TELEMETRY_TYPE = "mpc_teleop/Telemetry"
MISSION_TOPIC = "/mpc_teleop/mission"
MISSION_TYPE = "mpc_teleop/Mission"
OPERATOR_TOPIC = "/mpc_teleop/operator_input"
OPERATOR_TYPE = "mpc_teleop/OperatorInput"
MISSION_SERVICE = "/mpc_teleop/get_mission"
TRACK_SERVICE = "/mpc_teleop/get_track"
STATUS_SERVICE = "/mpc_teleop/get_status"

#: The fields of every telemetry message, in order, with their unit (docs/ground-station.md).
TELEMETRY_FIELDS: dict[str, str] = {
    "seq": "message counter",
    "t": "mission time, s",
    "position": "MAV position [x, y, z], world ENU, m",
    "velocity": "MAV velocity [vx, vy, vz], world ENU, m/s",
    "speed_real": "MAV speed along the path, signed (+: towards the end), m/s",
    "speed_operator": "operator's speed v_des, m/s",
    "speed_smoothed": "v_f after the first-order filter of eq. (2), before the collision filter, m/s",
    "speed_filtered": "v_f flown, after the collision filter (eqs. 15-16 or MPC) and supervisor, m/s",
    "progress": "index / n, 0..1",
    "index": "fractional reference index i",
    "arc_length": "path length from the start to the reference, m",
    "length": "path length of the whole trajectory, m",
    "direction": "s = sign(mu), +1 or -1",
    "yaw": "MAV yaw psi_c, rad (ENU, counter-clockwise from east)",
    "yaw_reference": "psi_r, eqs. (10)-(11), rad",
    "yaw_desired": "psi_des, eq. (10), rad",
    "yaw_mode": "'absolute' or 'relative'",
    "yaw_flipped": "the reference was turned by pi to avoid a quick rotation",
    "clearance": "distance from the MAV to the closest obstacle in the map, m",
    "obstacle_distance": "d_mav_obs to the obstacle ahead on the path (null: none), m",
    "stopping_distance": "d_stop of eq. (15) at the current speed, m (always given, braking or not)",
    "obstacle_ahead": "eq. (14) holds somewhere ahead",
    "obstacle_point": "xi_obs, first path point in collision [x, y, z], m (null: none)",
    "last_feasible": "last path point before xi_obs in the current direction [x, y, z], m",
    "reference_position": "xi_r, eq. (4), m",
    "avoidance_active": "the collision filter is limiting the speed",
    "emergency": "closer than d_safe: emergency stabilisation",
    "status": "mpc_teleop.laws.base.Status: free, braking, hold, emergency, late_obstacle_stop, "
    "stale_map_stop, estimate_lost_stop or law_failed_stop",
    "reason": "why, for a human, with the numbers (never empty)",
    "reason_code": "mpc_teleop.laws.base.Reason: why, as data",
    "law": "the law that decided the step (analytic, mpc, supervisor)",
    "fallback": "the configured law failed this step and the fallback decided",
    "fallbacks": "steps decided by the fallback since the start",
    "map_age": "age of the distance field, s",
    "healthy": "the state estimate is valid",
    "input_clamped": "the operator's input was out of bounds",
    "input_rejected": "the operator's input was not finite",
    "step_time": "time spent in the controller step, s",
    "operator_link": "age of the last operator input from the page, s (null: scripted operator)",
    "late_steps": "control periods begun more than 2 ms after their wall-clock deadline (null: not paced)",
}


def _f(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _v(a: Any) -> list[float | None] | None:
    arr = np.asarray(a, dtype=float).ravel()
    if not np.all(np.isfinite(arr)):
        return None
    return [float(v) for v in arr]


def telemetry_message(
    t: float,
    state: VehicleState,
    d: Diagnostics,
    command: AttitudeCommand,
    trajectory: Trajectory,
    *,
    seq: int = 0,
    fallbacks: int = 0,
    operator_link: float | None = None,
    late_steps: int | None = None,
) -> dict[str, Any]:
    """One telemetry message (fields in :data:`TELEMETRY_FIELDS`). Costs a few tens of µs: call it
    at the telemetry rate, not at 100 Hz."""
    _, ref_vel, _ = trajectory.sample(d.index)
    n = float(np.linalg.norm(ref_vel))
    if n < 1e-9:  # at the ends the reference velocity vanishes: use the chord
        a = trajectory.sample(max(d.index - 5.0, 0.0))[0]
        b = trajectory.sample(min(d.index + 5.0, float(trajectory.n)))[0]
        ref_vel, n = b - a, float(np.linalg.norm(b - a))
    tangent = ref_vel / n if n > 1e-9 else np.zeros(3)
    velocity = np.asarray(state.velocity, dtype=float)
    s = 1 if d.direction >= 0 else -1
    if d.obstacle_ahead and math.isfinite(d.obstacle_index):
        obstacle = _v(trajectory.sample(d.obstacle_index)[0])
        feasible = float(np.clip(d.obstacle_index - s, 0.0, trajectory.n))
    else:
        obstacle = None
        feasible = float(trajectory.n) if s > 0 else 0.0
    return {
        "seq": seq,
        "t": float(t),
        "position": _v(state.position),
        "velocity": _v(velocity),
        "speed_real": float(velocity @ tangent),
        "speed_operator": _f(d.operator_speed),
        "speed_smoothed": _f(d.filtered_speed),
        "speed_filtered": _f(d.speed),
        "progress": _f(d.progress),
        "index": _f(d.index),
        "arc_length": _f(d.arc_length),
        "length": float(trajectory.length),
        "direction": s,
        "yaw": _f(state.yaw),
        "yaw_reference": _f(d.yaw_reference),
        "yaw_desired": _f(d.yaw_desired),
        "yaw_mode": str(d.yaw_mode),
        "yaw_flipped": bool(d.yaw_flipped),
        "clearance": _f(d.clearance),
        "obstacle_distance": _f(d.mav_distance) if d.obstacle_ahead else None,
        "stopping_distance": _f(d.stopping_distance),
        "obstacle_ahead": bool(d.obstacle_ahead),
        "obstacle_point": obstacle,
        "last_feasible": _v(trajectory.sample(feasible)[0]),
        "reference_position": _v(d.reference_position),
        "avoidance_active": bool(d.avoidance_active),
        "emergency": bool(d.emergency),
        "status": str(d.status),
        "reason": str(d.detail),
        "reason_code": str(d.reason),
        "law": str(d.law),
        "fallback": bool(d.fallback),
        "fallbacks": int(fallbacks),
        "map_age": _f(d.map_age),
        "healthy": bool(state.healthy),
        "input_clamped": bool(d.input_clamped),
        "input_rejected": bool(d.input_rejected),
        "step_time": _f(d.step_time),
        "operator_link": None if operator_link is None else _f(operator_link),
        "late_steps": None if late_steps is None else int(late_steps),
    }


def footprints(world: Any) -> list[dict[str, Any]]:
    """Top-view outlines of a simulator world's obstacles (boxes and cylinders); floor and ceiling
    slabs (covering the whole hall) are left out."""
    if world is None:
        return []
    out: list[dict[str, Any]] = []
    for ob in getattr(world, "obstacles", ()):
        name = str(getattr(ob, "name", ""))
        if name in ("floor", "ceiling"):
            continue
        if hasattr(ob, "radius"):
            out.append(
                {
                    "kind": "cylinder",
                    "name": name,
                    "center": [float(ob.x), float(ob.y)],
                    "radius": float(ob.radius),
                    "z": [float(ob.z0), float(ob.z1)],
                }
            )
        elif hasattr(ob, "lo") and hasattr(ob, "hi"):
            lo, hi = np.asarray(ob.lo, dtype=float), np.asarray(ob.hi, dtype=float)
            out.append(
                {
                    "kind": "box",
                    "name": name,
                    "min": [float(lo[0]), float(lo[1])],
                    "max": [float(hi[0]), float(hi[1])],
                    "z": [float(lo[2]), float(hi[2])],
                }
            )
    return out


def mission_message(
    name: str,
    trajectory: Trajectory,
    config: ControllerConfig,
    *,
    world: Any = None,
    interactive: bool = False,
    max_points: int = 800,
) -> dict[str, Any]:
    """The mission description the page draws once: the reference path (decimated to at most
    ``max_points``), thresholds (m), limits and obstacles' footprints."""
    pos = trajectory.position
    step = max(1, int(math.ceil(len(pos) / max_points)))
    pts = pos[::step]
    if len(pos) and not np.array_equal(pts[-1], pos[-1]):
        pts = np.vstack([pts, pos[-1]])
    av, sp = config.avoidance, config.speed
    return {
        "name": name,
        "law": config.law,
        "path": [[round(float(x), 3) for x in p] for p in pts],
        "length": float(trajectory.length),
        "n": int(trajectory.n),
        "reference_speed": float(sp.reference_speed),
        "max_speed": float(sp.max_speed),
        "max_yaw_rate": float(sp.max_yaw_rate),
        "d_act": float(av.activation_distance),
        "d_des": float(av.desired_distance),
        "d_safe": float(av.safety_distance),
        "obstacles": footprints(world),
        "interactive": bool(interactive),
    }
