"""Keyframe-based stereo visual odometry (the role of eVO in section IV-B), with OpenCV.

A keyframe holds corners detected in its left image, each matched in the right image along the
rectified epipolar line (pyramidal Lucas-Kanade started at the same pixel, kept when the rows agree
and the disparity is positive) and triangulated: Z = f B / d, X = (u - c_x) Z / f,
Y = (v - c_y) Z / f, in the keyframe's camera frame. Every following left image tracks those
corners from the previous image (Lucas-Kanade, forward-backward checked); the pose of the image
relative to the keyframe comes from PnP with RANSAC on the keyframe's 3-D points, started from the
previous pose. Outliers are dropped from the tracks. A new keyframe is taken at the current pose
when too few points remain or the camera moved or turned too far from the keyframe; tracking is
lost when PnP fails or keeps too few inliers, and the next image starts a keyframe at the pose the
caller gives (the fused estimate).

Poses are 4x4 homogeneous transforms T_world_cam in OpenCV camera axes (x right, y down, z forward).
Drift accumulates only at keyframe switches, as in eVO.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields
from typing import TypedDict

import cv2
import numpy as np
from cv2.typing import MatLike
from numpy.typing import NDArray

from .errors import CalibrationError, FrameError

FloatArray = NDArray[np.float64]
Float32Array = NDArray[np.float32]


class _LkArgs(TypedDict):
    """Keyword arguments of ``cv2.calcOpticalFlowPyrLK`` shared by every call."""

    winSize: tuple[int, int]
    maxLevel: int
    criteria: tuple[int, int, float]


@dataclass(frozen=True)
class VoParams:
    """Tuning of the odometry (defaults for 640x480 images of a ~100 degree stereo rig)."""

    max_features: int = 300  # corners detected per keyframe
    feature_quality: float = 0.01  # Shi-Tomasi quality level, relative to the best corner
    min_feature_distance: float = 15.0  # px between corners
    border: int = 12  # px of image border without corners
    lk_window: int = 21  # Lucas-Kanade window, px
    lk_levels: int = 4  # pyramid levels (large stereo disparities need them)
    stereo_row_tolerance: float = 1.0  # |v_left - v_right| of a stereo match, px
    min_disparity: float = 1.0  # px (farther points are too uncertain)
    max_depth: float = 25.0  # m
    forward_backward: float = 1.0  # px, forward-backward tracking check
    ransac_reprojection: float = 2.0  # px
    ransac_iterations: int = 100
    ransac_confidence: float = 0.99
    min_inliers: int = 20  # fewer and tracking is lost
    keyframe_min_points: int = 80  # fewer tracked inliers and a new keyframe is taken
    keyframe_min_ratio: float = 0.4  # of the keyframe's points still tracked, else a new keyframe
    keyframe_max_distance: float = 1.5  # m from the keyframe, else a new keyframe
    keyframe_max_rotation: float = 0.5  # rad from the keyframe, else a new keyframe
    max_step: float = 0.5  # m between two images: a larger jump is a failure

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise CalibrationError(f"VoParams.{f.name} = {value!r}: expected a finite number")
            if value < 0 or (value == 0 and f.name not in ("border",)):
                raise CalibrationError(f"VoParams.{f.name} = {value!r}: must be positive")
        if self.min_inliers < 6:
            raise CalibrationError(f"VoParams.min_inliers = {self.min_inliers}: PnP needs at least 6")
        if self.keyframe_min_ratio > 1:
            raise CalibrationError(f"VoParams.keyframe_min_ratio = {self.keyframe_min_ratio}: at most 1")


@dataclass(frozen=True)
class VoResult:
    """What one image gave.

    Attributes:
        time: the image's time, s.
        status: "keyframe" (a keyframe was started at the given pose: no measurement),
            "tracking", "new keyframe" (tracked, then a keyframe taken here), "lost".
        pose: T_world_cam (4x4) when tracked, else None.
        inliers: PnP inliers (or stereo points of a fresh keyframe).
        tracked: corners tracked into this image before PnP.
        reason: why tracking was lost ("" otherwise).
        frame_time: processing time of this image, s (wall clock).
    """

    time: float
    status: str
    pose: FloatArray | None
    inliers: int
    tracked: int
    reason: str = ""
    frame_time: float = 0.0

    @property
    def ok(self) -> bool:
        """A pose was measured."""
        return self.pose is not None


def invert(t: FloatArray) -> FloatArray:
    """Inverse of a rigid 4x4 transform."""
    r, p = t[:3, :3], t[:3, 3]
    out = np.eye(4)
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ p
    return out


def _rt_to_matrix(rvec: MatLike, tvec: MatLike) -> FloatArray:
    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(rvec)[0]
    t[:3, 3] = np.asarray(tvec, dtype=float).reshape(3)
    return t


def rotation_angle(r: FloatArray) -> float:
    """Angle of a rotation matrix, rad."""
    return float(math.acos(max(-1.0, min(1.0, (float(np.trace(r)) - 1.0) / 2.0))))


class StereoOdometry:
    """The odometry. Feed it images in time order with :meth:`process`.

    Args:
        K: camera matrix (3x3) of the rectified left image, px.
        baseline: stereo baseline B, m.
        params: tuning.
    """

    def __init__(self, K: FloatArray, baseline: float, params: VoParams | None = None) -> None:
        k = np.asarray(K, dtype=float)
        if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise CalibrationError(f"K must be a 3x3 camera matrix with positive focal lengths, got {K!r}")
        if not (math.isfinite(baseline) and baseline > 0):
            raise CalibrationError(f"baseline must be positive, got {baseline!r} m")
        self.K = k
        self.baseline = float(baseline)
        self.params = params or VoParams()
        p = self.params
        self._lk: _LkArgs = {
            "winSize": (p.lk_window, p.lk_window),
            "maxLevel": p.lk_levels,
            "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
        }
        self.frames = 0
        self.keyframes = 0
        self.lost = 0
        self._last_time = -math.inf
        self.reset()

    def reset(self) -> None:
        """Forget the keyframe: the next image starts a new one at the pose it is given."""
        self._kf_pose: FloatArray | None = None
        self._kf_points: Float32Array = np.zeros((0, 3), np.float32)
        self._kf_count = 0
        self._prev: NDArray[np.uint8] | None = None
        self._prev_pts: Float32Array = np.zeros((0, 1, 2), np.float32)
        self._rel: FloatArray = np.eye(4)  # T_cam_kf of the last image
        self.pose: FloatArray | None = None  # T_world_cam of the last image

    @property
    def has_keyframe(self) -> bool:
        return self._kf_pose is not None

    def _check(self, left: NDArray[np.uint8], right: NDArray[np.uint8], stamp: float) -> None:
        for name, img in (("left", left), ("right", right)):
            if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 2:
                raise FrameError(
                    f"{name} image must be a 2-D uint8 array, got {getattr(img, 'dtype', img)!r}"
                )
        if left.shape != right.shape:
            raise FrameError(f"left and right images differ in size: {left.shape} vs {right.shape}")
        if not stamp > self._last_time:
            raise FrameError(f"image at {stamp} s is not after the previous one at {self._last_time} s")

    def stereo_points(
        self, left: NDArray[np.uint8], right: NDArray[np.uint8]
    ) -> tuple[Float32Array, Float32Array]:
        """Corners of ``left`` with their 3-D points (keyframe camera frame): (N,1,2) px, (N,3) m."""
        p = self.params
        h, w = left.shape
        mask = np.zeros_like(left)
        mask[p.border : h - p.border, p.border : w - p.border] = 255
        corners = cv2.goodFeaturesToTrack(
            left, p.max_features, p.feature_quality, p.min_feature_distance, mask=mask, blockSize=7
        )
        if corners is None:
            return np.zeros((0, 1, 2), np.float32), np.zeros((0, 3), np.float32)
        corners = corners.astype(np.float32)
        matched, status, _ = cv2.calcOpticalFlowPyrLK(left, right, corners, None, **self._lk)
        ok = status.reshape(-1) == 1
        d = corners[:, 0, 0] - matched[:, 0, 0]
        dv = np.abs(corners[:, 0, 1] - matched[:, 0, 1])
        ok &= (dv <= p.stereo_row_tolerance) & (d >= p.min_disparity)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            z = fx * self.baseline / d
        ok &= np.isfinite(z) & (z <= p.max_depth)
        uv = corners[ok, 0, :].astype(float)
        z = z[ok]
        pts = np.column_stack([(uv[:, 0] - cx) * z / fx, (uv[:, 1] - cy) * z / fy, z])
        return corners[ok], pts.astype(np.float32)

    def _start_keyframe(self, left: NDArray[np.uint8], right: NDArray[np.uint8], pose: FloatArray) -> int:
        pts2d, pts3d = self.stereo_points(left, right)
        self._kf_pose = np.asarray(pose, dtype=float).copy()
        self._kf_points = pts3d
        self._kf_count = len(pts3d)
        self._prev = left
        self._prev_pts = pts2d
        self._rel = np.eye(4)
        self.pose = self._kf_pose.copy()
        self.keyframes += 1
        return len(pts3d)

    def _lose(self, stamp: float, tracked: int, inliers: int, why: str, t0: float) -> VoResult:
        self.lost += 1
        self.reset()
        return VoResult(stamp, "lost", None, inliers, tracked, why, time.perf_counter() - t0)

    def process(
        self,
        left: NDArray[np.uint8],
        right: NDArray[np.uint8],
        stamp: float,
        prior: FloatArray | None = None,
    ) -> VoResult:
        """Process one rectified stereo pair taken at ``stamp`` (s).

        Args:
            left: left image, uint8 grey.
            right: right image, uint8 grey, same size.
            stamp: its time, s (strictly increasing).
            prior: T_world_cam to start a keyframe at when there is none (first image, after a
                loss); identity when None.

        Raises:
            FrameError: an image of the wrong type or size, or out of order. Tracking failures are
                not errors: they come back as status "lost".
        """
        t0 = time.perf_counter()
        self._check(left, right, stamp)
        self._last_time = stamp
        self.frames += 1
        p = self.params
        if self._kf_pose is None:
            n = self._start_keyframe(left, right, np.eye(4) if prior is None else prior)
            if n < p.min_inliers:
                self.reset()
                self.lost += 1
                return VoResult(stamp, "lost", None, n, 0, "too few stereo points", time.perf_counter() - t0)
            return VoResult(stamp, "keyframe", None, n, n, "", time.perf_counter() - t0)
        kf_pose = self._kf_pose
        prev_img = self._prev
        if prev_img is None:  # set with every keyframe and cleared with it; never raise in the loop
            return self._lose(stamp, 0, 0, "no previous image", t0)

        # track the keyframe's corners from the previous image, forward-backward checked
        prev_pts = self._prev_pts
        if len(prev_pts) < p.min_inliers:
            return self._lose(stamp, len(prev_pts), 0, "too few tracks", t0)
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(prev_img, left, prev_pts, None, **self._lk)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(left, prev_img, nxt, None, **self._lk)
        fb = np.linalg.norm((back - prev_pts).reshape(-1, 2), axis=1)
        h, w = left.shape
        inside = (nxt[:, 0, 0] >= 0) & (nxt[:, 0, 0] < w) & (nxt[:, 0, 1] >= 0) & (nxt[:, 0, 1] < h)
        good = (st.reshape(-1) == 1) & (st2.reshape(-1) == 1) & (fb < p.forward_backward) & inside
        pts3d, pts2d = self._kf_points[good], nxt[good]
        tracked = len(pts3d)
        if tracked < p.min_inliers:
            return self._lose(stamp, tracked, 0, "too few tracks", t0)

        rvec0 = cv2.Rodrigues(self._rel[:3, :3])[0]
        tvec0 = self._rel[:3, 3].reshape(3, 1).copy()
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            pts3d,
            pts2d,
            self.K,
            None,
            rvec=rvec0,
            tvec=tvec0,
            useExtrinsicGuess=True,
            iterationsCount=p.ransac_iterations,
            reprojectionError=p.ransac_reprojection,
            confidence=p.ransac_confidence,
            flags=cv2.SOLVEPNP_ITERATIVE,
        )
        n_in = 0 if inl is None else len(inl)
        if not ok or n_in < p.min_inliers or not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
            return self._lose(stamp, tracked, n_in, "PnP failed", t0)
        idx = inl.reshape(-1)
        rel = _rt_to_matrix(rvec, tvec)  # T_cam_kf
        step = float(np.linalg.norm((invert(rel) - invert(self._rel))[:3, 3]))
        if step > p.max_step:
            return self._lose(stamp, tracked, n_in, f"jump of {step:.2f} m", t0)
        pose = kf_pose @ invert(rel)
        self._rel = rel
        self.pose = pose
        self._kf_points = pts3d[idx]
        self._prev_pts = pts2d[idx]
        self._prev = left

        moved = float(np.linalg.norm(rel[:3, 3]))
        turned = rotation_angle(rel[:3, :3])
        if (
            n_in < p.keyframe_min_points
            or n_in < p.keyframe_min_ratio * self._kf_count
            or moved > p.keyframe_max_distance
            or turned > p.keyframe_max_rotation
        ):
            self._start_keyframe(left, right, pose)
            return VoResult(stamp, "new keyframe", pose.copy(), n_in, tracked, "", time.perf_counter() - t0)
        return VoResult(stamp, "tracking", pose.copy(), n_in, tracked, "", time.perf_counter() - t0)
