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
from .ray_kernel import carve_kernel
from .stereo import StereoCalibration, StereoParams, StereoProcessor
from .surface_kernel import add_kernel, gather_kernel, refine_kernel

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
        # seconds per map update (every pair of one stamp and the one EDT refresh), by stamp
        self.update_seconds: dict[float, float] = {}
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
        self.insert(left, right, T_world_cam, time_s, stereo)
        return self.refresh(centre, time_s)

    def insert(
        self,
        left: np.ndarray,
        right: np.ndarray,
        T_world_cam: FloatArray,
        time_s: float,
        stereo: StereoProcessor | None = None,
    ) -> None:
        """One frame's disparity and point cloud into the occupancy map, without the EDT refresh
        (several pairs of one instant are inserted, then the field refreshed once)."""
        out = (stereo or self.stereo).process(left, right, T_world_cam, time_s)
        if len(out.points) == 0:
            raise FrameError(f"frame at {time_s:.3f} s gave an empty point cloud")
        t0 = time.perf_counter()
        self.map.insert_point_cloud(out.points, out.origin)
        t1 = time.perf_counter()
        for k, v in (
            ("disparity", out.timings["disparity"] + out.timings["rectify"]),
            ("cloud", out.timings["cloud"]),
            ("insertion", t1 - t0),
        ):
            self.timings[k].append(v)
            self.update_seconds[time_s] = self.update_seconds.get(time_s, 0.0) + v
        self.frames += 1

    def refresh(self, centre: ArrayLike, time_s: float) -> MapDistanceField:
        """The windowed EDT around ``centre`` over everything inserted so far, stamped ``time_s``."""
        fld, stats = self.transform.refresh(centre, time_s)
        self.timings["edt"].append(stats.seconds)
        self.update_seconds[time_s] = self.update_seconds.get(time_s, 0.0) + stats.seconds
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
        # the stamp whose pairs are in the occupancy map but not yet in a field, and its centre:
        # the EDT is refreshed once per stamp, when its field is due or the next stamp begins
        self._unrefreshed: tuple[float, FloatArray] | None = None
        # the map's compiled kernels loaded (or compiled) now, before the loop, not at its first frame
        for load in (carve_kernel, gather_kernel, add_kernel, refine_kernel):
            load()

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
            self._refresh_pending()  # the field of the stamp before holds its own pairs only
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
            self.chain.insert(message.left, message.right, T_wc, message.stamp, self._pairs[mount])
        except Exception as exc:  # a bad frame is data: counted, never raised into the loop
            self.dropped.append((message.stamp, f"{type(exc).__name__}: {exc}"))
            return
        self._unrefreshed = (message.stamp, np.array(state.position, dtype=float))

    def _refresh_pending(self) -> None:
        """The EDT over the pairs inserted at the last stamp, queued as that stamp's field."""
        if self._unrefreshed is None or self.chain is None:
            return
        stamp, centre = self._unrefreshed
        self._unrefreshed = None
        try:
            fld = self.chain.refresh(centre, stamp)
        except Exception as exc:  # as a bad frame: counted, never raised into the loop
            self.dropped.append((stamp, f"{type(exc).__name__}: {exc}"))
            return
        self._pending.append((stamp + self.params.latency, fld))

    def field(self, now: float) -> DistanceField:
        """The newest field whose latency has passed by ``now`` (s)."""
        if self._unrefreshed is not None and self._unrefreshed[0] + self.params.latency <= now + 1e-9:
            self._refresh_pending()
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
        for k, v in chain.timings.items():
            a = np.asarray(v) * 1e3
            if a.size:
                out[f"{k}_p50_ms"] = float(np.percentile(a, 50))
                out[f"{k}_p95_ms"] = float(np.percentile(a, 95))
        if chain.update_seconds:  # per map update: every pair of one stamp and its one EDT
            total = np.fromiter(chain.update_seconds.values(), dtype=float) * 1e3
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
