"""The on-board state estimator of section IV-B: IMU + stereo visual odometry + Kalman filter, on
sensor messages (:mod:`perception.messages`) only.

:class:`Estimator` is a state source of the on-board runtime (``feed(message)``, ``state(now)``):

1. an :class:`~perception.messages.AttitudeSample` (the autopilot's roll, pitch, yaw) is kept; an
   :class:`~perception.messages.ImuSample` (specific force) predicts the
   :class:`~perception.kalman.KalmanFilter` with the latest attitude;
2. a :class:`~perception.messages.StereoFrame`, when one is due at ``camera_rate_hz``, goes through
   the :class:`~perception.vo.StereoOdometry`; the body pose it gives is queued, to be delivered
   ``vo_latency`` seconds after the image's stamp (its processing and transport time); when the
   odometry starts a keyframe at the fused estimate (first image, after a loss), the filter is
   told where the odometry's frame was anchored;
3. at :meth:`Estimator.state` the queued poses whose time has come are applied at their image's
   stamp and the filter propagates again (the delay is compensated, not ignored), rejecting
   outliers by their Mahalanobis distance; the odometry's poses are relative (its frame drifts
   at each keyframe switch, and the filter carries that drift), so the absolute uncertainty grows
   with the distance flown;
4. a :class:`~perception.messages.RangeSample` of the downward telemeter is a height above the
   floor (tilt-compensated with the autopilot's attitude), gated like the poses: a crate or shelf
   under the MAV gives an outlier, not a wrong height;
5. the estimate is a :class:`~mpc_teleop.state.VehicleState` with the absolute position covariance
   trace, and ``healthy = False`` when no pose was accepted for ``vo_timeout`` seconds or the local
   position uncertainty (the covariance of the position in the odometry's frame, the frame the
   on-board map is built in) passed ``max_position_variance``: the controller then brakes the MAV
   to a stop.

The estimate's frame is the mission's world frame: the filter starts at the known initial pose
(the paper's inertial frame is the IMU frame at the initial position; here the trajectory is given
in the world frame and the vehicle's start in it is known). After that the estimator sees the
vehicle only through the messages; it never reads a simulator. Its true error (ATE, NEES) is the
simulator's evaluator's business (``hardware.sim.evaluator``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mpc_teleop.state import VehicleState, rotation

from .kalman import (
    EstimationError,
    HeightMeasurement,
    InertialInput,
    KalmanFilter,
    KalmanParams,
    KeyframeSwitch,
    PoseMeasurement,
    VoAnchor,
)
from .messages import AttitudeSample, FrameSchedule, ImuSample, RangeSample, StereoFrame
from .vo import StereoOdometry, VoParams, VoResult, invert

FloatArray = NDArray[np.float64]

VO_STATUS_CODES = {"none": 0, "keyframe": 1, "tracking": 2, "new keyframe": 3, "lost": 4, "outage": 5}


@dataclass(frozen=True)
class EstimatorParams:
    """How the estimator runs and when it declares itself lost."""

    camera_rate_hz: float = 15.0  # stereo image rate, Hz
    vo_latency: float = 0.06  # from image to pose available to the filter, s
    vo_timeout: float = 0.5  # no accepted pose for this long and the estimate is unhealthy, s
    max_position_variance: float = 0.09  # local position covariance trace above which unhealthy, m^2
    floor_height: float = 0.0  # z of the floor the telemeter ranges to, m
    vo_outages: tuple[tuple[float, float], ...] = ()  # camera blackouts [start, end), s (tests, what-ifs)

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "vo_outages":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise EstimationError(f"EstimatorParams.{f.name} = {value!r}: expected a finite number")
            if f.name == "floor_height":  # any height
                continue
            if value < 0 or (value == 0 and f.name != "vo_latency"):
                raise EstimationError(f"EstimatorParams.{f.name} = {value!r}: must be positive")
        for window in self.vo_outages:
            if len(window) != 2 or not window[0] <= window[1]:
                raise EstimationError(f"EstimatorParams.vo_outages: {window!r} is not a (start, end) pair")


def _yaw_of(r: FloatArray) -> float:
    return math.atan2(float(r[1, 0]), float(r[0, 0]))


class Estimator:
    """IMU + stereo VO + Kalman filter on sensor messages (see the module docstring).

    Args:
        initial: the vehicle's known initial pose (position, velocity, yaw, roll, pitch), at the
            first message.
        params: rates, latency and health thresholds.
        kalman: the filter's noise model.
        vo: the odometry's tuning (its camera matrix and baseline come with the first frame's
            calibration).
    """

    def __init__(
        self,
        initial: VehicleState,
        params: EstimatorParams | None = None,
        kalman: KalmanParams | None = None,
        vo: VoParams | None = None,
    ) -> None:
        self.initial = initial
        self.params = params or EstimatorParams()
        self.kalman_params = kalman or KalmanParams()
        if self.params.vo_latency >= self.kalman_params.history:
            raise EstimationError(
                f"vo_latency {self.params.vo_latency} s must be shorter than the filter's history "
                f"{self.kalman_params.history} s"
            )
        self.vo_params = vo
        self.vo: StereoOdometry | None = None
        self.body_to_camera = np.eye(4)
        self.filter: KalmanFilter | None = None
        self.frames = FrameSchedule(self.params.camera_rate_hz)
        self._pending: deque[tuple[float, PoseMeasurement | KeyframeSwitch]] = deque()
        self._keyframe_position: FloatArray | None = None  # the odometry's keyframe, its frame
        self._last_accept = 0.0
        self._attitude = (float(initial.roll), float(initial.pitch), 0.0)  # the autopilot's last
        self._has_attitude = False
        self._in_outage = False
        self._status = "none"
        self._log: dict[str, list[float]] = {k: [] for k in _LOG_KEYS}
        self.last_state: VehicleState | None = None
        self.vo_results: list[VoResult] = []
        self.corrections: list[Any] = []
        self.height_corrections: list[Any] = []

    # -- messages in ---------------------------------------------------------------------------------
    def feed(self, message: Any) -> None:
        """Take one sensor message; others are ignored. Never raises on sensor trouble."""
        if isinstance(message, AttitudeSample):
            self._attitude = (message.roll, message.pitch, message.yaw)
            self._has_attitude = True
        elif isinstance(message, ImuSample):
            kf = self._filter(message.time)
            if message.time > kf.time:
                kf.predict(InertialInput(message.time, message.specific_force, *self._attitude))
        elif isinstance(message, StereoFrame):
            self._status = self._camera_step(message, self._filter(message.stamp))
        elif isinstance(message, RangeSample):
            self._height_step(self._filter(message.time), message)

    def _filter(self, t: float) -> KalmanFilter:
        if self.filter is not None:
            return self.filter
        s = self.initial
        offset = math.remainder(float(s.yaw) - self._attitude[2], 2 * math.pi) if self._has_attitude else 0.0
        self.filter = KalmanFilter(self.kalman_params, t, s.position, s.velocity, offset)
        self._last_accept = t
        return self.filter

    def _camera_prior(self, kf: KalmanFilter, first: bool) -> tuple[FloatArray, VoAnchor]:
        """T_world_cam where a keyframe starts (the known initial pose, later the fused estimate),
        and the body pose it stands for, for the filter."""
        if first:
            s = self.initial
            roll, pitch, yaw, p = s.roll, s.pitch, s.yaw, np.asarray(s.position, dtype=float)
        else:
            roll, pitch, autopilot_yaw = self._attitude
            yaw, p = kf.yaw(autopilot_yaw), kf.position
        t_wb = np.eye(4)
        t_wb[:3, :3] = rotation(roll, pitch, yaw)
        t_wb[:3, 3] = p
        return t_wb @ self.body_to_camera, VoAnchor(
            kf.time, np.array(p, dtype=float), float(yaw), self._attitude[2]
        )

    def _outage(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.params.vo_outages)

    def _camera_step(self, frame: StereoFrame, kf: KalmanFilter) -> str:
        t = frame.stamp
        if not self.frames.due(t):
            return self._status
        self.frames.take(t)
        if self._outage(t):
            if not self._in_outage and self.vo is not None:
                self.vo.reset()
            self._in_outage = True
            return "outage"
        self._in_outage = False
        if self.vo is None:
            cal = frame.calibration
            self.vo = StereoOdometry(cal.K1, cal.baseline, self.vo_params)
            self.body_to_camera = frame.body_to_camera
        vo = self.vo
        first = vo.frames == 0
        prior, anchor = self._camera_prior(kf, first) if not vo.has_keyframe else (None, None)
        res = vo.process(frame.left, frame.right, t, prior)
        self.vo_results.append(res)
        if anchor is not None and res.status == "keyframe" and vo.has_keyframe:
            kf.anchor(anchor)
            self._keyframe_position = anchor.position
        if res.pose is not None:
            t_wb = res.pose @ invert(self.body_to_camera)
            z = PoseMeasurement(t, t_wb[:3, 3].copy(), _yaw_of(t_wb[:3, :3]), self._attitude[2])
            due = t + self.params.vo_latency
            self._pending.append((due, z))
            if res.status == "new keyframe":
                previous = z.position if self._keyframe_position is None else self._keyframe_position
                self._pending.append((due, KeyframeSwitch(t, float(np.linalg.norm(z.position - previous)))))
                self._keyframe_position = z.position
        return res.status

    def _height_step(self, kf: KalmanFilter, sample: RangeSample) -> None:
        roll, pitch, _ = self._attitude
        height = self.params.floor_height + float(sample.range) * math.cos(roll) * math.cos(pitch)
        self.height_corrections.append(kf.correct(HeightMeasurement(float(sample.time), height)))

    # -- the estimate out ----------------------------------------------------------------------------
    def state(self, now: float) -> VehicleState:
        """The estimate at ``now`` (s): never raises on sensor trouble, reports it as ``healthy``."""
        kf = self._filter(now)
        d2 = math.nan
        while self._pending and self._pending[0][0] <= now + 1e-9:
            _, z = self._pending.popleft()
            if isinstance(z, KeyframeSwitch):
                kf.keyframe(z)
                continue
            c = kf.correct(z)
            self.corrections.append(c)
            d2 = c.mahalanobis2
            if c.accepted:
                self._last_accept = max(self._last_accept, z.time)
        trace = kf.position_covariance_trace
        local = kf.local_position_covariance_trace
        lost = now - self._last_accept > self.params.vo_timeout
        healthy = not lost and local <= self.params.max_position_variance
        roll, pitch, yaw = self._attitude
        state = VehicleState(now, kf.position, kf.velocity, kf.yaw(yaw), roll, pitch, healthy, trace)
        std = np.sqrt(np.maximum(np.diag(kf.position_covariance), 0.0))
        row = (now, trace, local, *std, float(healthy), float(VO_STATUS_CODES.get(self._status, 0)), d2)
        for key, value in zip(_LOG_KEYS, row, strict=True):
            self._log[key].append(float(value))
        self._status = "none"
        self.last_state = state
        return state

    @property
    def position_covariance(self) -> FloatArray:
        """The filter's position covariance now, m^2 (3x3; identity before the first message)."""
        return self.filter.position_covariance if self.filter is not None else np.eye(3)

    # -- what it did ---------------------------------------------------------------------------------
    def series(self) -> dict[str, FloatArray]:
        """Per :meth:`state` call: time, absolute and local position covariance traces (m^2), the
        position std per axis (m), health, the VO status code of that period (:data:`VO_STATUS_CODES`) and
        the squared Mahalanobis distance of the pose delivered then (nan: none)."""
        return {k: np.asarray(v) for k, v in self._log.items()}

    def metrics(self) -> dict[str, Any]:
        """The estimator's own figures for ``summary.json``: the VO's counts and frame times, the
        outliers rejected, the time spent unhealthy, the covariance's largest and final size, the
        telemeter readings used and rejected. (Errors against the truth: the simulator's
        evaluator.)"""
        s = self.series()
        dt = float(np.median(np.diff(s["t"]))) if len(s["t"]) > 1 else 0.0
        times = np.array([r.frame_time for r in self.vo_results if r.status != "keyframe" or r.ok]) * 1e3
        heights = self.height_corrections
        vo = self.vo
        return {
            "vo_frames": vo.frames if vo is not None else 0,
            "vo_keyframes": vo.keyframes if vo is not None else 0,
            "vo_lost": vo.lost if vo is not None else 0,
            "vo_frame_time_p50_ms": float(np.percentile(times, 50)) if times.size else math.nan,
            "vo_frame_time_p95_ms": float(np.percentile(times, 95)) if times.size else math.nan,
            "vo_rejected": sum(1 for c in self.corrections if not c.accepted),
            "estimate_unhealthy_s": float(np.sum(s["healthy"] < 0.5) * dt),
            "position_covariance_trace_max_m2": float(np.max(s["covariance_trace"])) if dt else math.nan,
            "position_std_final_m": float(np.sqrt(s["covariance_trace"][-1])) if len(s["t"]) else math.nan,
            "local_covariance_trace_max_m2": float(np.max(s["local_covariance_trace"])) if dt else math.nan,
            "height_readings": len(heights),
            "height_rejected": sum(1 for c in heights if not c.accepted),
        }


_LOG_KEYS = (
    "t",
    "covariance_trace",
    "local_covariance_trace",
    "std_x",
    "std_y",
    "std_z",
    "healthy",
    "vo_status",
    "mahalanobis2",
)
