"""The simulator's sensors as the vehicle's drivers would deliver them: messages of
:mod:`perception.messages`, read off the plant.

- the autopilot's inertial stream (:class:`~hardware.sim.imu.Imu`): an
  :class:`~perception.messages.AttitudeSample` (ATTITUDE_QUATERNION) and an
  :class:`~perception.messages.ImuSample` (HIGHRES_IMU) per sample, at the IMU's rate;
- the downward telemeter (:class:`~hardware.sim.rangefinder.Rangefinder`): a
  :class:`~perception.messages.RangeSample` (DISTANCE_SENSOR) at its rate, when in range;
- the stereo cameras (:class:`SimulatedCamera` over :class:`~hardware.sim.camera.StereoCamera`, one
  per pair of the rig, :mod:`hardware.sim.rig`): a :class:`~perception.messages.StereoFrame` with
  its calibration and mounting. A pair is rendered once and shared by every consumer (mapping,
  odometry). The odometry's pair runs at the fastest consumer's rate, each consumer keeping the
  frames of its own rate; it comes first in each period's messages, and the other pairs (for the
  mapping only) are rendered at the instants of its frames that the mapping takes, with the same
  stamp (the mapping takes them all, the odometry only the first).

:class:`SimulatedSensors` is a sensor source of :class:`hardware.runtime.Runtime` (``poll(now)``).
The same objects serve the simulated autopilot's MAVLink stream and camera transport. In a run
paced to real time the camera's frames are rendered and mapped off the control thread instead
(:class:`FrameWorker`), so that a frame slower than a control period does not stall the loop.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from mpc_teleop.field import DistanceField
from mpc_teleop.state import VehicleState
from perception.messages import FrameSchedule, SensorMessage, StereoFrame
from perception.pipeline import MappingChain

from .camera import StereoCamera
from .imu import Imu
from .plant import QuadrotorPlant
from .rangefinder import Rangefinder


class SimulatedCamera:
    """The simulated stereo rig on the plant: a camera with one frame rate, the fastest of its
    consumers' (a real camera's one clock); a slower consumer takes, by its own
    :class:`~perception.messages.FrameSchedule`, the first frame at or after each of its periods.
    Rendering at the union of the consumers' schedules instead would cost a pair per distinct
    instant (10 Hz and 15 Hz: 20 pairs per second, not 15). A pair of the rig for the mapping only
    has the mapping's rate and is polled at the instants the odometry's pair exposes
    (:class:`SimulatedSensors`), so that it takes the frames the mapping takes.

    Args:
        camera: the ray-cast stereo rig.
        rates_hz: the consumers' frame rates, Hz.
    """

    def __init__(self, camera: StereoCamera, rates_hz: Sequence[float]) -> None:
        self.camera = camera
        self.calibration = camera.calibration()
        self.mount = np.asarray(camera.poses(np.zeros(3), 0.0, 0.0, 0.0)[0], dtype=float)
        self.schedule = FrameSchedule(max(rates_hz))
        self.frames = 0
        self.render_time: list[float] = []

    def due(self, now: float) -> bool:
        """A frame is due at ``now`` (the camera's clock then advances past it)."""
        if not self.schedule.due(now):
            return False
        self.schedule.take(now)
        return True

    def render(self, pose: BodyPose, now: float) -> StereoFrame:
        """The pair seen from ``pose``, stamped ``now``."""
        t0 = time.perf_counter()
        r = self.camera.render(pose.position, pose.yaw, pose.pitch, pose.roll, time=now)
        self.render_time.append(time.perf_counter() - t0)
        frame = StereoFrame(r.left, r.right, now, self.calibration, self.mount, index=self.frames)
        self.frames += 1
        return frame

    def poll(self, plant: QuadrotorPlant, now: float) -> StereoFrame | None:
        """The frame due at ``now``, rendered here (None: none due)."""
        if not self.due(now):
            return None
        return self.render(BodyPose.of(plant), now)


def _lower_priority(niceness: int) -> None:
    """Lower the calling thread's scheduling priority by ``niceness`` (Linux: per thread; elsewhere,
    or when refused, nothing)."""
    if niceness <= 0 or not hasattr(os, "setpriority") or not hasattr(threading, "get_native_id"):
        return
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(os.getpriority(os.PRIO_PROCESS, tid) + niceness, 19))
    except OSError:
        pass


