"""Stereo: calibration, rectification, disparity (OpenCV), depth and the point cloud in the world.

Section IV-B: the disparity map of each stereo pair is turned into a dense 3-D point cloud in the
inertial frame with the pose estimated at the image time, before it is inserted in the map. The
paper used ELAS; here OpenCV's semi-global matcher (``StereoSGBM``, ``MODE_SGBM_3WAY``) is the
default and block matching (``StereoBM``) the faster alternative; ``benchmarks/perception.py``
measures both (time, valid pixels, bad-pixel rates) on the simulator's images.

Depth from disparity d = x_l - x_r (px) of a rectified pair with focal f (px) and baseline b (m):
Z = f b / (d + doffs), doffs = cx_r - cx_l the offset between the two rectified cameras' principal
points (0 after OpenCV's rectification with ``CALIB_ZERO_DISPARITY``; public data sets and rigs
rectified elsewhere often have one, and ignoring it there gives depths tens of percent off).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from .errors import CalibrationError, FrameError, PerceptionError

FloatArray = NDArray[np.float64]

MATCHERS = ("sgbm", "bm")
#: OpenCV's StereoSGBM modes: "3way" runs on all of OpenCV's threads (horizontal stripes), "sgbm"
#: (5 directions) on one, "hh" and "hh4" (8 directions, full-image or 4-path parallel) slower still
SGBM_MODES = {
    "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "hh4": cv2.STEREO_SGBM_MODE_HH4,
}


@dataclass(frozen=True)
class StereoCalibration:
    """A stereo pair's calibration in OpenCV's conventions.

    Attributes:
        K1, K2: 3x3 intrinsics of the left and right cameras, px.
        D1, D2: distortion coefficients (OpenCV order k1, k2, p1, p2[, k3...]).
        R: rotation of the right camera relative to the left (X_r = R X_l + T).
        T: translation of the right camera relative to the left, m (about (-baseline, 0, 0)).
        image_size: (width, height), px.
    """

    K1: FloatArray
    D1: FloatArray
    K2: FloatArray
    D2: FloatArray
    R: FloatArray
    T: FloatArray
    image_size: tuple[int, int]

    def __post_init__(self) -> None:
        for name in ("K1", "K2", "R"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (3, 3) or not np.all(np.isfinite(a)):
                raise CalibrationError(f"calibration {name} must be a finite 3x3 matrix, got shape {a.shape}")
            object.__setattr__(self, name, a)
        for name in ("K1", "K2"):
            K = getattr(self, name)
            if not (K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] == 1.0 and K[2, 0] == 0 and K[2, 1] == 0):
                raise CalibrationError(
                    f"calibration {name} is not an intrinsic matrix (f > 0, last row 0 0 1): {K.tolist()}"
                )
        for name in ("D1", "D2"):
            d = np.asarray(getattr(self, name), dtype=float).ravel()
            if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
                raise CalibrationError(
                    f"calibration {name} must hold 4, 5, 8, 12 or 14 finite coefficients, got {d.size}"
                )
            object.__setattr__(self, name, d)
        R = self.R
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise CalibrationError("calibration R is not a rotation matrix")
        T = np.asarray(self.T, dtype=float).ravel()
        if T.size != 3 or not np.all(np.isfinite(T)):
            raise CalibrationError(f"calibration T must be 3 finite values, got {T.size}")
        b = float(np.linalg.norm(T))
        if not 1e-3 < b < 10.0 or abs(T[0]) < 0.9 * b:
            raise CalibrationError(
                f"calibration T = {T.tolist()}: expected a horizontal baseline between 1 mm and 10 m"
            )
        object.__setattr__(self, "T", T)
        w, h = (int(x) for x in self.image_size)
        if w < 16 or h < 16:
            raise CalibrationError(f"calibration image size {self.image_size} is too small")
        object.__setattr__(self, "image_size", (w, h))

    @property
    def baseline(self) -> float:
        """b, distance between the optical centres, m."""
        return float(np.linalg.norm(self.T))

    @classmethod
    def load(cls, path: str | Path) -> StereoCalibration:
        """Read an OpenCV FileStorage file (YAML/XML) with K1, D1, K2, D2, R, T, image_width,
        image_height; a missing file or node raises :class:`CalibrationError`."""
        path = Path(path)
        if not path.is_file():
            raise CalibrationError(f"no calibration file at {path}")
        if path.stat().st_size == 0:
            raise CalibrationError(f"{path}: empty, not an OpenCV FileStorage file")
        try:
            fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        except Exception as exc:  # cv2.error, and SystemError on some garbage
            raise CalibrationError(f"{path}: not an OpenCV FileStorage file ({type(exc).__name__})") from None
        if not fs.isOpened():
            raise CalibrationError(f"{path}: not an OpenCV FileStorage file")
        try:
            mats: dict[str, FloatArray] = {}
            for name in ("K1", "D1", "K2", "D2", "R", "T"):
                node = fs.getNode(name)
                m = None if node.empty() else node.mat()
                if m is None:
                    raise CalibrationError(f"{path}: calibration node '{name}' is missing or not a matrix")
                mats[name] = np.asarray(m, dtype=np.float64)  # as __post_init__ would make it
            size = []
            for name in ("image_width", "image_height"):
                node = fs.getNode(name)
                if node.empty() or not node.isReal() and not node.isInt():
                    raise CalibrationError(f"{path}: calibration node '{name}' is missing or not a number")
                value = node.real()
                if not (np.isfinite(value) and 1 <= value <= 100_000):
                    raise CalibrationError(f"{path}: {name} = {value!r}: allowed range is [1, 100000]")
                size.append(int(value))
        except CalibrationError:
            raise
        except Exception as exc:  # a node of the wrong kind makes OpenCV raise
            raise CalibrationError(
                f"{path}: malformed calibration (a node OpenCV cannot read: {type(exc).__name__})"
            ) from None
        finally:
            fs.release()
        try:
            return cls(image_size=(size[0], size[1]), **mats)
        except CalibrationError:
            raise
        except (ValueError, TypeError) as exc:
            raise CalibrationError(f"{path}: {exc}") from None


@dataclass(frozen=True)
class StereoParams:
    """Disparity and point-cloud settings.

    Attributes:
        matcher: "sgbm" (StereoSGBM) or "bm" (StereoBM).
        sgbm_mode: StereoSGBM's mode, one of :data:`SGBM_MODES` ("3way": MODE_SGBM_3WAY, the
            fastest measured and the only one that uses both cores at the same accuracy).
        num_disparities: disparity search range, px, a multiple of 16 (96 at f = 268 px and b = 0.22 m
            resolves depths down to 0.62 m, about d_safe).
        min_disparity: smallest disparity searched, px (negative where doffs > 0 puts far points at
            negative d = f b / Z - doffs).
        block_size: matching window, px (odd).
        uniqueness_ratio: margin of the best match over the second, %.
        speckle_window: largest speckle removed, px (0: off).
        speckle_range: disparity range inside a speckle, px.
        lr_max_diff: left-right consistency tolerance, px. At least 1 with "sgbm": OpenCV's SGBM
            replaces any value <= 0 by 1, so its check cannot be switched off (refused here rather
            than silently kept); -1 switches StereoBM's check off.
        depth_range: (nearest, farthest) depth to search, m, or None (the default: the search is
            ``min_disparity`` and ``num_disparities`` as given). When set, both are derived from the
            calibration: min_disparity = floor(f b / farthest - doffs) and num_disparities the
            multiple of 16 that reaches ceil(f b / nearest - doffs). A surface nearer than
            ``nearest`` is not just missed: part of it is matched at a wrong, smaller disparity,
            i.e. as points *behind* it, whose rays then clear it from the map (measured: a fifth
            of a wall's pixels 0.6 m away with the search stopping at 0.73 m); so ``nearest`` must
            stay below the nearest an obstacle may come, about d_safe.
        min_depth: points nearer than this are dropped, m.
        max_depth: points beyond this are marked invalid for hits (the map clears free space up to
            its own max range instead), m.
        stride: keep every stride-th pixel in each direction for the point cloud.
        row_binning: rows averaged in groups of this many before matching (1: off). The rows of a
            rectified pair are its epipolar lines, so the average of rows 2i and 2i+1 of the left
            image matches the average of the same rows of the right one, at full horizontal (that
            is, disparity) resolution: 2 halves the matcher's work, and on the simulator's images
            it covered as many pixels with half the bad-1px rate (the average halves the sensor
            noise's variance). The disparity map is returned at full size, each matched row copied
            to the rows it covers; the cloud places a pixel at its group's centre row.
        min_texture: pixels whose mean horizontal gradient |dI/du| over the matching window is below
            this are invalid, grey levels per px (0: off, the default). Off because on top of SGBM's
            own uniqueness and speckle filters such a mask dropped about a fifth of the valid pixels
            on real photographs, and the dropped ones were more accurate than those kept.
        exposure_range: pixels whose mean grey level over the matching window lies outside
            [lo, hi] are invalid: a window clipped at black or white carries no signal but the
            sensor's noise, and SGBM's smoothing turns such a region (a dark sky, a lamp) into a
            consistent, wrong disparity that passes its uniqueness and left-right checks; grey
            levels ((0, 255): off).
    """

    matcher: str = "sgbm"
    sgbm_mode: str = "3way"
    num_disparities: int = 96
    min_disparity: int = 0
    block_size: int = 5
    uniqueness_ratio: int = 15
    speckle_window: int = 100
    speckle_range: int = 2
    lr_max_diff: int = 1
    depth_range: tuple[float, float] | None = None
    min_depth: float = 0.3
    max_depth: float = 20.0
    stride: int = 4
    row_binning: int = 2
    min_texture: float = 0.0
    exposure_range: tuple[float, float] = (4.0, 251.0)

    def __post_init__(self) -> None:
        if self.matcher not in MATCHERS:
            raise PerceptionError(f"StereoParams.matcher = {self.matcher!r}: choose one of {MATCHERS}")
        if self.sgbm_mode not in SGBM_MODES:
            raise PerceptionError(f"StereoParams.sgbm_mode = {self.sgbm_mode!r}: choose one of {tuple(SGBM_MODES)}")
        if self.num_disparities < 16 or self.num_disparities % 16:
            raise PerceptionError(
                f"StereoParams.num_disparities = {self.num_disparities}: a positive multiple of 16"
            )
        if self.block_size < 3 or self.block_size % 2 == 0 or self.block_size > 31:
            raise PerceptionError(f"StereoParams.block_size = {self.block_size}: odd, in [3, 31]")
        if not 0 < self.min_depth < self.max_depth:
            raise PerceptionError(
                f"StereoParams: need 0 < min_depth < max_depth, got {self.min_depth}, {self.max_depth}"
            )
        if self.matcher == "sgbm" and self.lr_max_diff < 1:
            raise PerceptionError(
                f"StereoParams.lr_max_diff = {self.lr_max_diff}: SGBM's left-right check cannot be switched "
                "off (OpenCV replaces any value <= 0 by 1); use 1 or more, or matcher 'bm' where -1 is off"
            )
        if self.lr_max_diff < 1 and self.lr_max_diff != -1:
            raise PerceptionError(f"StereoParams.lr_max_diff = {self.lr_max_diff}: 1 or more, or -1 (off, bm)")
        if not -256 <= self.min_disparity <= 256:
            raise PerceptionError(f"StereoParams.min_disparity = {self.min_disparity}: allowed range is [-256, 256]")
        lo, hi = (float(x) for x in self.exposure_range)
        if not 0.0 <= lo < hi <= 255.0:
            raise PerceptionError(f"StereoParams.exposure_range = {self.exposure_range}: need 0 <= lo < hi <= 255")
        object.__setattr__(self, "exposure_range", (lo, hi))
        if self.min_texture < 0:
            raise PerceptionError(f"StereoParams.min_texture = {self.min_texture}: 0 (off) or more")
        if self.depth_range is not None:
            near, far = (float(x) for x in self.depth_range)
            if not (math.isfinite(near) and math.isfinite(far) and 0.0 < near < far):
                raise PerceptionError(f"StereoParams.depth_range = {self.depth_range}: need 0 < nearest < farthest, m")
            object.__setattr__(self, "depth_range", (near, far))
        if not 1 <= self.stride <= 32:
            raise PerceptionError(f"StereoParams.stride = {self.stride}: allowed range is [1, 32]")
        if not 1 <= self.row_binning <= 4:
            raise PerceptionError(f"StereoParams.row_binning = {self.row_binning}: allowed range is [1, 4]")


@dataclass
class StereoOutput:
    """What one stereo pair gives.

    Attributes:
        disparity: (H, W) float32 disparity in the rectified left image, px (nan: invalid).
        points: (N, 3) points in the world frame, m (valid pixels within the depth range, strided).
        ranges: (N,) distance of each point from the camera centre, m.
        origin: the left camera centre in the world, m (the sensor origin of every ray).
        time: image time, s.
        timings: seconds spent in "rectify", "disparity", "cloud" (wall clock), and the process's
            CPU time (all its threads) in rectification and disparity ("cpu_disparity") and in the
            cloud ("cpu_cloud").
    """

    disparity: NDArray[np.float32]
    points: FloatArray
    ranges: FloatArray
    origin: FloatArray
    time: float
    timings: dict[str, float] = field(default_factory=dict)


class StereoProcessor:
    """Rectifies stereo pairs, computes disparity, and back-projects the points into the world.

    Args:
        calibration: the rig's calibration.
        params: matcher and cloud settings.
    """

    def __init__(self, calibration: StereoCalibration, params: StereoParams | None = None) -> None:
        self.calibration = c = calibration
        self.params = p = params or StereoParams()
        w, h = c.image_size
        if _already_rectified(c):
            # rectified elsewhere, perhaps with different principal points: no resampling, the offset
            # doffs = cx_r - cx_l goes into the depth
            R1 = R2 = np.eye(3)
            P1 = np.hstack([c.K1, np.zeros((3, 1))])
            P2 = np.hstack([c.K2, np.zeros((3, 1))])
        else:
            R1, R2, P1, P2 = self._rectify_calibration(c)
        self.R1 = R1  # rotation of the left camera into the rectified frame
        self.P1 = P1
        self.focal = float(P1[0, 0])
        self.cx, self.cy = float(P1[0, 2]), float(P1[1, 2])
        self.doffs = float(P2[0, 2] - P1[0, 2])  # cx_r - cx_l of the rectified cameras, px
        self.baseline = c.baseline
        self.min_disparity, self.num_disparities = self.search_range(p, self.focal, self.baseline, self.doffs)
        self._maps = [
            cv2.initUndistortRectifyMap(K, D, Rr, P, (w, h), cv2.CV_16SC2)
            for K, D, Rr, P in ((c.K1, c.D1, R1, P1), (c.K2, c.D2, R2, P2))
        ]
        # an ideal, already rectified rig (the simulator's) needs no resampling
        grid = np.stack(np.meshgrid(np.arange(w), np.arange(h)), axis=-1)
        self.identity = (
            all(np.array_equal(m[0], grid) and not np.any(m[1]) for m in self._maps)
            and np.allclose(P1[:3, :3], c.K1)
            and np.allclose(R1, np.eye(3))
        )
        self._matcher = self._make_matcher()
        self.last_time = -math.inf
        u, v = np.meshgrid(np.arange(0, w, p.stride), np.arange(0, h, p.stride))
        b = p.row_binning
        vc = b * (v // b) + (b - 1) / 2  # the centre row of the group a row's disparity was matched on
        self._u = ((u - self.cx) / self.focal).astype(np.float32)
        self._v = ((vc - self.cy) / self.focal).astype(np.float32)

    @staticmethod
    def _rectify_calibration(c: StereoCalibration) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        w, h = c.image_size
        try:
            R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(
                c.K1,
                c.D1,
                c.K2,
                c.D2,
                (w, h),
                c.R,
                c.T.reshape(3, 1),
                flags=cv2.CALIB_ZERO_DISPARITY,
                alpha=0,
            )
        except cv2.error as exc:
            raise CalibrationError(f"OpenCV could not rectify this calibration: {exc}") from exc
        return tuple(np.asarray(m, dtype=float) for m in (R1, R2, P1, P2))  # type: ignore[return-value]

    @staticmethod
    def search_range(params: StereoParams, focal: float, baseline: float, doffs: float = 0.0) -> tuple[int, int]:
        """(minDisparity, numDisparities) the matcher searches, px: the parameters' own, or those
        that cover ``depth_range`` for focal f (px), baseline b (m) and doffs (px).

        Raises:
            PerceptionError: a depth range whose disparities lie outside [-256, 512] px.
        """
        if params.depth_range is None:
            return params.min_disparity, params.num_disparities
        near, far = params.depth_range
        lo = math.floor(focal * baseline / far - doffs)
        hi = math.ceil(focal * baseline / near - doffs)
        n = 16 * max(1, math.ceil((hi - lo + 1) / 16))
        if lo < -256 or lo + n > 512:
            raise PerceptionError(
                f"StereoParams.depth_range = {params.depth_range} m needs disparities {lo}..{hi} px with "
                f"f b = {focal * baseline:.3g} px m: outside [-256, 512]"
            )
        return lo, n

    def _make_matcher(self) -> cv2.StereoMatcher:
        p = self.params
        if p.matcher == "bm":
            m = cv2.StereoBM.create(numDisparities=self.num_disparities, blockSize=max(p.block_size, 5))
            m.setMinDisparity(self.min_disparity)
            m.setUniquenessRatio(p.uniqueness_ratio)
            m.setSpeckleWindowSize(p.speckle_window)
            m.setSpeckleRange(p.speckle_range)
            m.setDisp12MaxDiff(p.lr_max_diff)
            m.setTextureThreshold(10)
            return m
        bs = p.block_size
        return cv2.StereoSGBM.create(
            minDisparity=self.min_disparity,
            numDisparities=self.num_disparities,
            blockSize=bs,
            P1=8 * bs * bs,
            P2=32 * bs * bs,
            disp12MaxDiff=p.lr_max_diff,
            uniquenessRatio=p.uniqueness_ratio,
            speckleWindowSize=p.speckle_window,
            speckleRange=p.speckle_range,
            mode=SGBM_MODES[p.sgbm_mode],
        )

    def check_images(self, left: np.ndarray, right: np.ndarray) -> None:
        """Raise :class:`FrameError` unless both are uint8 grey images of the calibrated size."""
        w, h = self.calibration.image_size
        for name, img in (("left", left), ("right", right)):
            if not isinstance(img, np.ndarray):
                raise FrameError(f"{name} image is a {type(img).__name__}, expected a numpy array")
            if img.dtype != np.uint8:
                raise FrameError(f"{name} image has dtype {img.dtype}, expected uint8")
            if img.shape != (h, w):
                raise FrameError(
                    f"{name} image is {img.shape}, expected a grey {h}x{w} image (calibrated size)"
                )

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pair resampled into the rectified geometry (unchanged for an ideal rig)."""
        if self.identity:
            return left, right
        out = [
            cv2.remap(img, m[0], m[1], cv2.INTER_LINEAR)
            for img, m in zip((left, right), self._maps, strict=True)
        ]
        return out[0], out[1]

    def disparity(self, left: np.ndarray, right: np.ndarray) -> NDArray[np.float32]:
        """Disparity d = x_l - x_r of a rectified pair, px (nan where the matcher found no valid match,
        or where d + doffs <= 0: no finite depth).

        Raises:
            FrameError: not two uint8 grey images of the calibrated size.
        """
        self.check_images(left, right)
        b = self.params.row_binning
        full_h, w = left.shape
        rows = full_h // b
        if b > 1:  # rows averaged in groups of b (INTER_AREA at an integer factor is the mean)
            left = cv2.resize(left[: rows * b], (w, rows), interpolation=cv2.INTER_AREA)
            right = cv2.resize(right[: rows * b], (w, rows), interpolation=cv2.INTER_AREA)
        raw = self._matcher.compute(left, right)
        d = raw.astype(np.float32) / 16.0
        # OpenCV marks invalid pixels with (minDisparity - 1) * 16
        d[(raw < self.min_disparity * 16) | (d + np.float32(self.doffs) <= 0)] = np.nan
        k = (self.params.block_size + 2,) * 2
        lo, hi = self.params.exposure_range
        if lo > 0.0 or hi < 255.0:
            mean = cv2.boxFilter(left, cv2.CV_32F, k)
            d[(mean < lo) | (mean > hi)] = np.nan
        if self.params.min_texture > 0:
            # matching along the rows needs texture along the rows: a patch with no horizontal
            # gradient (flat, or a horizontal edge against a dark background) matches anywhere
            gx = np.abs(cv2.Sobel(left, cv2.CV_32F, 1, 0, ksize=3)) * np.float32(1 / 8)
            d[cv2.boxFilter(gx, -1, k) < self.params.min_texture] = np.nan
        if b == 1:
            return d
        out = np.full((full_h, w), np.nan, dtype=np.float32)
        out[: rows * b] = np.repeat(d, b, axis=0)
        return out

    def depth(self, disparity: NDArray[np.float32]) -> NDArray[np.float32]:
        """Z = f b / (d + doffs) along the rectified optical axis, m (nan where invalid)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return (self.focal * self.baseline / (disparity + np.float32(self.doffs))).astype(np.float32)

    def process(
        self, left: np.ndarray, right: np.ndarray, T_world_cam: FloatArray, time_s: float
    ) -> StereoOutput:
        """Disparity and the world point cloud of one pair taken at ``time_s`` from the left-camera
        pose ``T_world_cam`` (4x4, OpenCV camera axes).

        Raises:
            FrameError: wrong image size or type, a non-finite pose, or a time not after the last.
        """
        self.check_images(left, right)
        T = np.asarray(T_world_cam, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise FrameError(f"camera pose must be a finite 4x4 matrix, got shape {T.shape}")
        if not math.isfinite(time_s) or time_s <= self.last_time:
            raise FrameError(f"frame time {time_s} is not after the previous frame's {self.last_time}")
        t0, c0 = time.perf_counter(), time.process_time()
        rl, rr = self.rectify(left, right)
        t1 = time.perf_counter()
        disp = self.disparity(rl, rr)
        t2, c2 = time.perf_counter(), time.process_time()
        points, ranges, origin = self.cloud(disp, T)
        t3, c3 = time.perf_counter(), time.process_time()
        timings = {
            "rectify": t1 - t0,
            "disparity": t2 - t1,
            "cloud": t3 - t2,
            "cpu_disparity": c2 - c0,
            "cpu_cloud": c3 - c2,
        }
        self.last_time = float(time_s)
        return StereoOutput(disp, points, ranges, origin, float(time_s), timings)

    def cloud(
        self, disparity: NDArray[np.float32], T_world_cam: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """World points of the strided valid pixels of ``disparity``, their ranges and the origin."""
        p = self.params
        z = self.depth(disparity[:: p.stride, :: p.stride])
        ok = np.isfinite(z) & (z >= p.min_depth) & (z <= p.max_depth)
        z = z[ok]
        x = self._u[ok] * z
        y = self._v[ok] * z
        # rectified left frame -> left camera frame -> world
        R = T_world_cam[:3, :3] @ self.R1.T
        o = T_world_cam[:3, 3]
        pts = np.empty((z.size, 3))
        for k in range(3):
            pts[:, k] = R[k, 0] * x + R[k, 1] * y + R[k, 2] * z + o[k]
        ranges = np.sqrt(x.astype(float) ** 2 + y.astype(float) ** 2 + z.astype(float) ** 2)
        return pts, ranges, o.copy()


def _already_rectified(c: StereoCalibration) -> bool:
    """No distortion, no rotation, a purely horizontal baseline and the same focal lengths and
    row centre: only the principal points' columns may differ."""
    K1, K2 = c.K1, c.K2
    return (
        not np.any(c.D1)
        and not np.any(c.D2)
        and np.allclose(c.R, np.eye(3), atol=1e-12)
        and abs(c.T[1]) < 1e-12
        and abs(c.T[2]) < 1e-12
        and np.allclose([K1[0, 0], K1[1, 1], K1[1, 2], K1[0, 1]], [K2[0, 0], K2[1, 1], K2[1, 2], K2[0, 1]])
    )


def bad_pixel_rates(
    disparity: NDArray[np.float32],
    depth_truth: NDArray[np.float32],
    focal: float,
    baseline: float,
    thresholds: tuple[float, ...] = (1.0, 3.0),
    doffs: float = 0.0,
) -> dict[str, float]:
    """Bad-pixel rates of a disparity map against ground-truth depth (Middlebury style).

    Over pixels with a finite true depth: the fraction whose estimate is invalid or off by more than
    each threshold (px), and the fraction with an estimate (density). ``doffs`` is cx_r - cx_l, px
    (true d = f b / Z - doffs). Returns ``bad_1px`` etc.
    """
    z = depth_truth.astype(float)
    has = np.isfinite(z) & (z > 0)
    with np.errstate(divide="ignore"):
        d_true = focal * baseline / z - doffs
    est = disparity.astype(float)[has]
    ref = d_true[has]
    valid = np.isfinite(est)
    err = np.abs(est - ref)
    out = {"density": float(valid.mean()) if has.any() else 0.0}
    for th in thresholds:
        out[f"bad_{th:g}px"] = float(np.mean(~valid | (err > th))) if has.any() else float("nan")
        out[f"bad_{th:g}px_valid"] = float(np.mean(err[valid] > th)) if valid.any() else float("nan")
    return out
