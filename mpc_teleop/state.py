"""What the controller reads of the vehicle and what it sends back.

Frames: world ENU (x east, y north, z up), body FLU (x forward, y left, z up). Angles are Z-Y-X
Euler (yaw, pitch, roll), so R = Rz(yaw) Ry(pitch) Rx(roll). Positive pitch tilts the nose down
(thrust toward +x body); positive roll tilts the left side up (thrust toward -y body).
Quaternions are [w, x, y, z]. The functions below fix the order of the angles and of the
quaternion's components once for the project: the matrix and the quaternion of a set of Euler
angles are written out (a few trigonometric products; they run several times per control step, and
:class:`scipy.spatial.transform.Rotation` costs about 15 times as much per call), the conversions
back go through :class:`~scipy.spatial.transform.Rotation` (its intrinsic ``"ZYX"`` sequence is this
Z-Y-X convention). Conversion to NED/FRD happens only in ``hardware``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from .records import fast_frozen

FloatArray = NDArray[np.float64]


@fast_frozen
@dataclass(frozen=True)
class VehicleState:
    """State estimate, section II-A.

    Attributes:
        time: s.
        position: xi_k, world ENU, m.
        velocity: v_k, world ENU, m/s.
        yaw: psi_c(k), rad.
        roll: rad, body FLU.
        pitch: rad, body FLU.
        healthy: False when the estimator has lost track (the controller then stops the MAV).
        covariance_trace: trace of the position covariance, m^2 (0 when unknown).
    """

    time: float
    position: FloatArray
    velocity: FloatArray
    yaw: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    healthy: bool = True
    covariance_trace: float = 0.0


@fast_frozen
@dataclass(frozen=True)
class AttitudeCommand:
    """What the autopilot receives (section II-C): thrust, roll and pitch angles, yaw rate.

    Attributes:
        thrust: T, collective thrust, N.
        roll: phi, rad (body FLU).
        pitch: theta, rad (body FLU, positive nose down).
        yaw_rate: u_psi, rad/s (about world z, positive counter-clockwise from above).
        acceleration: the commanded acceleration u_k of eq. (9), world ENU, m/s^2 (for logs).
    """

    thrust: float
    roll: float
    pitch: float
    yaw_rate: float
    acceleration: FloatArray = field(default_factory=lambda: np.zeros(3))


def rotation(roll: float, pitch: float, yaw: float) -> FloatArray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), body FLU to world ENU (angles in rad)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def quaternion(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Unit quaternion [w, x, y, z] (w >= 0) of R = Rz(yaw) Ry(pitch) Rx(roll), rad: the product
    qz(yaw) qy(pitch) qx(roll) of the three half-angle quaternions."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    q = np.array(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ]
    )
    q /= math.sqrt(float(q @ q))
    nonzero = q[np.abs(q) > 0.0]
    if nonzero.size and nonzero[0] < 0:  # the canonical sign: w >= 0 (the first non-zero component)
        q = -q
    return q


def quaternion_matrix(q: ArrayLike) -> FloatArray:
    """Rotation matrix of a quaternion [w, x, y, z] (normalised first)."""
    return Rotation.from_quat(np.asarray(q, dtype=float), scalar_first=True).as_matrix()


def matrix_quaternion(r: ArrayLike) -> FloatArray:
    """Unit quaternion [w, x, y, z] (w >= 0) of a rotation matrix."""
    return Rotation.from_matrix(np.asarray(r, dtype=float)).as_quat(canonical=True, scalar_first=True)


def euler(r: ArrayLike) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll), rad (pitch in [-pi/2, pi/2])."""
    yaw, pitch, roll = Rotation.from_matrix(np.asarray(r, dtype=float)).as_euler("ZYX")
    return float(roll), float(pitch), float(yaw)


def wrap_angle(angle: float | FloatArray) -> float | FloatArray:
    """Wrap to [-pi, pi)."""
    return (
        (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi
        if isinstance(angle, np.ndarray)
        else ((float(angle) + np.pi) % (2 * np.pi) - np.pi)
    )
