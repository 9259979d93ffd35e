"""The on-board mapping chain in the loop: stereo pair -> point cloud -> occupancy map -> EDT.

:class:`PerceivedMap` is a map source of the on-board runtime (``feed(message, state)``,
``field(now)``): of the :class:`~perception.messages.StereoFrame` messages it takes one per period
of its own rate, computes the disparity and the world point cloud with the vehicle's state at the
image time (the state the loop flies on: the autopilot's pose or the on-board estimate), inserts it
in the occupancy map and refreshes the windowed EDT. Between frames the controller keeps reading
the last field; its ``stamp`` is the time of the newest image, so a camera or a mapping chain that
stops makes the controller slow down and stop (``max_map_age``).

A bad frame (wrong size or type, non-finite pose, a time not after the last, an empty cloud) is
counted as dropped with its reason; it never raises into the control loop.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc_teleop.field import DistanceField
from mpc_teleop.state import VehicleState, rotation

from .errors import FrameError, PerceptionError
from .mapping import MapDistanceField, MapDistanceTransform, MappingParams
from .messages import FrameSchedule, StereoFrame
from .occupancy import OccupancyMap, OccupancyParams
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
        self,
        left: np.ndarray,
        right: np.ndarray,
        T_world_cam: FloatArray,
        time_s: float,
        centre: ArrayLike,
        stereo: StereoProcessor | None = None,
    ) -> MapDistanceField:
        """One frame in, the refreshed field out (raises :class:`PerceptionError` on a bad frame).
        ``stereo``: the processor of another pair of the rig (default the chain's own)."""
        out = (stereo or self.stereo).process(left, right, T_world_cam, time_s)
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


class PerceivedMap:
    """Map source flying the controller on the map built online, with no prior.

    Args:
        region: (lo, hi) corners of the mapped volume, m.
        params: the frame rate, latency and the chain's settings (the calibration comes with the
            first frame).
    """

    def __init__(self, region: tuple[ArrayLike, ArrayLike], params: PerceptionParams | None = None) -> None:
        self.params = params or PerceptionParams()
        self.region = region
        self.chain: MappingChain | None = None
        self.frames = FrameSchedule(self.params.camera_rate_hz)
        self.current: DistanceField = MapDistanceField(
            np.full((1, 1, 1), np.inf, np.float32), region[0], self.params.occupancy.resolution, NO_MAP_STAMP
        )
        self._pending: deque[tuple[float, MapDistanceField]] = deque()
        self.dropped: list[tuple[float, str]] = []
        self._taken_stamp = math.nan  # stamp of the last period taken: the rig's other pairs share it
        self._pairs: dict[bytes, StereoProcessor | None] = {}  # per mount (None: the chain's own)

    @property
    def map(self) -> OccupancyMap:
        if self.chain is None:
            raise PerceptionError("no map yet: no stereo frame was processed")
        return self.chain.map

    def feed(self, message: object, state: VehicleState | None) -> None:
        """Take a stereo frame when one is due, placed with ``state`` (the pose at its stamp), and
        every other frame of that stamp (the rig's other pairs, told apart by their mounts, each
        with its own stereo processor, fused into the one map)."""
        if not isinstance(message, StereoFrame):
            return
        if message.stamp != self._taken_stamp:
            if not self.frames.due(message.stamp):
                return
            self.frames.take(message.stamp)
            self._taken_stamp = message.stamp
        try:
            if state is None:
                raise FrameError(f"frame at {message.stamp:.3f} s: no vehicle pose to place it with")
            if self.chain is None:
                self.chain = MappingChain(message.calibration, self.region, self.params)
            mount = np.asarray(message.body_to_camera, dtype=float).tobytes()
            if mount not in self._pairs:
                first = not self._pairs
                self._pairs[mount] = (
                    None if first else StereoProcessor(message.calibration, self.params.stereo)
                )
            r = rotation(state.roll, state.pitch, state.yaw)
            T_wc = message.camera_pose(np.asarray(state.position, dtype=float), r)
            fld = self.chain.process(
                message.left, message.right, T_wc, message.stamp, state.position, self._pairs[mount]
            )
        except Exception as exc:  # a bad frame is data: counted, never raised into the loop
            self.dropped.append((message.stamp, f"{type(exc).__name__}: {exc}"))
            return
        if self._pending and self._pending[-1][0] == message.stamp + self.params.latency:
            self._pending.pop()  # the field with this stamp's earlier pairs: this one has them all
        self._pending.append((message.stamp + self.params.latency, fld))

    def field(self, now: float) -> DistanceField:
        """The newest field whose latency has passed by ``now`` (s)."""
        while self._pending and self._pending[0][0] <= now + 1e-9:
            self.current = self._pending.popleft()[1]
        return self.current

    def stats(self) -> dict[str, Any]:
        """Frames processed and dropped, and per-stage times (ms, p50/p95), for the run's report."""
        chain = self.chain
        out: dict[str, Any] = {
            "frames": chain.frames if chain is not None else 0,
            "dropped": len(self.dropped),
        }
        if self.dropped:
            out["first_drop"] = self.dropped[0][1]
        if chain is None:
            return out
        total = None
        for k, v in chain.timings.items():
            a = np.asarray(v) * 1e3
            if a.size:
                out[f"{k}_p50_ms"] = float(np.percentile(a, 50))
                out[f"{k}_p95_ms"] = float(np.percentile(a, 95))
                total = a if total is None else total + a
        if total is not None:
            out["sum_p50_ms"] = float(np.percentile(total, 50))
            out["sum_p95_ms"] = float(np.percentile(total, 95))
        out["occupied_voxels"] = int(chain.map.occupied().sum())
        out["observed_voxels"] = int(chain.map.observed.sum())
        return out

    def plot(self, result: Any, out: Any) -> list[Any]:
        """The 3-D view of the map built, with the reference and flown trajectories (Figs. 6a, 8a)."""
        from .plots import plot_map_3d

        if self.chain is None:
            return []
        s = result.series
        flown = np.c_[s["x"], s["y"], s["z"]]
        path = plot_map_3d(
            self.chain.map,
            result.scenario.trajectory.position,
            flown,
            out / "map3d.png",
            last_feasible=result.last_feasible_point,
            title=f"{result.scenario.name} - {result.config.law} law: map built online, no prior",
        )
        return [path]
