"""The on-board estimate sent to the autopilot as external vision.

ODOMETRY (#331) in the form both autopilots take:

- ``frame_id`` = MAV_FRAME_LOCAL_FRD (20): the pose in a world-fixed frame whose heading is the
  mission's, not north (PX4 maps it to its visual odometry, ``POSE_FRAME_FRD``; ArduPilot takes only
  this frame);
- ``child_frame_id`` = MAV_FRAME_BODY_FRD (12): the velocity in the body frame (ArduPilot takes only
  this; PX4 takes it as ``VELOCITY_FRAME_BODY_FRD``);
- ``q``: body FRD -> local frame; angular rates NaN (unknown: ArduPilot then reads a pose);
- ``pose_covariance``: the position variances on the diagonal (indices 0, 6, 11), the orientation
  unknown (index 15 NaN: the autopilot uses its own noise parameters); ``velocity_covariance`` the
  same for the velocity;
- ``estimator_type`` = MAV_ESTIMATOR_TYPE_VIO (3); ``reset_counter`` counts jumps of the estimate.

VISION_POSITION_ESTIMATE (#102) is the simpler fallback (position and Euler angles, no velocity,
with the position covariance in its upper-triangle ``covariance``).

Frames are converted by :mod:`hardware.mavlink.frames` only: the mission's ENU/FLU becomes the
local FRD (as NED with the mission's heading) and body FRD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc_teleop.state import VehicleState, quaternion_matrix

from .frames import controller_quaternion, convert

FloatArray = NDArray[np.float64]

MAV_FRAME_LOCAL_FRD = 20
MAV_FRAME_BODY_FRD = 12
MAV_ESTIMATOR_TYPE_VIO = 3
_DIAG = (0, 6, 11)  # x, y, z variances in a 21-element upper triangle of a 6x6 matrix
_ORIENTATION = 15


@dataclass(frozen=True)
class VisionOdometry:
    """The fields of one ODOMETRY message (see the module docstring)."""

    time_usec: int
    position: tuple[float, float, float]  # local FRD, m
    q: tuple[float, float, float, float]  # [w, x, y, z], body FRD -> local FRD
    velocity: tuple[float, float, float]  # body FRD, m/s
    pose_covariance: tuple[float, ...]  # 21
    velocity_covariance: tuple[float, ...]  # 21
    reset_counter: int = 0


def _upper_triangle(variances: ArrayLike | None, unknown_orientation: bool = True) -> tuple[float, ...]:
    out = [0.0] * 21
    if variances is None:
        out[0] = math.nan
        return tuple(out)
    v = np.asarray(variances, dtype=float).ravel()
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v < 0):
        out[0] = math.nan
        return tuple(out)
    for k, x in zip(_DIAG, v, strict=True):
        out[k] = float(x)
    if unknown_orientation:
        out[_ORIENTATION] = math.nan
    return tuple(out)


def odometry(
    state: VehicleState,
    position_variance: ArrayLike | None = None,
    velocity_variance: ArrayLike | None = None,
    reset_counter: int = 0,
) -> VisionOdometry:
    """ODOMETRY of an estimate (world ENU, body FLU). Variances per axis (m^2, m^2/s^2) in the
    world frame; by default the position's is a third of the state's covariance trace on each axis
    (nan first element when the trace is 0, which means unknown)."""
    if position_variance is None and state.covariance_trace > 0:
        position_variance = np.full(3, state.covariance_trace / 3.0)
    if position_variance is not None:  # ENU -> FRD-as-NED swaps x and y
        pv = np.asarray(position_variance, dtype=float).ravel()
        position_variance = pv[[1, 0, 2]] if pv.shape == (3,) else pv
    pos, _ = convert(vector=state.position)
    vel_ned, _ = convert(vector=state.velocity)
    q = controller_quaternion(state.roll, state.pitch, state.yaw)
    vel_body = quaternion_matrix(q).T @ vel_ned
    if velocity_variance is not None:
        vv = np.asarray(velocity_variance, dtype=float).ravel()
        velocity_variance = np.full(3, float(np.max(vv))) if vv.shape == (3,) else vv  # bound in any frame
    return VisionOdometry(
        int(round(state.time * 1e6)),
        (float(pos[0]), float(pos[1]), float(pos[2])),
        (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
        (float(vel_body[0]), float(vel_body[1]), float(vel_body[2])),
        _upper_triangle(position_variance),
        _upper_triangle(velocity_variance),
        reset_counter,
    )


def encode_odometry(mav: object, o: VisionOdometry) -> object:
    """The pymavlink message of ``o``."""
    nan = math.nan
    return mav.odometry_encode(  # type: ignore[attr-defined]
        o.time_usec, MAV_FRAME_LOCAL_FRD, MAV_FRAME_BODY_FRD, *o.position, list(o.q), *o.velocity,
        nan, nan, nan, list(o.pose_covariance), list(o.velocity_covariance), o.reset_counter,
        MAV_ESTIMATOR_TYPE_VIO,
    )  # fmt: skip


def decode_odometry_velocity(msg: object) -> FloatArray:
    """The world ENU velocity of an ODOMETRY sent by :func:`encode_odometry` (body FRD twist)."""
    q = [float(x) for x in msg.q]  # type: ignore[attr-defined]
    fields = (msg.vx, msg.vy, msg.vz)  # type: ignore[attr-defined]
    v_body = np.array([float(x) for x in fields])
    v_ned = quaternion_matrix(q) @ v_body
    out, _ = convert(vector=v_ned)
    return out
