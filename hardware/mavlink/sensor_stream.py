"""The simulated autopilot's sensors, published as an autopilot publishes them.

Over MAVLink on the onboard link, at each sensor's own rate:

- HIGHRES_IMU (#105): the accelerometer's specific force (m/s^2) and the gyro's rate (rad/s), body
  FRD, ``time_usec`` on the autopilot's clock, ``fields_updated`` = 0x3F (accelerometer and gyro);
- ATTITUDE_QUATERNION (#31): the autopilot's own attitude *estimate* (the simulated IMU's roll,
  pitch and a wandering yaw), not the plant's truth: a real autopilot's attitude is an estimate;
- DISTANCE_SENSOR (#132): the downward telemeter, cm, orientation MAV_SENSOR_ROTATION_PITCH_270
  (down), type laser, ``covariance`` in cm^2; out of range, nothing is sent.

The stereo camera goes over the camera transport (:mod:`hardware.camera_transport`), each frame
stamped on the same clock; a ``clock`` record follows every step, so a lockstep reader sees each
frame at the same simulated time on every run.

Order within one step: HIGHRES_IMU, the camera, DISTANCE_SENSOR, then ATTITUDE_QUATERNION last,
because the onboard runner in lockstep takes the attitude sample as its tick.

:func:`decode_highres_imu` and :func:`decode_distance_sensor` are the reading side (the onboard
runner), converting back to the project's frames (body FLU) and units (m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from .frames import controller_quaternion

FloatArray = NDArray[np.float64]

HIGHRES_IMU_ACCEL_GYRO = 0x3F  # fields_updated: x/y/z acc and x/y/z gyro
MAV_DISTANCE_SENSOR_LASER = 0
MAV_SENSOR_ROTATION_PITCH_270 = 25  # pointing down


def flu_to_frd(v: FloatArray) -> FloatArray:
    """A body vector from FLU (x forward, y left, z up) to FRD (x forward, y right, z down)."""
    return np.array([v[0], -v[1], -v[2]], dtype=float)


class InertialSource(Protocol):
    """The simulated IMU (``hardware.sim.imu.Imu``): a reading due at the plant's time, or None."""

    def measure(self, plant: Any) -> Any: ...


class RangeSource(Protocol):
    """The simulated telemeter (``hardware.sim.rangefinder.Rangefinder``)."""

    params: Any

    def measure(self, plant: Any) -> Any: ...


class FrameSource(Protocol):
    """The simulated camera: a stereo pair due at ``now`` (s), or None."""

    def poll(self, plant: Any, now: float) -> Any: ...


class FrameSink(Protocol):
    """Where frames go (``hardware.camera_transport.FrameServer``)."""

    def send_frame(self, left: Any, right: Any, stamp: float, index: int, skew: float = 0.0) -> None: ...

    def send_clock(self, stamp: float) -> None: ...


