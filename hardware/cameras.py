"""Stereo cameras as sensor sources of the on-board runtime (``poll(now)`` -> stereo frames).

- :class:`TransportCamera`: the simulated autopilot's camera over the camera transport
  (``--camera sim://HOST:PORT``, :mod:`hardware.camera_transport`); its frames are stamped on the
  autopilot's clock already. In lockstep, :meth:`TransportCamera.poll` waits until the server's
  clock reached ``now``, so every frame exposed by then is seen in this period, on every run.
- :class:`DeviceCamera`: a real rig through OpenCV (``--camera DEVICE --calibration FILE``,
  :class:`hardware.stereo_capture.StereoCapture`): two device indices (``0,1``), one side-by-side
  device (``0``) or a recorded file; frames are grabbed in a thread and their monotonic stamps
  mapped to the autopilot's clock by the link (``clock``).

Both emit :class:`perception.messages.StereoFrame` with the calibration and the rig's mounting on
the body (default: looking along the body +x axis, level, at the body origin).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from perception.messages import StereoFrame, camera_mount
from perception.stereo import StereoCalibration

from .camera_transport import FrameClient, TransportError


class TransportCamera:
    """Frames from ``sim://HOST:PORT`` (see the module docstring).

    Args:
        url: the camera stream.
        lockstep: wait for the server's clock each period.
        timeout: connect timeout, and the longest wait for the clock in lockstep, s.
    """

    def __init__(self, url: str, lockstep: bool = False, timeout: float = 30.0) -> None:
        self.client = FrameClient(url, timeout=timeout)
        self.lockstep = lockstep
        self.timeout = timeout
        self.calibration = self.client.calibration
        self.mount = self.client.body_to_camera
        self.late = 0  # lockstep periods whose clock did not come in time

    def poll(self, now: float) -> list[StereoFrame]:
        if self.lockstep and not self.client.closed and not self.client.wait_until(now, self.timeout):
            self.late += 1
        return [
            StereoFrame(f.left, f.right, f.stamp, self.calibration, self.mount, index=f.index, skew=f.skew)
            for f in self.client.poll()
        ]

    def close(self) -> None:
        self.client.close()


def parse_device(spec: str) -> tuple[int | str | Path, int | str | Path | None]:
    """``0`` (side-by-side device), ``0,1`` (two devices) or a file path -> StereoCapture's arguments."""
    parts = spec.split(",")
    if len(parts) == 2 and all(p.strip().isdigit() for p in parts):
        return int(parts[0]), int(parts[1])
    if spec.strip().isdigit():
        return int(spec), None
    path = Path(spec)
    if not path.exists():
        raise TransportError(f"camera {spec!r}: not a device index (0 or 0,1) nor an existing file")
    return path, None


class DeviceCamera:
    """A real stereo rig, grabbed in a thread (see the module docstring).

    Args:
        spec: ``0``, ``0,1`` or a video file (side by side).
        calibration: the rig's calibration file (OpenCV FileStorage: K1, D1, K2, D2, R, T, image size).
        clock: maps a ``time.monotonic()`` stamp to the autopilot's clock, s.
        mount: 4x4 T_body_cam of the left camera (default :func:`camera_mount`).
        max_frames: frames kept between two polls (the oldest are dropped).
    """

    def __init__(
        self,
        spec: str,
        calibration: str | Path,
        clock: Callable[[float], float],
        mount: NDArray[np.float64] | None = None,
        max_frames: int = 4,
    ) -> None:
        from .stereo_capture import StereoCapture

        self.calibration = StereoCalibration.load(calibration)
        left, right = parse_device(spec)
        self.capture = StereoCapture(left, right)
        self.clock = clock
        self.mount = camera_mount() if mount is None else np.asarray(mount, dtype=float)
        self._frames: deque[StereoFrame] = deque(maxlen=max_frames)
        self._lock = threading.Lock()
        self._stop = False
        self.error: str | None = None
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._grab, name="stereo-capture", daemon=True)
        self._thread.start()

    def _grab(self) -> None:
        w, h = self.calibration.image_size
        try:
            while not self._stop:
                frame = self.capture.read()
                if frame is None:
                    break
                if frame.left.shape[1] != w or frame.left.shape[0] != h:
                    raise TransportError(
                        f"camera gives {frame.left.shape[1]}x{frame.left.shape[0]} images, "
                        f"the calibration is for {w}x{h}"
                    )
                stamp = frame.timestamp if not self.capture.replay else self._t0 + frame.timestamp
                msg = StereoFrame(
                    frame.left, frame.right, self.clock(stamp), self.calibration, self.mount,
                    index=frame.index, skew=frame.skew,
                )  # fmt: skip
                with self._lock:
                    self._frames.append(msg)
        except Exception as exc:  # a camera that fails is data: the map and the odometry go stale
            self.error = f"{type(exc).__name__}: {exc}"

    def poll(self, now: float) -> list[StereoFrame]:
        with self._lock:
            out = list(self._frames)
            self._frames.clear()
        return out

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2.0)
        self.capture.close()


def open_camera(
    spec: str,
    calibration: str | Path | None,
    clock: Callable[[float], float],
    lockstep: bool = False,
) -> Any:
    """The camera source of ``--camera``: ``sim://HOST:PORT`` or a device with ``--calibration``."""
    if spec.startswith("sim://"):
        return TransportCamera(spec, lockstep=lockstep)
    if calibration is None:
        raise TransportError(f"--camera {spec} needs --calibration FILE (the rig's stereo calibration)")
    return DeviceCamera(spec, calibration, clock)
