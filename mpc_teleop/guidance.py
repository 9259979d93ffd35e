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


Vec3 = tuple[float, float, float]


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
    d = _vec3(disturbance) if disturbance is not None else None
    u = pd_feedforward3(
        _vec3(ref_position),
        _vec3(ref_velocity),
        _vec3(ref_acceleration),
        _vec3(position),
        _vec3(velocity),
        gains,
        d,
    )
    return np.array(u)


def _vec3(x: FloatArray | Vec3) -> Vec3:
    if type(x) is tuple and len(x) == 3:
        a, b, c = x
        if type(a) is float and type(b) is float and type(c) is float:
            return a, b, c  # float() of a float is itself
    a, b, c = (float(v) for v in x)
    return a, b, c


def _hypot(x: float, y: float) -> float:
    """``float(np.hypot(x, y))`` of two floats: the C library's hypot, which both numpy's ufunc and
    Python's complex absolute value call (the same bits), without numpy's per-call overhead."""
    try:
        return abs(complex(x, y))
    except OverflowError:  # numpy's hypot overflows to inf
        return math.inf


def pd_feedforward3(
    ref_position: Vec3,
    ref_velocity: Vec3,
    ref_acceleration: Vec3,
    position: Vec3,
    velocity: Vec3,
    gains: GuidanceParams,
    disturbance: Vec3 | None = None,
) -> Vec3:
    """:func:`pd_feedforward` on plain floats (the control step's form: no array per call)."""
    kp_xy, kp_z, kd_xy, kd_z = gains.kp_xy, gains.kp_z, gains.kd_xy, gains.kd_z
    x = (
        ref_acceleration[0]
        + kd_xy * (ref_velocity[0] - velocity[0])
        + kp_xy * (ref_position[0] - position[0])
    )
    y = (
        ref_acceleration[1]
        + kd_xy * (ref_velocity[1] - velocity[1])
        + kp_xy * (ref_position[1] - position[1])
    )
    z = ref_acceleration[2] + kd_z * (ref_velocity[2] - velocity[2]) + kp_z * (ref_position[2] - position[2])
    if disturbance is not None:
        x, y, z = x - disturbance[0], y - disturbance[1], z - disturbance[2]
    return saturate3(x, y, z, gains)


def saturate_acceleration(u: FloatArray, gains: GuidanceParams) -> FloatArray:
    """Bound the horizontal norm and the vertical component, keeping the horizontal direction."""
    x, y, z = (float(v) for v in u)
    return np.array(saturate3(x, y, z, gains))


def saturate3(x: float, y: float, z: float, gains: GuidanceParams) -> Vec3:
    """:func:`saturate_acceleration` on plain floats."""
    h = math.hypot(x, y)
    bound = gains.max_horizontal_acceleration
    if h > bound:
        scale = bound / h
        x, y = x * scale, y * scale
    vmax = gains.max_vertical_acceleration
    return x, y, min(max(z, -vmax), vmax)


def is_saturated(u: FloatArray | Vec3, gains: GuidanceParams) -> bool:
    """Whether ``u`` sits on a bound of :func:`saturate_acceleration` (to the nearest 0.1 %)."""
    x, y, z = u if type(u) is tuple else (float(v) for v in u)
    h = _hypot(x, y)
    return h >= 0.999 * gains.max_horizontal_acceleration or abs(z) >= 0.999 * gains.max_vertical_acceleration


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

    @property
    def estimate(self) -> FloatArray:
        """d_hat, m/s^2 (a copy)."""
        return np.array(self._estimate)

    def reset(self, estimate: FloatArray | None = None) -> None:
        """Start again from ``estimate`` (d_hat, m/s^2; None: zero)."""
        self._estimate: Vec3 = (0.0, 0.0, 0.0) if estimate is None else _vec3(estimate)  # d_hat, m/s^2
        self._velocity: Vec3 | None = None
        self._commands: deque[tuple[Vec3, bool]] = deque(maxlen=64)

    def set_latency(self, latency: float) -> None:
        """The command latency to the vehicle, s (the observer pairs each velocity with the command
        that was acting)."""
        self.delay = int(min(max(round(latency / self.timestep), 0), 60))

    def update(self, velocity: FloatArray, frozen: bool) -> FloatArray:
        """Take the measured velocity (m/s, world ENU) of this step; returns the external
        acceleration to feed forward, d_hat - c v, m/s^2 (zero when the observer is off)."""
        return np.array(self.update3(_vec3(velocity), frozen))

    def update3(self, velocity: Vec3, frozen: bool) -> Vec3:
        """:meth:`update` on plain floats."""
        vx, vy, vz = velocity
        if not self.enabled or not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(vz)):
            return (0.0, 0.0, 0.0) if not self.enabled else self._estimate
        c = self.drag
        dx, dy, dz = self._estimate
        if self._velocity is None:
            self._velocity = velocity
            return dx - c * vx, dy - c * vy, dz - c * vz
        ts = self.timestep
        lam = self.gains.disturbance_bandwidth
        if len(self._commands) > self.delay:
            (ux, uy, uz), saturated = self._commands[-1 - self.delay]
        else:
            (ux, uy, uz), saturated = (0.0, 0.0, 0.0), False
        hx, hy, hz = self._velocity
        ex, ey, ez = vx - hx, vy - hy, vz - hz
        gain = ts * 2.0 * lam
        self._velocity = (
            hx + ts * (ux - c * hx + dx) + gain * ex,
            hy + ts * (uy - c * hy + dy) + gain * ey,
            hz + ts * (uz - c * hz + dz) + gain * ez,
        )
        if not (frozen or saturated):
            g = ts * lam * lam
            dx, dy, dz = dx + g * ex, dy + g * ey, dz + g * ez
            h = _hypot(dx, dy)
            bound = self.gains.max_disturbance_horizontal
            if h > bound:
                scale = bound / h
                dx, dy = dx * scale, dy * scale
            vmax = self.gains.max_disturbance_vertical
            dz = min(max(dz, -vmax), vmax)
            self._estimate = (dx, dy, dz)
        return dx - c * vx, dy - c * vy, dz - c * vz

    def record(self, command: FloatArray | Vec3, saturated: bool) -> None:
        """The acceleration commanded at this step (after saturation), m/s^2."""
        self._commands.append((_vec3(command), saturated))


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
    u: FloatArray | Vec3, yaw: float, vehicle: VehicleParams, gains: GuidanceParams
) -> tuple[float, float, float]:
    """Thrust (N), roll and pitch (rad, body FLU) that realise acceleration ``u`` (ENU) at ``yaw``.

    The body z axis is aligned with f = u + g e3 (tilt limited to ``max_tilt``), and T = m |f| is
    bounded by ``max_thrust``. Rotating f into the yaw frame, f' = Rz(-yaw) f, gives
    pitch = atan2(f'_x, f'_z) and roll = atan2(-f'_y, sqrt(f'_x^2 + f'_z^2)).
    """
    ux, uy, uz = u if type(u) is tuple else (float(x) for x in u)
    fz = max(uz + vehicle.gravity, 0.1 * vehicle.gravity)  # never a free fall or an inverted attitude
    c, s = math.cos(yaw), math.sin(yaw)
    fx = c * ux + s * uy
    fy = -s * ux + c * uy
    tilt = gains.max_tilt
    pitch = min(max(math.atan2(fx, fz), -tilt), tilt)
    roll = min(max(math.atan2(-fy, math.hypot(fx, fz)), -tilt), tilt)
    thrust = min(vehicle.mass * math.sqrt(ux * ux + uy * uy + fz * fz), vehicle.max_thrust)
    return thrust, roll, pitch
