"""What the sensors send to perception and estimation: the same types from a driver or the simulator.

- :class:`StereoFrame`: a synchronised, rectified stereo pair with its stamp, its calibration and
  the rig's mounting on the body (the camera driver of ``hardware.stereo_capture``, the camera
  transport of the simulated autopilot, or ``hardware.sim.sensors``);
- :class:`ImuSample`: the accelerometer's specific force and the gyro's angular rate (MAVLink
  HIGHRES_IMU or SCALED_IMU);
- :class:`AttitudeSample`: the autopilot's own attitude estimate (ATTITUDE_QUATERNION);
- :class:`RangeSample`: the downward telemeter (DISTANCE_SENSOR);
- :class:`PoseSample`: the autopilot's position estimate (LOCAL_POSITION_NED or ODOMETRY).

Frames: world ENU, body FLU, Z-Y-X Euler angles, as everywhere inside the project; the conversion
from MAVLink's NED/FRD happens where the message is decoded. Times are seconds on the vehicle's
clock. Construction validates shapes and finiteness and raises :class:`~perception.errors.FrameError`:
a driver that produces a broken message finds out where it made it, not in the filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .errors import FrameError
from .stereo import StereoCalibration

FloatArray = NDArray[np.float64]


def _finite(name: str, value: float) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float | np.floating)
        or not math.isfinite(value)
    ):
        raise FrameError(f"{name} = {value!r}: expected a finite number")
    return float(value)


def _vector(name: str, value: object, size: int = 3) -> FloatArray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise FrameError(f"{name} must be {size} finite values, got {value!r}") from None
    if a.shape != (size,) or not np.all(np.isfinite(a)):
        raise FrameError(f"{name} must be {size} finite values, got shape {a.shape}")
    return a


def camera_mount() -> FloatArray:
    """T_body_cam of a rig looking along the body +x axis, level, at the body origin: the left camera's
    OpenCV axes (x right, y down, z forward) expressed in body FLU."""
    t = np.eye(4)
    t[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    return t


@dataclass(frozen=True)
class StereoFrame:
    """One rectified stereo pair.

    Attributes:
        left: (H, W) uint8 grey image of the left camera (or (H, W, 3) BGR).
        right: the right camera's, same shape.
        stamp: exposure time, s (the vehicle's clock).
        calibration: the pair's calibration (intrinsics, baseline, image size).
        body_to_camera: 4x4 T_body_cam, the left camera's pose in the body frame (OpenCV camera
            axes), m.
        index: frame counter of the source.
        skew: time between the two exposures, s.
    """

    left: NDArray[np.uint8]
    right: NDArray[np.uint8]
    stamp: float
    calibration: StereoCalibration
    body_to_camera: FloatArray = field(default_factory=camera_mount)
    index: int = 0
    skew: float = 0.0

    def __post_init__(self) -> None:
        left, right = np.asarray(self.left), np.asarray(self.right)
        if left.dtype != np.uint8 or right.dtype != np.uint8:
            raise FrameError(f"stereo images must be uint8, got {left.dtype} and {right.dtype}")
        if left.ndim not in (2, 3) or left.shape != right.shape:
            raise FrameError(f"left and right images differ or are not images: {left.shape} vs {right.shape}")
        object.__setattr__(self, "stamp", _finite("StereoFrame.stamp", self.stamp))
        mount = np.asarray(self.body_to_camera, dtype=float)
        if mount.shape != (4, 4) or not np.all(np.isfinite(mount)):
            raise FrameError(f"StereoFrame.body_to_camera must be a finite 4x4 transform, got {mount.shape}")
        object.__setattr__(self, "body_to_camera", mount)

    def camera_pose(self, position: FloatArray, rotation_world_body: FloatArray) -> FloatArray:
        """T_world_cam of the left camera for a body pose (world position, m; body-to-world rotation)."""
        t_wb = np.eye(4)
        t_wb[:3, :3] = rotation_world_body
        t_wb[:3, 3] = position
        return t_wb @ self.body_to_camera


@dataclass(frozen=True)
class ImuSample:
    """One inertial reading.

    Attributes:
        time: s.
        specific_force: accelerometer f_b, body FLU, m/s^2 (about +g on z at hover).
        angular_rate: gyro omega_b, body FLU, rad/s.
    """

    time: float
    specific_force: FloatArray
    angular_rate: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", _finite("ImuSample.time", self.time))
        object.__setattr__(self, "specific_force", _vector("ImuSample.specific_force", self.specific_force))
        object.__setattr__(self, "angular_rate", _vector("ImuSample.angular_rate", self.angular_rate))


@dataclass(frozen=True)
class AttitudeSample:
    """The autopilot's attitude estimate, Z-Y-X Euler angles of body FLU in world ENU.

    Attributes:
        time: s.
        roll: rad.
        pitch: rad.
        yaw: rad, from east, counter-clockwise (magnetometer-aided: it wanders indoors).
    """

    time: float
    roll: float
    pitch: float
    yaw: float

    def __post_init__(self) -> None:
        for name in ("time", "roll", "pitch", "yaw"):
            object.__setattr__(self, name, _finite(f"AttitudeSample.{name}", getattr(self, name)))


@dataclass(frozen=True)
class RangeSample:
    """One reading of the downward telemeter: the distance along the body's -z axis.

    Attributes:
        time: s.
        range: m (only readings inside the sensor's limits are sent).
    """

    time: float
    range: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", _finite("RangeSample.time", self.time))
        r = _finite("RangeSample.range", self.range)
        if r < 0:
            raise FrameError(f"RangeSample.range = {r}: must not be negative")
        object.__setattr__(self, "range", r)


@dataclass(frozen=True)
class PoseSample:
    """The autopilot's position estimate, world ENU.

    Attributes:
        time: s.
        position: m.
        velocity: m/s.
    """

    time: float
    position: FloatArray
    velocity: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", _finite("PoseSample.time", self.time))
        object.__setattr__(self, "position", _vector("PoseSample.position", self.position))
        object.__setattr__(self, "velocity", _vector("PoseSample.velocity", self.velocity))


class FrameSchedule:
    """When a consumer of frames at ``rate_hz`` takes one: every period from its first frame; after
    a gap it resumes at the next period boundary (frames are not made up). The simulated camera
    renders at the union of its consumers' schedules, so each finds its frames there."""

    def __init__(self, rate_hz: float) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise FrameError(f"frame rate {rate_hz!r} Hz: must be positive")
        self.period = 1.0 / rate_hz
        self.next_time = 0.0

    def due(self, t: float) -> bool:
        """A frame stamped ``t`` (s) is wanted."""
        return t + 1e-9 >= self.next_time

    def take(self, t: float) -> None:
        """Advance past ``t`` (call when the frame stamped ``t`` was taken)."""
        self.next_time += self.period * max(1, math.floor((t - self.next_time) / self.period + 1e-9) + 1)


SensorMessage = StereoFrame | ImuSample | AttitudeSample | RangeSample | PoseSample
"""Any message a sensor sends."""
