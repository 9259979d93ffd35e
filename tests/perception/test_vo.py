"""The stereo odometry on synthetic images: triangulation, pose accuracy, keyframes, loss."""

from __future__ import annotations

import numpy as np
import pytest

from hardware.sim.camera import StereoCamera, StereoRig
from hardware.sim.scenarios import warehouse
from perception.errors import CalibrationError, FrameError
from perception.vo import StereoOdometry, VoParams, invert, rotation_angle

K = np.array([[300.0, 0.0, 159.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]])


def _texture(h: int = 240, w: int = 320, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    import cv2

    noise = rng.random((h // 4, w // 4)).astype(np.float32)
    img = cv2.resize(noise, (w, h), interpolation=cv2.INTER_CUBIC)
    return np.clip(img * 255, 0, 255).astype(np.uint8)


def test_triangulation_of_a_fronto_parallel_plane() -> None:
    # right = left shifted by d = 20 px: every point at Z = f B / d = 300 * 0.2 / 20 = 3 m
    left = _texture()
    right = np.zeros_like(left)
    right[:, :-20] = left[:, 20:]
    vo = StereoOdometry(K, 0.2)
    uv, pts = vo.stereo_points(left, right)
    assert len(pts) > 50
    keep = uv[:, 0, 0] > 40  # points whose match is inside the right image
    np.testing.assert_allclose(pts[keep, 2], 3.0, rtol=0.02)
    # X = (u - c_x) Z / f
    np.testing.assert_allclose(pts[keep, 0], (uv[keep, 0, 0] - 159.5) * pts[keep, 2] / 300.0, atol=1e-4)


@pytest.fixture(scope="module")
def camera() -> StereoCamera:
    return StereoCamera(warehouse(), StereoRig().scaled(2), seed=0)


def _fly(camera: StereoCamera, vo: StereoOdometry, n: int, speed: float = 1.0, rate: float = 15.0):
    p0 = np.array([5.0, 6.3, 1.8])
    out = []
    for k in range(n):
        t = k / rate
        pos = p0 + np.array([speed * t, 0.0, 0.1 * np.sin(t)])
        yaw = -np.pi / 2 + 0.15 * np.sin(0.7 * t)
        frame = camera.render(pos, yaw, 0.03, -0.02, t)
        res = vo.process(frame.left, frame.right, t, frame.T_world_cam if k == 0 else None)
        out.append((res, frame.T_world_cam))
    return out


def test_pose_accuracy_and_keyframe_switching(camera: StereoCamera) -> None:
    rig = camera.rig
    vo = StereoOdometry(rig.K, rig.baseline, VoParams(keyframe_max_distance=0.6))
    runs = _fly(camera, vo, 45)  # 3 s, 3 m along the wall, facing it
    assert runs[0][0].status == "keyframe" and runs[0][0].pose is None
    errors, angles = [], []
    for res, truth in runs[1:]:
        assert res.ok, res.reason
        errors.append(np.linalg.norm(res.pose[:3, 3] - truth[:3, 3]))
        angles.append(rotation_angle(res.pose[:3, :3].T @ truth[:3, :3]))
    assert vo.keyframes >= 4  # 3 m with a 0.6 m keyframe distance
    assert sum(r.status == "new keyframe" for r, _ in runs) == vo.keyframes - 1
    assert max(errors) < 0.05 and np.degrees(max(angles)) < 1.0


def test_lost_on_a_blank_image_then_restarts_at_the_prior(camera: StereoCamera) -> None:
    rig = camera.rig
    vo = StereoOdometry(rig.K, rig.baseline)
    _fly(camera, vo, 3)
    blank = np.full((rig.height, rig.width), 128, np.uint8)
    lost = vo.process(blank, blank, 10.0)
    assert lost.status == "lost" and lost.pose is None and vo.lost == 1 and not vo.has_keyframe
    frame = camera.render(np.array([6.0, 6.3, 1.8]), -np.pi / 2, 0.0, 0.0, 11.0)
    prior = frame.T_world_cam.copy()
    prior[0, 3] += 0.3  # the fused estimate is 0.3 m off: the new keyframe inherits it
    assert vo.process(frame.left, frame.right, 11.0, prior).status == "keyframe"
    frame2 = camera.render(np.array([6.05, 6.3, 1.8]), -np.pi / 2, 0.0, 0.0, 11.1)
    res = vo.process(frame2.left, frame2.right, 11.1)
    assert res.ok
    np.testing.assert_allclose(res.pose[:3, 3], frame2.T_world_cam[:3, 3] + [0.3, 0, 0], atol=0.02)


def test_bad_input_raises() -> None:
    with pytest.raises(CalibrationError):
        StereoOdometry(np.eye(2), 0.2)
    with pytest.raises(CalibrationError):
        StereoOdometry(K, -1.0)
    with pytest.raises(CalibrationError, match="min_inliers"):
        VoParams(min_inliers=3)
    vo = StereoOdometry(K, 0.2)
    img = _texture()
    with pytest.raises(FrameError, match="uint8"):
        vo.process(img.astype(float), img, 0.0)  # type: ignore[arg-type]
    vo.process(img, img, 1.0)
    with pytest.raises(FrameError, match="not after"):
        vo.process(img, img, 1.0)


def test_invert() -> None:
    t = np.eye(4)
    t[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    t[:3, 3] = [1.0, 2.0, 3.0]
    np.testing.assert_allclose(invert(t) @ t, np.eye(4), atol=1e-12)
