"""The one boundary between MAVLink's frames and the controller's.

MAVLink: world NED (x north, y east, z down), body FRD (x forward, y right, z down), quaternions
[w, x, y, z] rotating FRD vectors into NED. Controller (:mod:`mpc_teleop.state`): world ENU, body FLU,
Z-Y-X Euler angles.

With T the NED <-> ENU vector map (swap x and y, negate z) and F the FRD <-> FLU map (negate y and z),
both their own inverse, a rotation converts as R_enu_flu = T R_ned_frd F and back with the same
formula, and a world vector as v_enu = T v_ned and back. :func:`convert` does both directions.
"""

from __future__ import annotations

from typing import overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc_teleop.state import euler, matrix_quaternion, quaternion_matrix, rotation

FloatArray = NDArray[np.float64]

#: NED <-> ENU for world vectors (an involution)
T_WORLD = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: FRD <-> FLU for body vectors (an involution)
F_BODY = np.diag([1.0, -1.0, -1.0])


@overload
def convert(vector: ArrayLike, rotation: None = None) -> tuple[FloatArray, None]: ...
@overload
def convert(vector: None = None, *, rotation: ArrayLike) -> tuple[None, FloatArray]: ...
@overload
def convert(vector: ArrayLike, rotation: ArrayLike) -> tuple[FloatArray, FloatArray]: ...
@overload
def convert(
    vector: ArrayLike | None = None, rotation: ArrayLike | None = None
) -> tuple[FloatArray | None, FloatArray | None]: ...


def convert(
    vector: ArrayLike | None = None, rotation: ArrayLike | None = None
) -> tuple[FloatArray | None, FloatArray | None]:
    """Convert a world vector and/or a body-to-world rotation between NED/FRD and ENU/FLU.

    The map is its own inverse: the same call converts MAVLink -> controller and controller ->
    MAVLink.

    Args:
        vector: (3,) or (N, 3) position (m), velocity (m/s) or acceleration (m/s^2) in one world frame.
        rotation: (3, 3) body-to-world rotation matrix in one (world, body) pair.

    Returns:
        (vector, rotation) in the other frames; ``None`` where no input was given.
    """
    v = None if vector is None else np.asarray(vector, dtype=float) @ T_WORLD.T
    r = None if rotation is None else T_WORLD @ np.asarray(rotation, dtype=float) @ F_BODY
    return v, r


def mavlink_attitude(q_ned_frd: ArrayLike) -> tuple[float, float, float]:
    """Controller (roll, pitch, yaw) in ENU/FLU of a MAVLink attitude quaternion, rad."""
    _, r = convert(rotation=quaternion_matrix(q_ned_frd))
    return euler(r)


def controller_quaternion(roll: float, pitch: float, yaw: float) -> FloatArray:
    """MAVLink quaternion [w, x, y, z] (FRD -> NED) of controller angles in ENU/FLU, rad."""
    _, r = convert(rotation=rotation(roll, pitch, yaw))
    return matrix_quaternion(r)


def body_rates_for_yaw_rate(yaw_rate: float, q_ned_frd: ArrayLike) -> FloatArray:
    """Body FRD rates (p, q, r), rad/s, of a turn at ``yaw_rate`` about world z up (rad/s).

    The angular velocity is (0, 0, yaw_rate) in ENU, that is (0, 0, -yaw_rate) in NED; in the body
    it reads R^T (0, 0, -yaw_rate).
    """
    r = quaternion_matrix(q_ned_frd)
    return r.T @ np.array([0.0, 0.0, -float(yaw_rate)])


def yaw_rate_from_body_rate(body_yaw_rate: float, q_ned_frd: ArrayLike) -> float:
    """Inverse of :func:`body_rates_for_yaw_rate` from its third component alone (rad/s)."""
    r33 = float(quaternion_matrix(q_ned_frd)[2, 2])
    return -float(body_yaw_rate) / max(r33, 0.1)
