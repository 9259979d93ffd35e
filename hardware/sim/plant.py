"""Quadrotor plant of the simulator. Deliberately not the controller's own model.

Translational dynamics of eq. (7) in ENU, v' = (T / m) R e3 - g e3 - c (v - w), driven by the thrust
and the attitude an inner loop actually reached: roll and pitch follow their commands through a
second-order lag (natural frequency, damping), the yaw rate and the thrust through first-order lags.
Linear drag against the air (wind w: a mean plus Ornstein-Uhlenbeck gusts). Integrated with
semi-implicit Euler at ``substeps`` per control step. Everything random draws from a seeded
generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mpc_teleop.state import AttitudeCommand, VehicleState, wrap_angle

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PlantParams:
    """The simulated vehicle (defaults: an AscTec Pelican-like quadrotor)."""

    mass: float = 1.68  # true mass, kg (the controller assumes 1.65)
    gravity: float = 9.81  # m/s^2
    drag: float = 0.25  # linear drag coefficient c, 1/s
    attitude_frequency: float = 12.0  # natural frequency of the roll/pitch loop, rad/s
    attitude_damping: float = 0.8  # damping ratio of the roll/pitch loop
    yaw_rate_lag: float = 0.08  # time constant of the yaw-rate loop, s
    thrust_lag: float = 0.03  # time constant of the rotors, s
    max_tilt: float = 0.6  # what the autopilot accepts, rad
    thrust_gain: float = 1.0  # thrust produced per thrust commanded (a calibration error: 0.9 .. 1.1)
    wind_mean: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s
    gust_std: float = 0.0  # standard deviation of the gusts, m/s
    gust_time: float = 2.0  # correlation time of the gusts, s
    position_noise: float = 0.0  # std of the position estimate error, m
    velocity_noise: float = 0.0  # std of the velocity estimate error, m/s
    yaw_noise: float = 0.0  # std of the yaw estimate error, rad
    substeps: int = 4


class QuadrotorPlant:
    """The simulated MAV."""

    def __init__(self, params: PlantParams, position: FloatArray, yaw: float = 0.0, seed: int = 0) -> None:
        self.p = params
        self.rng = np.random.default_rng(seed)
        self.time = 0.0
        self.position = np.asarray(position, dtype=float).copy()
        self.velocity = np.zeros(3)
        self.acceleration = np.zeros(3)
        self.roll = 0.0
        self.pitch = 0.0
        self.roll_rate = 0.0
        self.pitch_rate = 0.0
        self.yaw = float(yaw)
        self.yaw_rate = 0.0
        self.thrust = params.mass * params.gravity
        self.gust = np.zeros(3)
        self._trim()

    def _trim(self) -> None:
        """Start hovering in the mean wind, as a MAV that took off and waits at the trajectory's
        start: tilted so that the thrust holds it still against the drag (c w), at its yaw."""
        p = self.p
        f = p.drag * np.asarray(p.wind_mean, dtype=float)  # drag on a still MAV, per kg
        need = np.array([-f[0], -f[1], p.gravity - f[2]]) * p.mass / p.thrust_gain  # thrust vector / gain
        if not np.any(f) or need[2] <= 0.0:
            return
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        bx, by = c * need[0] + s * need[1], -s * need[0] + c * need[1]
        self.pitch = float(np.clip(np.arctan2(bx, need[2]), -p.max_tilt, p.max_tilt))
        self.roll = float(np.clip(np.arctan2(-by, np.hypot(bx, need[2])), -p.max_tilt, p.max_tilt))
        self.thrust = p.thrust_gain * float(np.linalg.norm(need))

    def wind(self) -> FloatArray:
        return np.asarray(self.p.wind_mean) + self.gust

    def step(self, command: AttitudeCommand, dt: float) -> None:
        """Advance by ``dt`` seconds holding ``command``.

        The integration runs on Python floats (a control step is ``substeps`` small updates of a
        dozen numbers, where numpy's per-call cost would dominate); the thrust axis is the third
        column of :func:`~mpc_teleop.state.rotation`, written out."""
        p = self.p
        h = dt / p.substeps
        roll_c = min(max(float(command.roll), -p.max_tilt), p.max_tilt)
        pitch_c = min(max(float(command.pitch), -p.max_tilt), p.max_tilt)
        thrust_c = (
            p.thrust_gain * float(max(command.thrust, 0.0)) if math.isfinite(command.thrust) else self.thrust
        )
        yaw_rate_c = float(command.yaw_rate) if math.isfinite(command.yaw_rate) else 0.0
        wn, z = p.attitude_frequency, p.attitude_damping
        mass, gravity, drag = p.mass, p.gravity, p.drag
        wmx, wmy, wmz = (float(w) for w in p.wind_mean)
        gx, gy, gz = (float(g) for g in self.gust)
        px, py, pz = (float(c) for c in self.position)
        vx, vy, vz = (float(c) for c in self.velocity)
        roll, pitch, yaw = self.roll, self.pitch, self.yaw
        roll_rate, pitch_rate, yaw_rate, thrust = self.roll_rate, self.pitch_rate, self.yaw_rate, self.thrust
        ax = ay = az = 0.0
        two_pi = 2 * math.pi
        for _ in range(p.substeps):
            if p.gust_std > 0:
                # Ornstein-Uhlenbeck: stationary std gust_std, correlation time gust_time
                a = h / p.gust_time
                self.gust += -a * self.gust + p.gust_std * np.sqrt(2 * a) * self.rng.standard_normal(3)
                gx, gy, gz = (float(g) for g in self.gust)
            roll_rate += h * (wn * wn * (roll_c - roll) - 2 * z * wn * roll_rate)
            pitch_rate += h * (wn * wn * (pitch_c - pitch) - 2 * z * wn * pitch_rate)
            roll += h * roll_rate
            pitch += h * pitch_rate
            yaw_rate += h / p.yaw_rate_lag * (yaw_rate_c - yaw_rate)
            yaw = (yaw + h * yaw_rate + math.pi) % two_pi - math.pi  # wrap_angle
            thrust += h / p.thrust_lag * (thrust_c - thrust)
            cr, sr = math.cos(roll), math.sin(roll)
            cp, sp = math.cos(pitch), math.sin(pitch)
            cy, sy = math.cos(yaw), math.sin(yaw)
            f = thrust / mass  # along the body's z axis, R e3
            ax = f * (cy * sp * cr + sy * sr) - drag * (vx - (wmx + gx))
            ay = f * (sy * sp * cr - cy * sr) - drag * (vy - (wmy + gy))
            az = f * (cp * cr) - gravity - drag * (vz - (wmz + gz))
            vx += h * ax
            vy += h * ay
            vz += h * az
            px += h * vx
            py += h * vy
            pz += h * vz
        self.roll, self.pitch, self.yaw = roll, pitch, yaw
        self.roll_rate, self.pitch_rate, self.yaw_rate, self.thrust = roll_rate, pitch_rate, yaw_rate, thrust
        self.acceleration = np.array([ax, ay, az])
        self.velocity[:] = (vx, vy, vz)
        self.position[:] = (px, py, pz)
        self.time += dt

    def true_state(self) -> VehicleState:
        return VehicleState(
            self.time, self.position.copy(), self.velocity.copy(), self.yaw, self.roll, self.pitch
        )

    def measured_state(self) -> VehicleState:
        """The truth plus white estimation noise (a stand-in for the on-board estimator)."""
        p = self.p
        return VehicleState(
            self.time,
            self.position + p.position_noise * self.rng.standard_normal(3),
            self.velocity + p.velocity_noise * self.rng.standard_normal(3),
            float(wrap_angle(self.yaw + p.yaw_noise * self.rng.standard_normal())),
            self.roll,
            self.pitch,
        )
