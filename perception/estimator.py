"""The on-board state estimator of section IV-B, as the simulator's state provider.

At every 100 Hz control step :meth:`EstimatedStateProvider.update`:

1. reads the autopilot's IMU stream (specific force, roll, pitch, yaw) and predicts the
   :class:`~perception.kalman.KalmanFilter` with it;
2. when an image is due (``camera_rate_hz``), renders the stereo pair, runs the
   :class:`~perception.vo.StereoOdometry` on it and queues the body pose it gives, to be delivered
   ``vo_latency`` seconds later (the image's processing and transport time); when the odometry
   starts a keyframe at the fused estimate (first image, after a loss), the filter is told where
   the odometry's frame was anchored;
3. delivers the queued poses whose time has come: the filter applies each at its image's stamp and
   propagates again (the delay is compensated, not ignored), rejecting outliers by their
   Mahalanobis distance; the odometry's poses are relative (its frame drifts at each keyframe
   switch, and the filter carries that drift), so the absolute uncertainty grows with the
   distance flown;
4. reads the downward telemeter, when there is one, as a height above the floor (its range
   tilt-compensated with the autopilot's attitude), gated like the poses: a crate or shelf under
   the MAV gives an outlier, not a wrong height;
5. returns the estimate as a :class:`~mpc_teleop.state.VehicleState` with the absolute position
   covariance trace, and ``healthy = False`` when no pose was accepted for ``vo_timeout`` seconds
   or the local position uncertainty (the covariance of the position in the odometry's frame,
   which is the frame the on-board map is built in) passed ``max_position_variance``: the
   controller then brakes the MAV to a stop.

The frame of the estimate is the world frame of the mission: the filter starts at the known first
pose of the MAV (the paper's inertial frame is the IMU frame at the initial position; here the
trajectory is given in the world frame and the MAV is placed at its start). After that the
estimator sees the vehicle only through its sensors (the IMU and the cameras); the plant's true
state is read only to render the images and, in :meth:`EstimatedStateProvider.metrics`, to score
the estimate.

The sensors come in through the constructor (any objects with the simulated IMU's ``measure`` and
the stereo camera's ``render`` and ``poses``); :meth:`EstimatedStateProvider.simulated` builds the
simulator's.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields
from typing import Any, Protocol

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
from .sensors import StereoSource
from .vo import StereoOdometry, VoParams, VoResult, invert

FloatArray = NDArray[np.float64]

VO_STATUS_CODES = {"none": 0, "keyframe": 1, "tracking": 2, "new keyframe": 3, "lost": 4, "outage": 5}


class InertialSensor(Protocol):
    """The autopilot's inertial stream (``hardware.sim.imu.Imu`` in the simulator)."""

    def measure(self, plant: Any) -> Any: ...


class RangeSensor(Protocol):
    """The downward telemeter (``hardware.sim.rangefinder.Rangefinder`` in the simulator): a reading
    with ``time`` and ``range`` (m, along the body's -z axis), or None."""

    def measure(self, plant: Any) -> Any: ...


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


