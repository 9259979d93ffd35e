"""Sensor messages refuse what no driver should send, where it is built."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.errors import FrameError
from perception.messages import (
    AttitudeSample,
    FrameSchedule,
    ImuSample,
    PoseSample,
    RangeSample,
    StereoFrame,
    camera_mount,
)
from perception.stereo import StereoCalibration

K = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 23.5], [0.0, 0.0, 1.0]])
CAL = StereoCalibration(K, np.zeros(5), K, np.zeros(5), np.eye(3), np.array([-0.2, 0.0, 0.0]), (64, 48))


def image(h: int = 48, w: int = 64) -> np.ndarray:
    return np.zeros((h, w), np.uint8)


def test_a_stereo_frame_checks_its_images_stamp_and_mounting() -> None:
    f = StereoFrame(image(), image(), 1.5, CAL)
    assert f.body_to_camera == pytest.approx(camera_mount())
    with pytest.raises(FrameError, match="differ"):
        StereoFrame(image(), image(47), 0.0, CAL)
    with pytest.raises(FrameError, match="uint8"):
        StereoFrame(image().astype(float), image(), 0.0, CAL)  # type: ignore[arg-type]
    with pytest.raises(FrameError, match="stamp"):
        StereoFrame(image(), image(), math.nan, CAL)
    with pytest.raises(FrameError, match="4x4"):
        StereoFrame(image(), image(), 0.0, CAL, np.eye(3))


def test_the_camera_pose_of_a_body_pose() -> None:
    f = StereoFrame(image(), image(), 0.0, CAL)
    t = f.camera_pose(np.array([1.0, 2.0, 3.0]), np.eye(3))
    # the camera looks along the body's x (its z axis), its x axis to the body's right
    assert t[:3, 2] == pytest.approx([1.0, 0.0, 0.0]) and t[:3, 0] == pytest.approx([0.0, -1.0, 0.0])
    assert t[:3, 3] == pytest.approx([1.0, 2.0, 3.0])


def test_inertial_attitude_range_and_pose_messages_are_finite() -> None:
    ImuSample(0.0, [0.0, 0.0, 9.81], [0.0, 0.0, 0.0])
    with pytest.raises(FrameError, match="specific_force"):
        ImuSample(0.0, [0.0, math.inf, 9.81], [0.0, 0.0, 0.0])
    with pytest.raises(FrameError, match="angular_rate"):
        ImuSample(0.0, [0.0, 0.0, 9.81], [0.0, 0.0])
    with pytest.raises(FrameError, match="yaw"):
        AttitudeSample(0.0, 0.0, 0.0, math.nan)
    with pytest.raises(FrameError, match="negative"):
        RangeSample(0.0, -0.1)
    with pytest.raises(FrameError, match="position"):
        PoseSample(0.0, "here", [0.0, 0.0, 0.0])  # type: ignore[arg-type]


def test_a_frame_schedule_keeps_its_rate_and_skips_after_a_gap() -> None:
    s = FrameSchedule(5.0)
    taken = []
    for k in range(100):
        t = k * 0.01
        if k in range(50, 80):  # no frames offered for 0.3 s
            continue
        if s.due(t):
            s.take(t)
            taken.append(round(t, 2))
    assert taken == [0.0, 0.2, 0.4, 0.8]
    with pytest.raises(FrameError, match="rate"):
        FrameSchedule(0.0)
