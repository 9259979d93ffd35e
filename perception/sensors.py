"""What perception needs of a stereo camera (``hardware.sim.camera.StereoCamera`` is one; a real
rig behind ``hardware.stereo_capture`` is another)."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class StereoSource(Protocol):
    """A synchronised stereo pair at a given body pose (world ENU, m and rad)."""

    def render(
        self, position: FloatArray, yaw: float, pitch: float = 0.0, roll: float = 0.0, time: float = 0.0
    ) -> Any:
        """The stereo frame seen from that pose at ``time`` (a ``StereoFrame``)."""
        ...

    def poses(
        self, position: FloatArray, yaw: float, pitch: float = 0.0, roll: float = 0.0
    ) -> tuple[FloatArray, FloatArray]:
        """World poses (4x4) of the left and right cameras for that body pose."""
        ...
