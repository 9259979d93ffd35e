"""Stereo capture replaying recorded files: two files, one side-by-side file, timestamps, errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hardware.stereo_capture import CaptureError, StereoCapture


def record(path, frames, fps=20.0):
    h, w = frames[0].shape[:2]
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert out.isOpened()
    for f in frames:
        out.write(f)
    out.release()


def flat(value, w=64, h=48):
    return np.full((h, w, 3), value, np.uint8)


def test_two_files(tmp_path):
    record(tmp_path / "l.avi", [flat(10 * k) for k in range(5)])
    record(tmp_path / "r.avi", [flat(200 - 10 * k) for k in range(5)])
    with StereoCapture(tmp_path / "l.avi", tmp_path / "r.avi") as cap:
        frames = list(cap)
    assert len(frames) == 5
    assert [f.timestamp for f in frames] == pytest.approx([0.0, 0.05, 0.1, 0.15, 0.2])
    for k, f in enumerate(frames):
        assert f.left.shape == (48, 64, 3) and f.index == k
        assert abs(float(f.left.mean()) - 10 * k) < 4 and abs(float(f.right.mean()) - (200 - 10 * k)) < 4


def test_side_by_side_file(tmp_path):
    sbs = [np.concatenate([flat(30), flat(220)], axis=1) for _ in range(3)]
    record(tmp_path / "sbs.avi", sbs, fps=10.0)
    with StereoCapture(tmp_path / "sbs.avi") as cap:
        assert cap.side_by_side
        frames = list(cap)
    assert len(frames) == 3 and frames[2].timestamp == pytest.approx(0.2)
    assert frames[0].left.shape == (48, 64, 3) == frames[0].right.shape
    assert abs(float(frames[0].left.mean()) - 30) < 4 and abs(float(frames[0].right.mean()) - 220) < 4


def test_missing_source(tmp_path):
    with pytest.raises(CaptureError, match="cannot open"):
        StereoCapture(tmp_path / "none.avi")