class EstimatedStateProvider:
    """IMU + stereo VO + Kalman filter, behind the simulator's StateProvider protocol.

    Args:
        imu: the inertial stream.
        camera: the stereo camera (its ``poses`` at the body origin give the rig's mounting).
        K: camera matrix of the rectified images, px.
        baseline: stereo baseline, m.
        params: rates, latency and health thresholds.
        kalman: the filter's noise model.
        vo: the odometry's tuning.
        rangefinder: the downward telemeter (None: no height reference).
    """

    def __init__(
        self,
        imu: InertialSensor,
        camera: StereoSource,
        K: FloatArray,
        baseline: float,
        params: EstimatorParams | None = None,
        kalman: KalmanParams | None = None,
        vo: VoParams | None = None,
        rangefinder: RangeSensor | None = None,
    ) -> None:
        self.imu = imu
        self.rangefinder = rangefinder
        self.camera = camera
        self.params = params or EstimatorParams()
        self.kalman_params = kalman or KalmanParams()
        if self.params.vo_latency >= self.kalman_params.history:
            raise EstimationError(
                f"vo_latency {self.params.vo_latency} s must be shorter than the filter's history "
                f"{self.kalman_params.history} s"
            )
        self.vo = StereoOdometry(K, baseline, vo)
        self.body_to_camera = np.asarray(camera.poses(np.zeros(3), 0.0, 0.0, 0.0)[0], dtype=float)
        self.filter: KalmanFilter | None = None
        self._pending: deque[tuple[float, PoseMeasurement | KeyframeSwitch]] = deque()
        self._keyframe_position: FloatArray | None = None  # the odometry's keyframe, its frame
        self._next_frame = 0.0
        self._last_accept = 0.0
        self._attitude = (0.0, 0.0, 0.0)  # the autopilot's last roll, pitch, yaw
        self._in_outage = False
        self._log: dict[str, list[float]] = {k: [] for k in _LOG_KEYS}
        self.last_state: VehicleState | None = None
        self.vo_results: list[VoResult] = []
        self.corrections: list[Any] = []
        self.height_corrections: list[Any] = []

    @classmethod
    def simulated(
        cls,
        world: Any,
        seed: int = 0,
        image_scale: float = 2.0,
        params: EstimatorParams | None = None,
        kalman: KalmanParams | None = None,
        vo: VoParams | None = None,
        imu_params: Any = None,
        rangefinder: bool = True,
    ) -> EstimatedStateProvider:
        """The simulator's sensors over ``world``: its IMU and its stereo rig, with images
        ``image_scale`` times smaller per side than the 640x480 rig (same field of view). The
        default 2 (320x240) is for flying whole missions: the ray-cast renderer, not the odometry,
        dominates the cost of a simulated frame at full size. ``rangefinder`` adds the downward
        telemeter."""
        from hardware.sim.camera import StereoCamera, StereoRig
        from hardware.sim.imu import Imu
        from hardware.sim.rangefinder import Rangefinder

        rig = StereoRig() if image_scale == 1.0 else StereoRig().scaled(image_scale)
        camera = StereoCamera(world, rig, seed=seed)
        ranger = Rangefinder(world, seed=seed + 2) if rangefinder else None
        return cls(Imu(imu_params, seed=seed + 1), camera, rig.K, rig.baseline, params, kalman, vo, ranger)

    # -- the loop ------------------------------------------------------------------------------------
    def _start(self, t: float, plant: Any, autopilot_yaw: float) -> KalmanFilter:
        truth = plant.true_state()
        offset = math.remainder(float(truth.yaw) - autopilot_yaw, 2 * math.pi)
        kf = KalmanFilter(self.kalman_params, t, truth.position, truth.velocity, offset)
        self.filter = kf
        self._last_accept = t
        self._next_frame = t
        return kf

    def _camera_prior(self, kf: KalmanFilter, first: bool, plant: Any) -> tuple[FloatArray, VoAnchor]:
        """T_world_cam where a keyframe starts (the known start pose, later the fused estimate),
        and the body pose it stands for, for the filter."""
        if first:
            truth = plant.true_state()
            roll, pitch, yaw, p = truth.roll, truth.pitch, truth.yaw, truth.position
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

    def _camera_step(self, t: float, kf: KalmanFilter, plant: Any) -> str:
        if t + 1e-9 < self._next_frame:
            return "none"
        self._next_frame += 1.0 / self.params.camera_rate_hz
        if self._outage(t):
            if not self._in_outage:
                self.vo.reset()
                self._in_outage = True
            return "outage"
        self._in_outage = False
        first = self.vo.frames == 0
        prior, anchor = self._camera_prior(kf, first, plant) if not self.vo.has_keyframe else (None, None)
        frame = self.camera.render(plant.position, plant.yaw, plant.pitch, plant.roll, t)
        res = self.vo.process(frame.left, frame.right, t, prior)
        self.vo_results.append(res)
        if anchor is not None and res.status == "keyframe" and self.vo.has_keyframe:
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

    def update(self, t: float, plant: Any) -> VehicleState:
        """The estimate at ``t`` (s): never raises on sensor trouble, reports it as ``healthy``."""
        sample = self.imu.measure(plant)
        if sample is not None:
            self._attitude = (sample.roll, sample.pitch, sample.yaw)
        kf = self.filter if self.filter is not None else self._start(t, plant, self._attitude[2])
        if sample is not None:
            if sample.time > kf.time:
                kf.predict(InertialInput(sample.time, sample.specific_force, *self._attitude))
        status = self._camera_step(t, kf, plant)
        self._height_step(kf, plant)
        d2 = math.nan
        while self._pending and self._pending[0][0] <= t + 1e-9:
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
        lost = t - self._last_accept > self.params.vo_timeout
        healthy = not lost and local <= self.params.max_position_variance
        roll, pitch, yaw = self._attitude
        state = VehicleState(t, kf.position, kf.velocity, kf.yaw(yaw), roll, pitch, healthy, trace)
        truth = plant.true_state()
        cov = kf.position_covariance
        err = state.position - truth.position
        try:
            nees = float(err @ np.linalg.solve(cov, err))
        except np.linalg.LinAlgError:
            nees = math.nan
        row = (
            t,
            *state.position,
            *truth.position,
            *state.velocity,
            *truth.velocity,
            state.yaw,
            truth.yaw,
            trace,
            local,
            *np.sqrt(np.maximum(np.diag(cov), 0.0)),
            nees,
            float(healthy),
            float(VO_STATUS_CODES.get(status, 0)),
            d2,
        )
        for key, value in zip(_LOG_KEYS, row, strict=True):
            self._log[key].append(float(value))
        self.last_state = state
        return state

    def _height_step(self, kf: KalmanFilter, plant: Any) -> None:
        if self.rangefinder is None:
            return
        sample = self.rangefinder.measure(plant)
        if sample is None:
            return
        roll, pitch, _ = self._attitude
        height = self.params.floor_height + float(sample.range) * math.cos(roll) * math.cos(pitch)
        self.height_corrections.append(kf.correct(HeightMeasurement(float(sample.time), height)))

    def pose_at(self, t: float) -> VehicleState | None:
        """The latest estimate (at or before ``t``): a pose source for the online mapping, which
        places its clouds with the estimated pose as on the vehicle."""
        return self.last_state

    # -- scoring -------------------------------------------------------------------------------------
    def series(self) -> dict[str, FloatArray]:
        """Per-step log: estimate and truth (position, velocity, yaw), absolute and local position
        covariance traces, the position std per axis, the NEES (e^T P_pos^-1 e of the true error),
        health, VO status code (:data:`VO_STATUS_CODES`) and the squared Mahalanobis distance of the
        pose delivered at that step (nan: none)."""
        return {k: np.asarray(v) for k, v in self._log.items()}

    def metrics(self) -> dict[str, Any]:
        """Figures for ``summary.json``.

        ``ate_rmse_m``: RMS of the position error over the flight (no alignment: the estimate is
        in the mission's frame). ``drift_percent``: final position error over the distance flown,
        in %. Also the largest and final errors, the distance flown, the yaw error, the VO's
        counts and frame times, the outliers rejected and the time spent unhealthy, and how honest
        the filter's covariance is: ``within_3sigma_percent`` (share of per-axis errors inside +-3
        std, 99.7 for a consistent filter) and ``nees_mean`` (3 for a consistent filter; much
        larger is overconfident).
        """
        s = self.series()
        if len(s["t"]) == 0:
            return {"ate_rmse_m": math.nan, "drift_percent": math.nan}
        est = np.column_stack([s["est_x"], s["est_y"], s["est_z"]])
        true = np.column_stack([s["x"], s["y"], s["z"]])
        err = np.linalg.norm(est - true, axis=1)
        flown = float(np.sum(np.linalg.norm(np.diff(true, axis=0), axis=1)))
        yaw_err = np.abs(np.remainder(s["est_yaw"] - s["yaw"] + np.pi, 2 * np.pi) - np.pi)
        dt = float(np.median(np.diff(s["t"]))) if len(s["t"]) > 1 else 0.0
        times = np.array([r.frame_time for r in self.vo_results if r.status != "keyframe" or r.ok]) * 1e3
        rejected = sum(1 for c in self.corrections if not c.accepted)
        axes_err = np.abs(est - true)
        std = np.column_stack([s["std_x"], s["std_y"], s["std_z"]])
        heights = self.height_corrections
        return {
            "ate_rmse_m": float(np.sqrt(np.mean(err**2))),
            "drift_percent": float(100.0 * err[-1] / flown) if flown > 1e-6 else 0.0,
            "position_error_max_m": float(np.max(err)),
            "position_error_final_m": float(err[-1]),
            "distance_flown_m": flown,
            "yaw_error_rms_deg": float(np.degrees(np.sqrt(np.mean(yaw_err**2)))),
            "vo_frames": self.vo.frames,
            "vo_keyframes": self.vo.keyframes,
            "vo_lost": self.vo.lost,
            "vo_frame_time_p50_ms": float(np.percentile(times, 50)) if times.size else math.nan,
            "vo_frame_time_p95_ms": float(np.percentile(times, 95)) if times.size else math.nan,
            "vo_rejected": rejected,
            "estimate_unhealthy_s": float(np.sum(s["healthy"] < 0.5) * dt),
            "position_covariance_trace_max_m2": float(np.max(s["covariance_trace"])),
            "position_std_final_m": float(np.sqrt(s["covariance_trace"][-1])),
            "local_covariance_trace_max_m2": float(np.max(s["local_covariance_trace"])),
            "within_3sigma_percent": float(100.0 * np.mean(axes_err <= 3.0 * std)),
            "nees_mean": float(np.nanmean(s["nees"])),
            "height_readings": len(heights),
            "height_rejected": sum(1 for c in heights if not c.accepted),
        }


_LOG_KEYS = (
    "t",
    "est_x",
    "est_y",
    "est_z",
    "x",
    "y",
    "z",
    "est_vx",
    "est_vy",
    "est_vz",
    "vx",
    "vy",
    "vz",
    "est_yaw",
    "yaw",
    "covariance_trace",
    "local_covariance_trace",
    "std_x",
    "std_y",
    "std_z",
    "nees",
    "healthy",
    "vo_status",
    "mahalanobis2",
)
