"""Translational guidance: PD + feedforward on the double integrator (eqs. 7-9), and the
conversion of the commanded acceleration into thrust, roll and pitch for the autopilot.

With the world frame ENU (z up), eq. (7) reads v' = (T / m) R e3 - g e3, so the control input
u = (T / m) R e3 - g e3 is the acceleration; the autopilot gets T = m |u + g e3| and the roll and
pitch that point the body z axis along u + g e3 at the current yaw.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .params import GuidanceParams, VehicleParams

FloatArray = NDArray[np.float64]


def double_integrator(timestep: float) -> tuple[FloatArray, FloatArray]:
    """Eq. (8): A = [[I, t_s I], [0, I]], B = [[t_s^2 / 2 I], [t_s I]]."""
    eye = np.eye(3)
    a = np.block([[eye, timestep * eye], [np.zeros((3, 3)), eye]])
    b = np.vstack([0.5 * timestep**2 * eye, timestep * eye])
    return a, b


def pd_feedforward(
    ref_position: FloatArray,
    ref_velocity: FloatArray,
    ref_acceleration: FloatArray,
    position: FloatArray,
    velocity: FloatArray,
    gains: GuidanceParams,
) -> FloatArray:
    """Eq. (9): u = a_r + K_d (v_r - v) + K_p (xi_r - xi), saturated per the guidance bounds."""
    u = (
        ref_acceleration
        + np.asarray(gains.kd) * (ref_velocity - velocity)
        + np.asarray(gains.kp) * (ref_position - position)
    )
    return saturate_acceleration(u, gains)


def saturate_acceleration(u: FloatArray, gains: GuidanceParams) -> FloatArray:
    """Bound the horizontal norm and the vertical component, keeping the horizontal direction."""
    out = np.array(u, dtype=float)
    x, y, z = out.tolist()
    h = math.hypot(x, y)
    if h > gains.max_horizontal_acceleration:
        out[:2] *= gains.max_horizontal_acceleration / h
    out[2] = min(max(z, -gains.max_vertical_acceleration), gains.max_vertical_acceleration)
    return out


def acceleration_to_attitude(
    u: FloatArray, yaw: float, vehicle: VehicleParams, gains: GuidanceParams
) -> tuple[float, float, float]:
    """Thrust (N), roll and pitch (rad, body FLU) that realise acceleration ``u`` (ENU) at ``yaw``.

    The body z axis is aligned with f = u + g e3 (tilt limited to ``max_tilt``), and T = m |f| is
    bounded by ``max_thrust``. Rotating f into the yaw frame, f' = Rz(-yaw) f, gives
    pitch = atan2(f'_x, f'_z) and roll = atan2(-f'_y, sqrt(f'_x^2 + f'_z^2)).
    """
    ux, uy, uz = (float(x) for x in u)
    fz = max(uz + vehicle.gravity, 0.1 * vehicle.gravity)  # never a free fall or an inverted attitude
    c, s = math.cos(yaw), math.sin(yaw)
    fx = c * ux + s * uy
    fy = -s * ux + c * uy
    tilt = gains.max_tilt
    pitch = min(max(math.atan2(fx, fz), -tilt), tilt)
    roll = min(max(math.atan2(-fy, math.hypot(fx, fz)), -tilt), tilt)
    thrust = min(vehicle.mass * math.sqrt(ux * ux + uy * uy + fz * fz), vehicle.max_thrust)
    return thrust, roll, pitch
