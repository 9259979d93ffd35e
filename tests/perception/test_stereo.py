"""Stereo: calibration loading and checks, disparity of rendered pairs, depth, the world cloud."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hardware.sim.camera import StereoCamera, StereoRig, write_calibration
from hardware.sim.world import Box, World
from perception.errors import CalibrationError, FrameError, PerceptionError
from perception.stereo import StereoCalibration, StereoParams, StereoProcessor, bad_pixel_rates

BOUNDS = ((-1.0, -10.0, -1.0), (20.0, 10.0, 10.0))
RIG = StereoRig(width=320, height=240)


def wall_world(x: float) -> World:
    return World(
        (Box((x, -10.0, 0.0), (x + 0.5, 10.0, 8.0), "wall"), Box((-1, -10, -1), (20, 10, 0.0), "floor")),
        BOUNDS,
    )


def calib(**changes) -> StereoCalibration:
    K = RIG.K
    kw = dict(
        K1=K,
        D1=np.zeros(5),
        K2=K,
        D2=np.zeros(5),
        R=np.eye(3),
        T=np.array([-0.22, 0, 0]),
        image_size=(320, 240),
    )
    kw.update(changes)
    return StereoCalibration(**kw)


def test_calibration_round_trips_through_opencv_filestorage(tmp_path) -> None:
    c = StereoCalibration.load(write_calibration(tmp_path / "rig.yaml", RIG))
    assert np.allclose(c.K1, RIG.K) and c.baseline == pytest.approx(0.22) and c.image_size == (320, 240)
    assert StereoProcessor(c).identity  # an ideal rig needs no resampling


def test_missing_or_broken_calibration_is_a_clear_error(tmp_path) -> None:
    with pytest.raises(CalibrationError, match="no calibration file"):
        StereoCalibration.load(tmp_path / "absent.yaml")
    p = tmp_path / "partial.yaml"
    p.write_text("%YAML:1.0\n---\nimage_width: 320\n")
    with pytest.raises(CalibrationError, match="missing"):
        StereoCalibration.load(p)


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"K1": np.eye(2)}, "3x3"),
        ({"K1": np.diag([-1.0, 1.0, 1.0])}, "intrinsic"),
        ({"R": np.diag([1.0, 1.0, -1.0])}, "rotation"),
        ({"T": np.array([0.0, -0.22, 0.0])}, "horizontal baseline"),
        ({"D1": np.zeros(3)}, "coefficients"),
        ({"image_size": (8, 8)}, "too small"),
    ],
)
def test_inconsistent_calibration_is_rejected(changes, match) -> None:
    with pytest.raises(CalibrationError, match=match):
        calib(**changes)


def test_bad_params_are_rejected() -> None:
    for kw in ({"matcher": "elas"}, {"sgbm_mode": "fast"}, {"num_disparities": 40}, {"block_size": 4}, {"stride": 0}):
        with pytest.raises(PerceptionError):
            StereoParams(**kw)


def test_depth_is_f_b_over_d() -> None:
    sp = StereoProcessor(calib())
    d = np.array([[10.0, np.nan]], dtype=np.float32)
    z = sp.depth(d)
    assert z[0, 0] == pytest.approx(RIG.focal * 0.22 / 10.0) and np.isnan(z[0, 1])


@pytest.mark.parametrize("matcher, mode", [("sgbm", "3way"), ("sgbm", "sgbm"), ("sgbm", "hh4"), ("bm", "3way")])
def test_disparity_of_a_wall_matches_the_truth(matcher: str, mode: str) -> None:
    cam = StereoCamera(wall_world(3.0), RIG, seed=4)
    f = cam.render(np.array([0.0, 0.0, 3.0]), yaw=0.0, time=0.0)
    sp = StereoProcessor(cam.calibration(), StereoParams(matcher=matcher, sgbm_mode=mode, num_disparities=48))
    out = sp.process(f.left, f.right, f.T_world_cam, 0.0)
    true_d = RIG.focal * 0.22 / 3.0  # 9.84 px
    assert np.nanmedian(out.disparity[:100]) == pytest.approx(true_d, abs=0.25)
    rates = bad_pixel_rates(out.disparity, f.depth, sp.focal, sp.baseline)
    assert rates["bad_3px_valid"] < 0.02
    # the world cloud lies on the wall face x = 3 (and the floor)
    on_wall = out.points[out.points[:, 2] > 0.5]
    assert len(on_wall) > 100
    assert np.median(np.abs(on_wall[:, 0] - 3.0)) < 0.05


def test_cloud_uses_the_pose_at_the_image_time() -> None:
    sp = StereoProcessor(calib(), StereoParams(stride=8))
    disp = np.full((240, 320), RIG.focal * 0.22 / 2.0, dtype=np.float32)  # everything 2 m ahead
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # camera z = world x
    T[:3, 3] = [1.0, 2.0, 3.0]
    pts, ranges, origin = sp.cloud(disp, T)
    assert np.allclose(pts[:, 0], 3.0, atol=1e-5)  # 2 m ahead of x = 1
    assert np.allclose(origin, [1, 2, 3]) and np.all(ranges >= 2.0 - 1e-6)
    centre = np.argmin(np.linalg.norm(pts[:, 1:] - [2.0, 3.0], axis=1))
    assert np.allclose(pts[centre], [3.0, 2.0, 3.0], atol=0.05)


def test_bad_frames_raise_frame_errors() -> None:
    sp = StereoProcessor(calib())
    img = np.zeros((240, 320), np.uint8)
    with pytest.raises(FrameError, match="expected a grey"):
        sp.process(np.zeros((240, 321), np.uint8), img, np.eye(4), 0.0)
    with pytest.raises(FrameError, match="dtype"):
        sp.process(img.astype(np.float32), img, np.eye(4), 0.0)
    with pytest.raises(FrameError, match="finite 4x4"):
        sp.process(img, img, np.full((4, 4), np.nan), 0.0)
    sp.process(img, img, np.eye(4), 1.0)
    with pytest.raises(FrameError, match="not after"):
        sp.process(img, img, np.eye(4), 0.5)


def test_bad_pixel_rates_hand_worked() -> None:
    depth = np.array([[2.0, 2.0, 2.0, np.inf]], dtype=np.float32)
    f, b = 100.0, 0.2  # true disparity 10 px
    disp = np.array([[10.5, 12.0, np.nan, 3.0]], dtype=np.float32)
    r = bad_pixel_rates(disp, depth, f, b)
    # over the 3 pixels with a true depth: one within 1 px, one 2 px off, one invalid
    assert r["bad_1px"] == pytest.approx(2 / 3) and r["bad_3px"] == pytest.approx(1 / 3)
    assert r["density"] == pytest.approx(2 / 3) and r["bad_1px_valid"] == pytest.approx(0.5)


def test_disparity_checks_its_input() -> None:
    sp = StereoProcessor(calib())
    grey = np.zeros((240, 320), np.uint8)
    with pytest.raises(FrameError, match="expected a grey"):
        sp.disparity(np.zeros((240, 320, 3), np.uint8), np.zeros((240, 320, 3), np.uint8))  # RGB
    with pytest.raises(FrameError, match="expected a grey"):
        sp.disparity(np.zeros((120, 160), np.uint8), np.zeros((120, 160), np.uint8))  # wrong size
    with pytest.raises(FrameError, match="dtype"):
        sp.disparity(grey, grey.astype(np.uint16))
    assert sp.disparity(grey, grey).shape == (240, 320)


def test_left_right_check_cannot_be_switched_off_in_sgbm() -> None:
    with pytest.raises(PerceptionError, match="cannot be switched off"):
        StereoParams(matcher="sgbm", lr_max_diff=-1)
    with pytest.raises(PerceptionError, match="lr_max_diff"):
        StereoParams(matcher="bm", lr_max_diff=0)
    bm = StereoProcessor(calib(), StereoParams(matcher="bm", lr_max_diff=-1))
    assert bm._matcher.getDisp12MaxDiff() == -1  # StereoBM's check is off
    sgbm = StereoProcessor(calib(), StereoParams(lr_max_diff=2))
    assert sgbm._matcher.getDisp12MaxDiff() == 2


def test_texture_mask_is_off_by_default_and_only_removes_pixels() -> None:
    cam = StereoCamera(wall_world(3.0), RIG, seed=4)
    f = cam.render(np.array([0.0, 0.0, 3.0]), yaw=0.0, time=0.0)
    plain = StereoProcessor(cam.calibration(), StereoParams(num_disparities=48)).disparity(f.left, f.right)
    masked = StereoProcessor(cam.calibration(), StereoParams(num_disparities=48, min_texture=4.0)).disparity(
        f.left, f.right
    )
    assert StereoParams().min_texture == 0.0
    assert np.isfinite(masked).sum() < np.isfinite(plain).sum()
    assert not np.any(np.isfinite(masked) & ~np.isfinite(plain))


def test_depth_uses_the_principal_point_offset_of_a_pair_rectified_elsewhere() -> None:
    shift = 20  # px: the right camera's principal point is 20 px further right
    K2 = RIG.K.copy()
    K2[0, 2] += shift
    sp = StereoProcessor(calib(K2=K2), StereoParams(num_disparities=48, min_disparity=-32))
    assert sp.identity and sp.doffs == pytest.approx(shift)  # taken as it is, no resampling
    d = np.array([[10.0, -5.0, -25.0]], dtype=np.float32)
    z = sp.depth(d)
    assert z[0, 0] == pytest.approx(RIG.focal * 0.22 / 30.0) and z[0, 1] == pytest.approx(RIG.focal * 0.22 / 15.0)
    assert not z[0, 2] > 0  # d + doffs < 0: behind the cameras, no depth
    # a rendered wall 3 m ahead, the right image as a camera with that principal point sees it
    cam = StereoCamera(wall_world(3.0), RIG, seed=4)
    f = cam.render(np.array([0.0, 0.0, 3.0]), yaw=0.0, time=0.0)
    right = np.zeros_like(f.right)
    right[:, shift:] = f.right[:, :-shift]
    out = sp.process(f.left, right, f.T_world_cam, 0.0)
    on_wall = out.points[out.points[:, 2] > 0.5]
    assert len(on_wall) > 100 and np.median(np.abs(on_wall[:, 0] - 3.0)) < 0.05
    rates = bad_pixel_rates(out.disparity, f.depth, sp.focal, sp.baseline, doffs=sp.doffs)
    assert rates["bad_3px_valid"] < 0.02
    # f b / d alone, ignoring the offset, is nowhere near the wall (here even behind the camera)
    assert abs(sp.focal * sp.baseline / np.nanmedian(out.disparity[:100]) - 3.0) > 1.0


def test_clipped_black_sky_gives_no_phantom_points() -> None:
    """A sky clipped at black is only sensor noise; SGBM's smoothing matches it into consistent,
    wrong near disparities unless the exposure check drops windows clipped at black."""
    cam = StereoCamera(wall_world(8.0), RIG, seed=0)
    f = cam.render(np.array([0.0, 0.0, 2.0]), yaw=0.0, time=0.0)
    sky = ~np.isfinite(f.depth)
    assert sky[:10].all()  # the top rows see no geometry

    def phantoms(**kw) -> int:
        sp = StereoProcessor(cam.calibration(), StereoParams(num_disparities=48, **kw))
        z = sp.depth(sp.disparity(f.left, f.right))
        return int((sky & (z < 5.0)).sum())

    # matched row by row, and on rows averaged in pairs (which halves the noise, not the phantoms)
    for rows in (1, 2):
        assert phantoms(exposure_range=(0.0, 255.0), row_binning=rows) > 200
        assert phantoms(row_binning=rows) == 0


def test_a_depth_range_sets_the_disparity_search() -> None:
    fb = RIG.focal * 0.22  # 29.5 px m
    sp = StereoProcessor(calib(), StereoParams(depth_range=(0.62, 20.0)))
    assert sp.min_disparity == int(fb / 20.0)  # 1 px: farther than 20 m is not searched
    assert sp.num_disparities % 16 == 0 and sp.min_disparity + sp.num_disparities - 1 >= fb / 0.62
    assert sp.num_disparities == 48
    default = StereoProcessor(calib())
    assert (default.min_disparity, default.num_disparities) == (0, 96)
    for bad in ((0.0, 5.0), (3.0, 2.0), (0.5, math.inf)):
        with pytest.raises(PerceptionError, match="depth_range"):
            StereoParams(depth_range=bad)
    with pytest.raises(PerceptionError, match="outside"):
        StereoProcessor(calib(), StereoParams(depth_range=(0.01, 5.0)))


def test_a_range_limited_search_measures_inside_and_misreads_nearer_surfaces() -> None:
    fb = RIG.focal * 0.22
    cam = StereoCamera(wall_world(3.0), RIG, seed=4)
    f = cam.render(np.array([0.0, 0.0, 3.0]), yaw=0.0, time=0.0)
    sp = StereoProcessor(cam.calibration(), StereoParams(depth_range=(1.0, 6.0)))
    z = sp.depth(sp.disparity(f.left, f.right))
    assert np.nanmedian(z[:100]) == pytest.approx(3.0, abs=0.1)
    assert np.nanmax(z) <= fb / sp.min_disparity + 1e-3  # nothing beyond the search
    # a wall 0.6 m ahead, nearer than the search's 1 m, comes out partly as points behind it
    near = StereoCamera(wall_world(0.6), RIG, seed=4).render(np.array([0.0, 0.0, 3.0]), yaw=0.0, time=0.0)
    wall = np.isfinite(near.depth) & (near.depth < 1.0)

    def behind(depth_range: tuple[float, float]) -> float:
        p = StereoProcessor(cam.calibration(), StereoParams(depth_range=depth_range))
        zn = p.depth(p.disparity(near.left, near.right))
        return float(np.mean(wall & np.isfinite(zn) & (zn > near.depth + 0.3)) / np.mean(wall))

    assert behind((1.0, 6.0)) > 0.05
    assert behind((0.5, 6.0)) < 0.01


def test_rows_averaged_in_pairs_match_as_the_full_rows_do() -> None:
    cam = StereoCamera(wall_world(3.0), RIG, seed=4)
    f = cam.render(np.array([0.0, 0.0, 3.0]), yaw=0.0, time=0.0)
    out = {}
    for rows in (1, 2):
        sp = StereoProcessor(cam.calibration(), StereoParams(num_disparities=48, row_binning=rows))
        d = sp.disparity(f.left, f.right)
        assert d.shape == (240, 320)
        out[rows] = (d, bad_pixel_rates(d, f.depth, sp.focal, sp.baseline))
    (d1, r1), (d2, r2) = out[1], out[2]
    assert np.array_equal(d2[0::2], d2[1::2], equal_nan=True)  # each matched row covers two
    assert np.nanmedian(d2[:100]) == pytest.approx(np.nanmedian(d1[:100]), abs=0.1)
    assert r2["density"] > r1["density"] - 0.02
    assert r2["bad_1px_valid"] < max(2 * r1["bad_1px_valid"], 0.01)


def test_the_cloud_places_a_pixel_at_the_centre_of_its_row_group() -> None:
    sp = StereoProcessor(calib(), StereoParams(stride=8, row_binning=2))
    disp = np.full((240, 320), np.nan, dtype=np.float32)
    disp[8:10] = RIG.focal * 0.22 / 2.0  # the group of rows 8 and 9, 2 m ahead
    pts, _, _ = sp.cloud(disp, np.eye(4))
    assert len(pts) == 40 and np.allclose(pts[:, 2], 2.0, atol=1e-5)
    assert np.allclose(pts[:, 1], (8.5 - RIG.K[1, 2]) / RIG.focal * 2.0, atol=1e-5)