@dataclass(frozen=True)
class BodyPose:
    """The vehicle's true pose at an exposure: world ENU position (m), Z-Y-X Euler angles (rad)."""

    position: NDArray[np.float64]
    yaw: float
    pitch: float
    roll: float

    @classmethod
    def of(cls, plant: QuadrotorPlant) -> BodyPose:
        return cls(np.array(plant.position, dtype=float), plant.yaw, plant.pitch, plant.roll)


@dataclass(frozen=True)
class FrameRequest:
    """A stereo frame due at ``stamp`` (s), to be rendered from the true ``pose`` of that instant
    off the control thread (:class:`FrameWorker`); the map source it goes to places it with the
    state of the period it was requested in."""

    stamp: float
    pose: BodyPose


class FrameWorker:
    """The simulated camera and what is done with its frames, off the control thread.

    In a real-time run a frame's rendering and its mapping take longer than a control period (tens
    to hundreds of milliseconds); run in the loop, they would stall it. The worker is both a sensor
    source and the map source of the runtime:

    - :meth:`poll` (a sensor source, each period): when the camera has a frame due and the worker
      is idle, it returns a :class:`FrameRequest` with the vehicle's true pose at that instant; when
      the worker is still busy with the last frame, the frame is skipped (counted), as a camera
      driver drops the frames its consumer cannot take. It also returns the frames rendered since
      the last period (for the state source: the estimator's odometry takes them, stamped at their
      exposure, late by their rendering time, without waiting for the mapping);
    - :meth:`feed` (the map source): a :class:`FrameRequest` is handed to the worker thread with the
      state of this period; the thread renders the pair and feeds it to the map chain (``map``: the
      :class:`~perception.pipeline.PerceivedMap`, or any map source, which then sees no frame);
    - :meth:`field`: the map's newest finished field. Its stamp is the exposure time, so its age
      (rendering and mapping included) is what the controller's stale-map check and stopping
      distance see.

    One frame is in the worker at a time. The results then depend on the wall clock (which frames
    are skipped, when a field arrives): this is for runs paced to real time; every other run keeps
    the camera in the loop (:class:`SimulatedCamera` in :class:`SimulatedSensors`), deterministic.

    This worker is a thread (what rendering alone needs: the render kernel releases the
    interpreter's lock); with the map chain, :class:`FrameProcess` runs it in a process instead.

    Args:
        camera: the simulated stereo rig, or the rig's cameras, the odometry's first (its schedule
            decides when a frame is due; the other pairs are rendered with it, for the map only).
        plant: the vehicle it is mounted on.
        map: the map source fed with the rendered frames (in the worker thread).
        frames_to_state: return the finished frames from :meth:`poll` (for an on-board estimator).
        warm_up: render one pair here, before the loop starts (the renderer's first pair loads or
            compiles its kernel, seconds during which the worker would hold the interpreter).
        niceness: the worker thread's scheduling priority below the control thread's (Linux
            ``nice`` increment; the threads the renderer, the stereo matcher and the EDT start from
            it inherit it): on a busy machine the control period gets the processor first.
        switch_interval: the interpreter's thread switch interval while the worker lives, s (the
            control thread, woken for its period, waits at most this long for the worker's Python
            code to let it run; Python's default is 5 ms).
    """

    def __init__(
        self,
        camera: SimulatedCamera | Sequence[SimulatedCamera],
        plant: QuadrotorPlant,
        map: Any,
        frames_to_state: bool = False,
        warm_up: bool = True,
        niceness: int = 10,
        switch_interval: float = 5e-4,
    ) -> None:
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(switch_interval)
        self._pool: Executor = ThreadPoolExecutor(
            1, thread_name_prefix="sensor-frames", initializer=_lower_priority, initargs=(niceness,)
        )
        cameras = [camera] if isinstance(camera, SimulatedCamera) else list(camera)
        camera = cameras[0]
        if warm_up:  # in the worker, so that the renderer's own threads start from it
            pose = BodyPose.of(plant)
            self._pool.submit(camera.camera.render, pose.position, pose.yaw, pose.pitch, pose.roll).result()
        self.camera = camera
        self.others = cameras[1:]
        self.plant = plant
        self.map = map
        self.frames_to_state = frames_to_state
        self._job: Any = None  # the frame in the worker: a future (None: idle)
        self._rendered: deque[StereoFrame] = deque()  # rendered, not yet handed to the loop
        self.requested = 0
        self.skipped = 0
        self.delivered = 0
        self.failed = 0
        self.periods_busy = 0  # control periods that ran while a frame was in the worker
        self.deliveries: list[tuple[float, float]] = []  # (exposure stamp, mission time delivered), s
        self.errors: list[str] = []

    # -- the sensor source ---------------------------------------------------------------------
    def poll(self, now: float) -> list[Any]:
        out: list[Any] = []
        while self._rendered:
            frame = self._rendered.popleft()
            if self.frames_to_state:
                out.append(frame)
        job = self._job
        if job is not None and job.done():
            self._job = None
            try:
                frame = job.result()
            except Exception as exc:  # a frame that failed is data, never raised into the loop
                self.failed += 1
                self.errors.append(f"{type(exc).__name__}: {exc}"[:200])
            else:
                self.delivered += 1
                self.deliveries.append((frame.stamp, now))
        elif job is not None:
            self.periods_busy += 1
        if self.camera.due(now):
            if self._job is None:
                self.requested += 1
                out.append(FrameRequest(now, BodyPose.of(self.plant)))
            else:
                self.skipped += 1
        return out

    # -- the map source ------------------------------------------------------------------------
    def feed(self, message: Any, state: VehicleState | None) -> None:
        if isinstance(message, FrameRequest):
            self._job = self._pool.submit(self._process, message, state)
        elif not isinstance(message, StereoFrame):  # frames reach the map in the worker only
            self.map.feed(message, state)

    def field(self, now: float) -> DistanceField:
        return cast(DistanceField, self.map.field(now))

    def _process(self, request: FrameRequest, state: VehicleState | None) -> StereoFrame:
        frame = self.camera.render(request.pose, request.stamp)
        self._rendered.append(frame)  # to the odometry at the next period
        self.map.feed(frame, state)
        for other in self.others:  # the rig's other pairs, same exposure, when the map takes it
            if other.due(request.stamp):
                self.map.feed(other.render(request.pose, request.stamp), state)
        return frame

    def close(self) -> None:
        """Wait for the frame in the worker and stop the thread."""
        self._pool.shutdown(wait=True)
        sys.setswitchinterval(self._switch_interval)

    def stats(self) -> dict[str, Any]:
        """Frames requested, skipped (the worker busy), delivered and failed; the control periods
        that ran while a frame was in the worker; a frame's latency (exposure to delivery, ms:
        p50 / max)."""
        out: dict[str, Any] = {
            "frames_requested": self.requested,
            "frames_skipped": self.skipped,
            "frames_delivered": self.delivered,
            "frames_failed": self.failed,
            "periods_during_frames": self.periods_busy,
        }
        if self.deliveries:
            lat = 1e3 * np.array([b - a for a, b in self.deliveries])
            out["frame_latency_p50_ms"] = float(np.percentile(lat, 50))
            out["frame_latency_max_ms"] = float(np.max(lat))
        if self.errors:
            out["first_failure"] = self.errors[0]
        return out


