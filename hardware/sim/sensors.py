"""The simulator's sensors as the vehicle's drivers would deliver them: messages of
:mod:`perception.messages`, read off the plant.

- the autopilot's inertial stream (:class:`~hardware.sim.imu.Imu`): an
  :class:`~perception.messages.AttitudeSample` (ATTITUDE_QUATERNION) and an
  :class:`~perception.messages.ImuSample` (HIGHRES_IMU) per sample, at the IMU's rate;
- the downward telemeter (:class:`~hardware.sim.rangefinder.Rangefinder`): a
  :class:`~perception.messages.RangeSample` (DISTANCE_SENSOR) at its rate, when in range;
- the stereo camera (:class:`SimulatedCamera` over :class:`~hardware.sim.camera.StereoCamera`): a
  :class:`~perception.messages.StereoFrame` with its calibration and mounting. A pair is rendered
  once and shared by every consumer (mapping, odometry); the camera renders at the union of the
  consumers' rates, each consumer keeping the frames of its own rate.

:class:`SimulatedSensors` is a sensor source of :class:`hardware.runtime.Runtime` (``poll(now)``).
The same objects serve the simulated autopilot's MAVLink stream and camera transport.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from perception.messages import FrameSchedule, SensorMessage, StereoFrame

from .camera import StereoCamera
from .imu import Imu
from .plant import QuadrotorPlant
from .rangefinder import Rangefinder


class SimulatedCamera:
    """The simulated stereo rig on the plant, rendering a pair when any consumer wants one.

    Args:
        camera: the ray-cast stereo rig.
        rates_hz: the consumers' frame rates, Hz.
    """

    def __init__(self, camera: StereoCamera, rates_hz: Sequence[float]) -> None:
        self.camera = camera
        self.calibration = camera.calibration()
        self.mount = np.asarray(camera.poses(np.zeros(3), 0.0, 0.0, 0.0)[0], dtype=float)
        self.schedules = [FrameSchedule(r) for r in rates_hz]
        self.frames = 0
        self.render_time: list[float] = []

    def poll(self, plant: QuadrotorPlant, now: float) -> StereoFrame | None:
        due = [s for s in self.schedules if s.due(now)]
        if not due:
            return None
        for s in due:
            s.take(now)
        t0 = time.perf_counter()
        r = self.camera.render(plant.position, plant.yaw, plant.pitch, plant.roll, time=now)
        self.render_time.append(time.perf_counter() - t0)
        frame = StereoFrame(r.left, r.right, now, self.calibration, self.mount, index=self.frames)
        self.frames += 1
        return frame


class SimulatedSensors:
    """The IMU, attitude, telemeter and camera of the simulated vehicle (see the module docstring).

    Args:
        plant: the simulated vehicle they are mounted on.
        imu: the autopilot's inertial stream (None: not sent).
        rangefinder: the downward telemeter (None: none).
        camera: the stereo camera (None: none).
    """

    def __init__(
        self,
        plant: QuadrotorPlant,
        imu: Imu | None = None,
        rangefinder: Rangefinder | None = None,
        camera: SimulatedCamera | None = None,
    ) -> None:
        self.plant = plant
        self.imu = imu
        self.rangefinder = rangefinder
        self.camera = camera

    def poll(self, now: float) -> list[SensorMessage]:
        """The messages due at ``now`` (the plant's time), in the order a vehicle delivers them:
        attitude and IMU, then the image, then the range."""
        out: list[SensorMessage] = []
        if self.imu is not None:
            s = self.imu.measure(self.plant)
            if s is not None:
                out.append(s.attitude())
                out.append(s)
        if self.camera is not None:
            frame = self.camera.poll(self.plant, now)
            if frame is not None:
                out.append(frame)
        if self.rangefinder is not None:
            r = self.rangefinder.measure(self.plant)
            if r is not None:
                out.append(r)
        return out

    def stats(self) -> dict[str, Any]:
        """Frames rendered and their render time (ms, p50), for the run's report."""
        if self.camera is None or not self.camera.render_time:
            return {"frames_rendered": 0}
        ms = np.asarray(self.camera.render_time) * 1e3
        return {"frames_rendered": self.camera.frames, "render_p50_ms": float(np.percentile(ms, 50))}
