"""The on-board mapping chain in the loop: stereo pair -> point cloud -> occupancy map -> EDT.

:class:`PerceivedMapProvider` is a field provider of the simulator's runner (``update(t, plant) ->
DistanceField``): at the camera rate it takes a stereo pair from its camera, computes the disparity
and the world point cloud with the pose at the image time (the plant's true pose, or a pose source's
estimate), inserts it in the occupancy map and refreshes the windowed EDT. Between frames the
controller keeps reading the last field; its ``stamp`` is the time of the newest image, so a camera
or a mapping chain that stops makes the controller slow down and stop (``max_map_age``).

A bad frame (wrong size or type, non-finite pose, a time not after the last, an empty cloud) is
counted as dropped with its reason; it never raises into the control loop.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc_teleop.field import DistanceField

from .errors import FrameError, PerceptionError
from .mapping import MapDistanceField, MapDistanceTransform, MappingParams
from .occupancy import OccupancyMap, OccupancyParams
from .sensors import StereoSource
from .stereo import StereoCalibration, StereoParams, StereoProcessor

FloatArray = NDArray[np.float64]

NO_MAP_STAMP = -1e9  # stamp of the field before the first image: far in the past, so the MAV holds


@dataclass(frozen=True)
class PerceptionParams:
    """The in-loop mapping chain.

    Attributes:
        camera_rate_hz: stereo pairs per second, Hz.
        latency: delay between an image and its field reaching the controller, s.
        stereo: disparity and cloud settings.
        occupancy: map settings.
        mapping: distance-field settings.
    """

    camera_rate_hz: float = 10.0
    latency: float = 0.0
    stereo: StereoParams = field(default_factory=StereoParams)
    occupancy: OccupancyParams = field(default_factory=OccupancyParams)
    mapping: MappingParams = field(default_factory=MappingParams)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.camera_rate_hz) and 0.1 <= self.camera_rate_hz <= 200.0):
            raise PerceptionError(
                f"PerceptionParams.camera_rate_hz = {self.camera_rate_hz}: allowed range is [0.1, 200] Hz"
            )
        if not (math.isfinite(self.latency) and 0.0 <= self.latency <= 5.0):
            raise PerceptionError(f"PerceptionParams.latency = {self.latency}: allowed range is [0, 5] s")


STAGES = ("disparity", "cloud", "insertion", "edt")


class MappingChain:
    """Stereo processing, occupancy map and distance transform, frame by frame (no camera)."""

    def __init__(
        self,
        calibration: StereoCalibration,
        region: tuple[ArrayLike, ArrayLike],
        params: PerceptionParams | None = None,
    ) -> None:
        self.params = p = params or PerceptionParams()
        self.stereo = StereoProcessor(calibration, p.stereo)
        self.map = OccupancyMap(region[0], region[1], p.occupancy)
        self.transform = MapDistanceTransform(self.map, p.mapping)
        self.timings: dict[str, list[float]] = {k: [] for k in STAGES}
        self.frames = 0

    def process(
        self, left: np.ndarray, right: np.ndarray, T_world_cam: FloatArray, time_s: float, centre: ArrayLike
    ) -> MapDistanceField:
        """One frame in, the refreshed field out (raises :class:`PerceptionError` on a bad frame)."""
        out = self.stereo.process(left, right, T_world_cam, time_s)
        if len(out.points) == 0:
            raise FrameError(f"frame at {time_s:.3f} s gave an empty point cloud")
        t0 = time.perf_counter()
        self.map.insert_point_cloud(out.points, out.origin)
        t1 = time.perf_counter()
        fld, stats = self.transform.refresh(centre, out.time)
        for k, v in (
            ("disparity", out.timings["disparity"] + out.timings["rectify"]),
            ("cloud", out.timings["cloud"]),
            ("insertion", t1 - t0),
            ("edt", stats.seconds),
        ):
            self.timings[k].append(v)
        self.frames += 1
        return fld


class PerceivedMapProvider:
    """Field provider flying the controller on the map built online, with no prior.

    Args:
        camera: renders stereo pairs from a body pose (``render`` and ``poses``).
        calibration: the camera's calibration.
        region: (lo, hi) corners of the mapped volume, m.
        params: camera rate, latency and the chain's settings.
        pose_source: when given, ``pose_source(t)`` returns the estimated body state (an object with
            ``position``, ``yaw``, ``pitch``, ``roll``) used to place the cloud in the world; the
            images are always taken from the plant's true pose.
    """

    def __init__(
        self,
        camera: StereoSource,
        calibration: StereoCalibration,
        region: tuple[ArrayLike, ArrayLike],
        params: PerceptionParams | None = None,
        pose_source: Callable[[float], Any] | None = None,
    ) -> None:
        self.camera = camera
        self.params = params or PerceptionParams()
        self.chain = MappingChain(calibration, region, self.params)
        self.pose_source = pose_source
        self.period = 1.0 / self.params.camera_rate_hz
        self.next_frame = 0.0
        self.field: DistanceField = MapDistanceField(
            np.full((1, 1, 1), np.inf, np.float32), region[0], self.chain.map.resolution, NO_MAP_STAMP
        )
        self._pending: deque[tuple[float, MapDistanceField]] = deque()
        self.dropped: list[tuple[float, str]] = []
        self.render_time: list[float] = []

    @property
    def map(self) -> OccupancyMap:
        return self.chain.map

    def update(self, t: float, plant: Any) -> DistanceField:
        if t + 1e-9 >= self.next_frame:
            self.next_frame += self.period * max(1, math.floor((t - self.next_frame) / self.period) + 1)
            self._frame(t, plant)
        while self._pending and self._pending[0][0] <= t + 1e-9:
            self.field = self._pending.popleft()[1]
        return self.field

    def _frame(self, t: float, plant: Any) -> None:
        try:
            truth = plant.true_state()
            t0 = time.perf_counter()
            frame = self.camera.render(truth.position, truth.yaw, truth.pitch, truth.roll, time=t)
            self.render_time.append(time.perf_counter() - t0)
            T_wc = frame.T_world_cam
            centre = truth.position
            if self.pose_source is not None:
                est = self.pose_source(t)
                T_wc, _ = self.camera.poses(est.position, est.yaw, est.pitch, est.roll)
                centre = est.position
            fld = self.chain.process(frame.left, frame.right, T_wc, frame.time, centre)
        except Exception as exc:  # a bad frame is data: counted, never raised into the loop
            self.dropped.append((t, f"{type(exc).__name__}: {exc}"))
            return
        self._pending.append((t + self.params.latency, fld))

    def stats(self) -> dict[str, Any]:
        """Frames processed and dropped, and per-stage times (ms, p50/p95), for the run's report."""
        out: dict[str, Any] = {"frames": self.chain.frames, "dropped": len(self.dropped)}
        if self.dropped:
            out["first_drop"] = self.dropped[0][1]
        total = None
        for k, v in self.chain.timings.items():
            a = np.asarray(v) * 1e3
            if a.size:
                out[f"{k}_p50_ms"] = float(np.percentile(a, 50))
                out[f"{k}_p95_ms"] = float(np.percentile(a, 95))
                total = a if total is None else total + a
        if total is not None:
            out["sum_p50_ms"] = float(np.percentile(total, 50))
            out["sum_p95_ms"] = float(np.percentile(total, 95))
        out["occupied_voxels"] = int(self.map.occupied().sum())
        out["observed_voxels"] = int(self.map.observed.sum())
        return out

    def plot(self, result: Any, out: Any) -> list[Any]:
        """The 3-D view of the map built, with the reference and flown trajectories (Figs. 6a, 8a)."""
        from .plots import plot_map_3d

        s = result.series
        flown = np.c_[s["x"], s["y"], s["z"]]
        path = plot_map_3d(
            self.map,
            result.scenario.trajectory.position,
            flown,
            out / "map3d.png",
            last_feasible=result.last_feasible_point,
            title=f"{result.scenario.name} - {result.config.law} law: map built online, no prior",
        )
        return [path]