# -- the frame worker in its own process ----------------------------------------------------------
_CHILD: dict[str, Any] = {}  # the worker process's cameras and map chain


def _child_start(world: Any, pairs: list[tuple[Any, float]], seed: int, map: Any, niceness: int) -> None:
    """The worker process's start: its own cameras (the rig's pairs, the odometry's first, with
    their frame rates) and map chain, and one warm-up pair (the renderer's kernel loaded)."""
    _lower_priority(niceness)
    cams = [SimulatedCamera(StereoCamera(world, rig, seed=seed), [rate]) for rig, rate in pairs]
    cams[0].camera.render(np.zeros(3), 0.0)
    _CHILD.update(cameras=cams, map=map)


def _child_frame(
    request: FrameRequest, state: VehicleState | None, send_frame: bool
) -> tuple[StereoFrame | None, tuple[float, DistanceField] | None]:
    """One frame in the worker process: the odometry's pair rendered, the map chain run on it and
    on the other pairs the map takes at this stamp; back: the pair (when the state source wants it)
    and the map's new field with the time it is due (None: the map took nothing new)."""
    cams, m = _CHILD["cameras"], _CHILD["map"]
    before = m.field(-math.inf)
    frame = cams[0].render(request.pose, request.stamp)
    m.feed(frame, state)
    for other in cams[1:]:
        if other.due(request.stamp):
            m.feed(other.render(request.pose, request.stamp), state)
    due = request.stamp + m.params.latency
    fld = m.field(due)
    return (frame if send_frame else None), (None if fld is before else (due, fld))


