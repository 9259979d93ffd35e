"""Simulated inertial sensors and the autopilot's attitude estimate, read from the plant.

The flight control unit of section IV-A holds a MEMS IMU and runs its own attitude filter; the
on-board computer receives, at a fixed rate, the accelerometer's specific force and the gyro's
angular rate (body FLU) and the autopilot's roll, pitch and yaw (the yaw magnetometer-aided, so it
wanders indoors). This module turns :class:`~hardware.sim.plant.QuadrotorPlant`'s true state into
those readings:

- accelerometer: f_b = R^T (a + g e3) + b_a + n_a, with a the plant's acceleration (world ENU) and
  R its attitude (Z-Y-X Euler); the bias b_a starts at a random value and random-walks;
- gyro: omega_b = W(roll, pitch) [roll', pitch', yaw'] + b_g + n_g (Euler rates to body rates);
- attitude: the true roll, pitch, yaw plus white noise and first-order Gauss-Markov errors (a
  slowly varying tilt error, a larger and slower yaw error).

Everything random draws from one seeded generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from mpc_teleop.state import rotation, wrap_angle
from perception.messages import AttitudeSample, ImuSample

from .plant import QuadrotorPlant

FloatArray = NDArray[np.float64]


class SensorConfigError(ValueError):
    """A simulated sensor was configured with a value out of its allowed range."""


@dataclass(frozen=True)
class ImuParams:
    """The simulated IMU and attitude filter of the autopilot (defaults: a consumer MEMS IMU).

    Noise figures are standard deviations per sample at ``rate_hz`` unless stated otherwise.
    """

    rate_hz: float = 100.0  # output rate of the autopilot's IMU stream, Hz
    gravity: float = 9.81  # g, m/s^2
    accel_noise: float = 0.04  # white accelerometer noise, m/s^2 (about 400 ug/sqrt(Hz) at 100 Hz)
    accel_bias: float = 0.05  # std of the initial accelerometer bias per axis, m/s^2
    accel_bias_walk: float = 1e-3  # accelerometer bias random walk, m/s^2/sqrt(s)
    gyro_noise: float = 1e-3  # white gyro noise, rad/s
    gyro_bias: float = 5e-3  # std of the initial gyro bias per axis, rad/s
    gyro_bias_walk: float = 1e-4  # gyro bias random walk, rad/s/sqrt(s)
    attitude_noise: float = 2e-3  # white noise of the roll and pitch estimate, rad
    attitude_error: float = 5e-3  # stationary std of the slow roll and pitch error, rad
    attitude_error_time: float = 30.0  # correlation time of the roll and pitch error, s
    yaw_noise: float = 4e-3  # white noise of the yaw estimate, rad
    yaw_error: float = 0.03  # stationary std of the slow yaw error (magnetometer indoors), rad
    yaw_error_time: float = 60.0  # correlation time of the yaw error, s

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise SensorConfigError(f"ImuParams.{f.name} = {value!r}: expected a finite number")
            positive = f.name in ("rate_hz", "attitude_error_time", "yaw_error_time", "gravity")
            if value < 0 or (positive and value <= 0):
                bound = "(0, inf)" if positive else "[0, inf)"
                raise SensorConfigError(f"ImuParams.{f.name} = {value!r}: allowed range is {bound}")
            object.__setattr__(self, f.name, float(value))

    @property
    def period(self) -> float:
        """Sample period, s."""
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class ImuReading(ImuSample):
    """One reading of the autopilot's inertial stream: the IMU's message
    (:class:`perception.messages.ImuSample`: time, specific force, angular rate) with the
    autopilot's attitude estimate of the same instant (rad; world ENU, Z-Y-X), which
    :meth:`attitude` gives as its own message."""

    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0

    def attitude(self) -> AttitudeSample:
        return AttitudeSample(self.time, self.roll, self.pitch, self.yaw)


class SampleClock:
    """When a sensor running at its own rate has a sample due: every ``period`` seconds from the
    first call; a call between two sample times has none (the sensor's rate does not follow the
    caller's), and after a gap the clock resumes from the call."""

    def __init__(self, period: float) -> None:
        self.period = period
        self._next_time: float | None = None

    def due(self, t: float) -> bool:
        if self._next_time is not None and t < self._next_time - 1e-9:
            return False
        self._next_time = (t if self._next_time is None else self._next_time) + self.period
        if self._next_time <= t:  # the caller skipped samples: resume from now
            self._next_time = t + self.period
        return True


def body_rates(roll: float, pitch: float, roll_rate: float, pitch_rate: float, yaw_rate: float) -> FloatArray:
    """Body angular rate from Z-Y-X Euler angle rates, rad/s.

    With R = Rz(yaw) Ry(pitch) Rx(roll), each angle's rate turns about its own intermediate axis:
    omega_b = (phi', 0, 0) + Rx(phi)^T (0, theta', 0) + (Ry(theta) Rx(phi))^T (0, 0, psi'), that is
    (phi' - sin(theta) psi', cos(phi) theta' + sin(phi) cos(theta) psi',
    -sin(phi) theta' + cos(phi) cos(theta) psi').
    """
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    return np.array(
        [
            roll_rate - sp * yaw_rate,
            cr * pitch_rate + sr * cp * yaw_rate,
            -sr * pitch_rate + cr * cp * yaw_rate,
        ]
    )


class Imu:
    """Accelerometer, gyro and attitude estimate of the simulated autopilot.

    Args:
        params: noise, bias and rate.
        seed: seed of the generator every random draw comes from.
    """

    def __init__(self, params: ImuParams | None = None, seed: int = 0) -> None:
        self.params = params or ImuParams()
        p = self.params
        self.rng = np.random.default_rng(seed)
        self.accel_bias = p.accel_bias * self.rng.standard_normal(3)
        self.gyro_bias = p.gyro_bias * self.rng.standard_normal(3)
        self.attitude_error = p.attitude_error * self.rng.standard_normal(2)
        self.yaw_error = p.yaw_error * float(self.rng.standard_normal())
        self._clock = SampleClock(p.period)
        self._last_time: float | None = None

    def _advance_errors(self, dt: float) -> None:
        p = self.params
        if dt <= 0:
            return
        n = self.rng.standard_normal(8)
        self.accel_bias = self.accel_bias + p.accel_bias_walk * math.sqrt(dt) * n[0:3]
        self.gyro_bias = self.gyro_bias + p.gyro_bias_walk * math.sqrt(dt) * n[3:6]
        # first-order Gauss-Markov: stationary std sigma, correlation time tau
        a = min(dt / p.attitude_error_time, 1.0)
        self.attitude_error = (1 - a) * self.attitude_error + p.attitude_error * math.sqrt(2 * a) * n[6:8]
        a = min(dt / p.yaw_error_time, 1.0)
        self.yaw_error = (1 - a) * self.yaw_error + p.yaw_error * math.sqrt(2 * a) * float(
            self.rng.standard_normal()
        )

    def read(self, plant: QuadrotorPlant) -> ImuReading:
        """One reading of the plant's current state, whatever the time since the last one."""
        p = self.params
        t = float(plant.time)
        if self._last_time is not None:
            self._advance_errors(t - self._last_time)
        self._last_time = t
        r = rotation(plant.roll, plant.pitch, plant.yaw)
        force = r.T @ (np.asarray(plant.acceleration, dtype=float) + np.array([0.0, 0.0, p.gravity]))
        n = self.rng.standard_normal(9)
        omega = body_rates(plant.roll, plant.pitch, plant.roll_rate, plant.pitch_rate, plant.yaw_rate)
        return ImuReading(
            time=t,
            specific_force=force + self.accel_bias + p.accel_noise * n[0:3],
            angular_rate=omega + self.gyro_bias + p.gyro_noise * n[3:6],
            roll=float(plant.roll + self.attitude_error[0] + p.attitude_noise * n[6]),
            pitch=float(plant.pitch + self.attitude_error[1] + p.attitude_noise * n[7]),
            yaw=float(wrap_angle(plant.yaw + self.yaw_error + p.yaw_noise * n[8])),
        )

    def measure(self, plant: QuadrotorPlant) -> ImuReading | None:
        """The reading due at the plant's time, or None between two samples of the stream.

        Samples are due every ``1 / rate_hz`` seconds from the first call (:class:`SampleClock`).
        """
        return self.read(plant) if self._clock.due(float(plant.time)) else None
