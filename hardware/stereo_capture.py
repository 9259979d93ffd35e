"""Stereo capture with OpenCV: two devices, one side-by-side device, or recorded video files.

Every source yields :class:`StereoFrame` (left, right, timestamp). Live devices are stamped with the
monotonic clock when both grabs returned (``grab()`` on both first, then ``retrieve()``, so the two
exposures are as close as the driver allows); the grab skew is kept in the frame. Recorded files are
stamped from their frame rate (frame k at k / fps), so a replay gives the same timestamps every time.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from perception.errors import FrameError


class CaptureError(FrameError):
    """A camera or video file could not be opened or read."""


@dataclass(frozen=True)
class StereoFrame:
    left: NDArray[np.uint8]
    right: NDArray[np.uint8]
    timestamp: float  # s (monotonic clock for devices, k / fps for files)
    index: int  # frame counter from 0
    skew: float = 0.0  # time between the two grabs, s (0 for side-by-side and files)


def _open(source: int | str | Path, width: int | None, height: int | None, fps: float | None) -> Any:
    import cv2

    cap = cv2.VideoCapture(str(source) if isinstance(source, Path) else source)
    if not cap.isOpened():
        raise CaptureError(f"cannot open video source {source!r}")
    if isinstance(source, int):
        if width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        if fps:
            cap.set(cv2.CAP_PROP_FPS, fps)
    return cap


class StereoCapture:
    """A stereo source.

    Args:
        left: device index or video file of the left camera, or of the side-by-side stream.
        right: device index or file of the right camera; None for a side-by-side source.
        width, height, fps: requested device mode (ignored for files).
        replay: True for recorded files (timestamps from the frame rate); default: True when
            ``left`` is a path.
    """

    def __init__(
        self,
        left: int | str | Path,
        right: int | str | Path | None = None,
        *,
        width: int | None = None,
        height: int | None = None,
        fps: float | None = None,
        replay: bool | None = None,
    ) -> None:
        import cv2

        self.replay = (not isinstance(left, int)) if replay is None else replay
        self.caps = [_open(left, width, height, fps)]
        if right is not None:
            self.caps.append(_open(right, width, height, fps))
        rate = self.caps[0].get(cv2.CAP_PROP_FPS)
        self.fps = float(rate) if rate and rate > 0 else float(fps or 30.0)
        self.index = 0

    @property
    def side_by_side(self) -> bool:
        return len(self.caps) == 1

    def read(self) -> StereoFrame | None:
        """The next frame pair; None at the end of a recording (or a device that stopped)."""
        t0 = time.monotonic()
        if not all(cap.grab() for cap in self.caps):
            return None
        t1 = time.monotonic()
        images = []
        for cap in self.caps:
            ok, img = cap.retrieve()
            if not ok:
                return None
            images.append(img)
        if self.side_by_side:
            img = images[0]
            if img.shape[1] % 2:
                raise CaptureError(f"side-by-side frame of odd width {img.shape[1]}")
            half = img.shape[1] // 2
            left, right = img[:, :half], img[:, half:]
        else:
            left, right = images
            if left.shape != right.shape:
                raise CaptureError(f"left and right frames differ in size: {left.shape} vs {right.shape}")
        stamp = self.index / self.fps if self.replay else t1
        frame = StereoFrame(
            left, right, stamp, self.index, 0.0 if self.side_by_side or self.replay else t1 - t0
        )
        self.index += 1
        return frame

    def __iter__(self) -> Iterator[StereoFrame]:
        while (frame := self.read()) is not None:
            yield frame

    def close(self) -> None:
        for cap in self.caps:
            cap.release()

    def __enter__(self) -> StereoCapture:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
