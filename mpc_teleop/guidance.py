"""Translational guidance: PD + feedforward on the double integrator (eqs. 7-9), the rejection of
external forces, and the conversion of the commanded acceleration into thrust, roll and pitch.

Eq. (9) has no integral action: a steady external force (wind on the drag, a mass or thrust
calibration error) leaves a position offset of force / K_p, about 0.125 m per m/s of wind on the
simulated plant, which eats into d_des at every stop. :class:`DisturbanceObserver` estimates that
force as an acceleration d from the measured velocity and the commanded acceleration (the
double integrator v' = u + d of eq. 8 with d constant), and eq. (9) feeds it forward,
u = a_r + K_d (v_r - v) + K_p (xi_r - xi) - d_hat, so the offset vanishes in steady wind.

With the world frame ENU (z up), eq. (7) reads v' = (T / m) R e3 - g e3, so the control input
u = (T / m) R e3 - g e3 is the acceleration; the autopilot gets T = m |u + g e3| and the roll and
pitch that point the body z axis along u + g e3 at the current yaw.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import NDArray

from .params import GuidanceParams, VehicleParams
from .state import rotation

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
    disturbance: FloatArray | None = None,
) -> FloatArray:
    """Eq. (9): u = a_r + K_d (v_r - v) + K_p (xi_r - xi) - d_hat, saturated per the guidance bounds
    (``disturbance``: the estimated external acceleration d_hat, m/s^2; None: none)."""
    u = (
        ref_acceleration
        + np.asarray(gains.kd) * (ref_velocity - velocity)
        + np.asarray(gains.kp) * (ref_position - position)
    )
    if disturbance is not None:
        u = u - disturbance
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


def is_saturated(u: FloatArray, gains: GuidanceParams) -> bool:
    """Whether ``u`` sits on a bound of :func:`saturate_acceleration` (to the nearest 0.1 %)."""
    h = float(np.hypot(u[0], u[1]))
    return bool(
        h >= 0.999 * gains.max_horizontal_acceleration or abs(u[2]) >= 0.999 * gains.max_vertical_acceleration
    )


class DisturbanceObserver:
    """Estimate of the external acceleration in v' = u - c v + d (a Luenberger observer of [v, d]).

    c is the vehicle's nominal linear drag (``VehicleParams.drag``, known to the controller only
    roughly), d what remains: the wind on that drag, a mass or thrust calibration error. Per step
    of t_s, with e = v_measured - v_hat and u the acceleration commanded ``delay`` steps before (what
    reaches the vehicle now, through the command latency):

        v_hat <- v_hat + t_s (u - c v + d_hat) + t_s 2 lambda e,    d_hat <- d_hat + t_s lambda^2 e,

    both observer poles at -lambda (``GuidanceParams.disturbance_bandwidth``). The start needs no
    faster gain: the estimate is seeded from the hovering attitude (:func:`hover_disturbance`), and
    a faster gain turns velocity noise into a force (0.02 m/s of noise at 10 rad/s: about 0.15
    m/s^2, enough to carry a MAV that starts inside d_safe a few millimetres closer). The estimate
    fed forward in eq. (9) is d_hat - c v: the drag acts at once, the slow part through d_hat.
    Anti-windup: d_hat is bounded (horizontal norm and vertical), and not integrated while the
    command is saturated (the acceleration sent is then not the one eq. (9) asked for) or while
    frozen (the supervisor's stops: a hard stop's transients or an estimate that cannot be trusted
    are not a force).

    Args:
        gains: the guidance parameters (bandwidth and bounds).
        drag: c, the nominal linear drag, 1/s.
        timestep: t_s, s.
    """

    def __init__(self, gains: GuidanceParams, drag: float, timestep: float) -> None:
        self.gains = gains
        self.drag = drag
        self.timestep = timestep
        self.delay = 0
        self.reset()

    @property
    def enabled(self) -> bool:
        return self.gains.disturbance_bandwidth > 0.0

    def reset(self, estimate: FloatArray | None = None) -> None:
        """Start again from ``estimate`` (d_hat, m/s^2; None: zero)."""
        self.estimate = np.zeros(3) if estimate is None else np.array(estimate, dtype=float)  # d_hat, m/s^2
        self._velocity: FloatArray | None = None
        self._commands: deque[tuple[FloatArray, bool]] = deque(maxlen=64)

    def set_latency(self, latency: float) -> None:
        """The command latency to the vehicle, s (the observer pairs each velocity with the command
        that was acting)."""
        self.delay = int(min(max(round(latency / self.timestep), 0), 60))

    def update(self, velocity: FloatArray, frozen: bool) -> FloatArray:
        """Take the measured velocity (m/s, world ENU) of this step; returns the external
        acceleration to feed forward, d_hat - c v, m/s^2 (zero when the observer is off)."""
        v = np.asarray(velocity, dtype=float)
        if not self.enabled or not np.all(np.isfinite(v)):
            return np.zeros(3) if not self.enabled else self.estimate.copy()
        if self._velocity is None:
            self._velocity = v.copy()
            return self.estimate - self.drag * v
        ts = self.timestep
        lam = self.gains.disturbance_bandwidth
        if len(self._commands) > self.delay:
            u, saturated = self._commands[-1 - self.delay]
        else:
            u, saturated = np.zeros(3), False
        e = v - self._velocity
        self._velocity = (
            self._velocity + ts * (u - self.drag * self._velocity + self.estimate) + ts * 2.0 * lam * e
        )
        if not (frozen or saturated):
            d = self.estimate + ts * lam * lam * e
            h = float(np.hypot(d[0], d[1]))
            if h > self.gains.max_disturbance_horizontal:
                d[:2] *= self.gains.max_disturbance_horizontal / h
            vmax = self.gains.max_disturbance_vertical
            d[2] = float(np.clip(d[2], -vmax, vmax))
            self.estimate = d
        return self.estimate - self.drag * v

    def record(self, command: FloatArray, saturated: bool) -> None:
        """The acceleration commanded at this step (after saturation), m/s^2."""
        self._commands.append((np.array(command, dtype=float), saturated))


def hover_disturbance(
    roll: float, pitch: float, yaw: float, velocity: FloatArray, gravity: float, drag: float
) -> FloatArray | None:
    """The external acceleration a MAV hovering still at this attitude is holding against, m/s^2:
    the thrust that keeps it level in height, g / b3_z, leaves g b3_xy / b3_z horizontally, which
    the outside force cancels (d = -g b3_xy / b3_z + c v, vertical part unknown: 0). None when the
    MAV is not nearly still (no equilibrium to read) or the attitude is not finite."""
    v = np.asarray(velocity, dtype=float)
    if not (np.all(np.isfinite(v)) and math.isfinite(roll) and math.isfinite(pitch) and math.isfinite(yaw)):
        return None
    if float(np.linalg.norm(v)) > 0.2:
        return None
    b3 = rotation(roll, pitch, yaw)[:, 2]
    if b3[2] < 0.5:
        return None
    return np.array([-gravity * b3[0] / b3[2] + drag * v[0], -gravity * b3[1] / b3[2] + drag * v[1], 0.0])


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