class SensorStream:
    """Publishes the simulated IMU, attitude estimate, telemeter and camera of one autopilot.

    Args:
        imu: the inertial stream (HIGHRES_IMU and ATTITUDE_QUATERNION), or None.
        rangefinder: the downward telemeter (DISTANCE_SENSOR), or None.
        camera: the stereo camera, or None; with ``frames``, where its frames go.
        frames: the camera transport's server.
        camera_outages: [start, end) windows of the autopilot's clock without frames (a camera that
            stops: the on-board odometry loses track), s.
    """

    def __init__(
        self,
        imu: InertialSource | None = None,
        rangefinder: RangeSource | None = None,
        camera: FrameSource | None = None,
        frames: FrameSink | None = None,
        camera_outages: tuple[tuple[float, float], ...] = (),
    ) -> None:
        self.camera_outages = camera_outages
        self.imu = imu
        self.rangefinder = rangefinder
        self.camera = camera
        self.frames = frames
        self.counts = {"imu": 0, "range": 0, "frames": 0}
        self.frame_index = 0

    @property
    def attitude(self) -> bool:
        """Whether this stream sends ATTITUDE_QUATERNION (the autopilot then does not)."""
        return self.imu is not None

    def publish(self, plant: Any, time: float, link: Any) -> None:
        """Everything due at ``time`` (s, the plant's time) on ``link`` (a :class:`Link`)."""
        t_us = int(round(time * 1e6))
        t_ms = int(round(time * 1e3))
        sample = self.imu.measure(plant) if self.imu is not None else None
        if sample is not None:
            f = flu_to_frd(np.asarray(sample.specific_force, dtype=float))
            w = flu_to_frd(np.asarray(sample.angular_rate, dtype=float))
            nan = math.nan
            link.send(
                lambda mav: mav.highres_imu_encode(
                    t_us, *f, *w, nan, nan, nan, nan, nan, nan, nan, HIGHRES_IMU_ACCEL_GYRO
                )
            )
            self.counts["imu"] += 1
        if self.camera is not None and self.frames is not None:
            dark = any(a <= time < b for a, b in self.camera_outages)
            # nobody to see them: no frames rendered (a render costs more than a plant step)
            unseen = getattr(self.frames, "clients", 1) == 0
            frame = None if dark or unseen else self.camera.poll(plant, time)
            if frame is not None:
                self.frames.send_frame(frame.left, frame.right, time, self.frame_index)
                self.frame_index += 1
                self.counts["frames"] += 1
            self.frames.send_clock(time)
        reading = self.rangefinder.measure(plant) if self.rangefinder is not None else None
        if reading is not None and self.rangefinder is not None:
            rp = self.rangefinder.params
            cm = int(round(reading.range * 100))
            cov = min(int(round((rp.noise * 100) ** 2)), 254)
            link.send(
                lambda mav: mav.distance_sensor_encode(
                    t_ms,
                    int(round(rp.min_range * 100)),
                    int(round(rp.max_range * 100)),
                    cm,
                    MAV_DISTANCE_SENSOR_LASER,
                    0,
                    MAV_SENSOR_ROTATION_PITCH_270,
                    cov,
                )
            )
            self.counts["range"] += 1
        if sample is not None:
            q = controller_quaternion(sample.roll, sample.pitch, sample.yaw)
            w = flu_to_frd(np.asarray(sample.angular_rate, dtype=float))
            link.send(lambda mav: mav.attitude_quaternion_encode(t_ms, *q, *w))


@dataclass(frozen=True)
class ImuReading:
    """HIGHRES_IMU decoded: time (s), specific force and angular rate in body FLU (m/s^2, rad/s)."""

    time: float
    specific_force: FloatArray
    angular_rate: FloatArray


@dataclass(frozen=True)
class RangeReading:
    """DISTANCE_SENSOR decoded: time (s) and range along the sensor's axis (m)."""

    time: float
    range: float


def decode_highres_imu(msg: Any) -> ImuReading | None:
    """HIGHRES_IMU -> body FLU; None unless the accelerometer and gyro fields are valid."""
    if int(msg.fields_updated) & HIGHRES_IMU_ACCEL_GYRO != HIGHRES_IMU_ACCEL_GYRO:
        return None
    f = np.array([msg.xacc, msg.yacc, msg.zacc], dtype=float)
    w = np.array([msg.xgyro, msg.ygyro, msg.zgyro], dtype=float)
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(w))):
        return None
    return ImuReading(msg.time_usec / 1e6, flu_to_frd(f), flu_to_frd(w))


def decode_distance_sensor(msg: Any) -> RangeReading | None:
    """A downward DISTANCE_SENSOR -> range in m; None for another orientation or out of range."""
    if int(msg.orientation) != MAV_SENSOR_ROTATION_PITCH_270:
        return None
    cm = int(msg.current_distance)
    if not int(msg.min_distance) <= cm <= int(msg.max_distance):
        return None
    return RangeReading(msg.time_boot_ms / 1e3, cm / 100.0)