def _child_end() -> tuple[Any, list[tuple[float, str]], list[tuple[int, list[float]]]]:
    """The worker process's map chain (its map, timings and frame count), the frames its map
    dropped, and each camera's frame count and render times, for the run's report."""
    m = _CHILD["map"]
    chain = m.chain
    kept = None if chain is None else (chain.map, chain.timings, chain.update_seconds, chain.frames)
    return kept, list(m.dropped), [(c.frames, list(c.render_time)) for c in _CHILD["cameras"]]


class FrameProcess(FrameWorker):
    """:class:`FrameWorker` with the rendering and the map's chain in a process of their own.

    In a thread of the simulator's process the chain's distance transform (the ``edt`` package)
    holds the interpreter's lock for its 10-40 ms: the control thread could not run meanwhile, a
    late step per map update. Here the worker process holds its own cameras (the same rig, seed
    and frame rates) and its own map chain (a copy of ``map`` as it was before the first frame);
    a frame's request (the true pose and the period's state) goes to it, and its products come
    back: the map's new field (a window of the EDT, a few MB) and, for the odometry, the pair.
    The loop's side is :class:`FrameWorker`'s: the newest field whose time has come, skipped
    frames counted. At :meth:`close` the process's map (occupancy grid, per-stage times, frames
    and drops) and render times are copied into ``map`` and the cameras for the run's report.

    Args:
        camera: the rig's cameras, the odometry's first.
        plant: the vehicle.
        map: the :class:`~perception.pipeline.PerceivedMap` (its copy is fed in the process).
        seed: the cameras' seed (their texture and noise).
        frames_to_state: send the pairs back for the state source (an on-board estimator).
        niceness: the worker process's priority below the simulator's (Linux ``nice``).
    """

    def __init__(
        self,
        camera: SimulatedCamera | Sequence[SimulatedCamera],
        plant: QuadrotorPlant,
        map: Any,
        seed: int,
        frames_to_state: bool = False,
        niceness: int = 10,
    ) -> None:
        cameras = [camera] if isinstance(camera, SimulatedCamera) else list(camera)
        pairs = [(c.camera.rig, 1.0 / c.schedule.period) for c in cameras]
        self._switch_interval = sys.getswitchinterval()
        self._pool: Executor = ProcessPoolExecutor(
            1,
            mp_context=multiprocessing.get_context("spawn"),  # no fork of a process with threads
            initializer=_child_start,
            initargs=(cameras[0].camera.world, pairs, seed, map, niceness),
        )
        self._pool.submit(int).result()  # started and warmed up before the loop begins
        self.camera = cameras[0]
        self.others = cameras[1:]
        self.plant = plant
        self.map = map
        self.frames_to_state = frames_to_state
        self._job = None
        self._rendered = deque()
        self._fields: deque[tuple[float, DistanceField]] = deque()
        self._current: DistanceField | None = None
        self.requested = self.skipped = self.delivered = self.failed = self.periods_busy = 0
        self.deliveries = []
        self.errors = []
        self._stamp = math.nan
        self._closed = False

    def poll(self, now: float) -> list[Any]:
        job = self._job
        if job is not None and job.done() and job.exception() is None:
            frame, fld = job.result()
            if frame is not None:
                self._rendered.append(frame)
            if fld is not None:
                self._fields.append(fld)
            self._job = _Done(self._stamp)
        return super().poll(now)

    def feed(self, message: Any, state: VehicleState | None) -> None:
        if isinstance(message, FrameRequest):
            self._job = self._pool.submit(_child_frame, message, state, self.frames_to_state)
            self._stamp = message.stamp

    def field(self, now: float) -> DistanceField:
        while self._fields and self._fields[0][0] <= now + 1e-9:
            self._current = self._fields.popleft()[1]
        return self._current if self._current is not None else cast(DistanceField, self.map.field(now))

    def close(self) -> None:
        """Wait for the frame in the process, copy its map and render times here, stop it."""
        if self._closed:
            return
        self._closed = True
        try:
            kept, dropped, cams = self._pool.submit(_child_end).result()
        except Exception as exc:  # the report then lacks the process's figures, the run stands
            self.errors.append(f"{type(exc).__name__}: {exc}"[:200])
        else:
            if kept is not None and hasattr(self.map, "chain"):
                occupancy, timings, updates, frames = kept
                chain = MappingChain.__new__(MappingChain)  # the process's chain, without its matchers
                chain.map, chain.timings, chain.frames = occupancy, timings, frames
                chain.update_seconds = updates
                self.map.chain = chain
            if hasattr(self.map, "dropped"):
                self.map.dropped = dropped
            for c, (frames_rendered, times) in zip([self.camera, *self.others], cams, strict=True):
                c.frames, c.render_time = frames_rendered, times
        self._pool.shutdown(wait=True)


