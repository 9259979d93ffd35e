"""The onboard runner's position between two position samples (and through a short gap in them).

The autopilot's position telemetry comes at 30-50 Hz and can stop (a lost optical-flow or vision
fix, a radio burst); its attitude keeps coming at 100 Hz, and the runner knows the thrust it
commands. Between two positions the runner integrates eq. (7) of the controller's own model,
v' = (T / m) R e3 - g e3, with R the autopilot's reported attitude and T the commanded thrust, from
the last position sample. This is what keeps position control running while the telemetry is
missing: the error grows with the square of the gap (about 0.2 m/s^2 of model error gives 4 cm
after 0.6 s), so it is trusted only for the short gaps the failsafe allows before a landing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mpc_teleop.state import rotation

FloatArray = NDArray[np.float64]


@dataclass
class Prediction:
    """A predicted translational state (world ENU)."""

    time: float  # s
    position: FloatArray  # m
    velocity: FloatArray  # m/s


class DeadReckoning:
    """Eq. (7) integrated from the last position sample.

    Args:
        mass: the controller's vehicle mass, kg.
        gravity: m/s^2.
        max_step: a longer interval between two calls is split into steps of this size, s.
    """

    def __init__(self, mass: float, gravity: float, max_step: float = 0.01) -> None:
        self.mass = mass
        self.gravity = gravity
        self.max_step = max_step
        self.state: Prediction | None = None
        self.since: float | None = None  # time of the sample the prediction started from, s

    def reset(self, time: float, position: FloatArray, velocity: FloatArray) -> Prediction:
        """Start again from a measured position and velocity at ``time``."""
        self.state = Prediction(time, np.array(position, dtype=float), np.array(velocity, dtype=float))
        self.since = time
        return self.state

    def predict(self, time: float, thrust: float, roll: float, pitch: float, yaw: float) -> Prediction | None:
        """Advance to ``time`` with thrust (N) and attitude (rad, FLU / ENU) held; None before a reset."""
        s = self.state
        if s is None:
            return None
        dt = time - s.time
        if dt <= 0:
            return s
        n = max(1, int(np.ceil(dt / self.max_step)))
        h = dt / n
        acc = thrust / self.mass * rotation(roll, pitch, yaw)[:, 2] - np.array([0.0, 0.0, self.gravity])
        for _ in range(n):
            s.velocity = s.velocity + h * acc
            s.position = s.position + h * s.velocity
        s.time = time
        return s

    @property
    def age(self) -> float:
        """Time since the last measured sample, s (0 before any)."""
        if self.state is None or self.since is None:
            return 0.0
        return self.state.time - self.since