@dataclass(frozen=True)
class _Done:
    """A frame of the worker process whose products were taken: what :meth:`FrameWorker.poll`
    counts as delivered (its exposure ``stamp``, s)."""

    stamp: float

    def done(self) -> bool:
        return True

    def result(self) -> _Done:
        return self


class SimulatedSensors:
    """The IMU, attitude, telemeter and camera of the simulated vehicle (see the module docstring).

    Args:
        plant: the simulated vehicle they are mounted on.
        imu: the autopilot's inertial stream (None: not sent).
        rangefinder: the downward telemeter (None: none).
        camera: the stereo camera, or the rig's cameras, the odometry's first (None: none).
    """

    def __init__(
        self,
        plant: QuadrotorPlant,
        imu: Imu | None = None,
        rangefinder: Rangefinder | None = None,
        camera: SimulatedCamera | Sequence[SimulatedCamera] | None = None,
    ) -> None:
        self.plant = plant
        self.imu = imu
        self.rangefinder = rangefinder
        self.cameras = (
            [] if camera is None else [camera] if isinstance(camera, SimulatedCamera) else list(camera)
        )
        self.camera = self.cameras[0] if self.cameras else None

    def poll(self, now: float) -> list[SensorMessage]:
        """The messages due at ``now`` (the plant's time), in the order a vehicle delivers them:
        attitude and IMU, then the image, then the range."""
        out: list[SensorMessage] = []
        if self.imu is not None:
            s = self.imu.measure(self.plant)
            if s is not None:
                out.append(s.attitude())
                out.append(s)
        if self.cameras:
            frame = self.cameras[0].poll(self.plant, now)
            if frame is not None:  # the other pairs expose with it, when the mapping takes a frame
                out.append(frame)
                for camera in self.cameras[1:]:
                    other = camera.poll(self.plant, now)
                    if other is not None:
                        out.append(other)
        if self.rangefinder is not None:
            r = self.rangefinder.measure(self.plant)
            if r is not None:
                out.append(r)
        return out

    def stats(self) -> dict[str, Any]:
        """Frames rendered (every pair's) and their render time (ms, p50), for the run's report."""
        times = [t for c in self.cameras for t in c.render_time]
        if not times:
            return {"frames_rendered": 0}
        ms = np.asarray(times) * 1e3
        return {
            "frames_rendered": sum(c.frames for c in self.cameras),
            "render_p50_ms": float(np.percentile(ms, 50)),
        }
