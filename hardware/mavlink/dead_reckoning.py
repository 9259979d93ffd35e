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

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mpc_teleop.state import VehicleState, rotation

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


class PredictedAutopilotState:
    """The autopilot's position telemetry as the runtime's state source, predicted between samples
    and through a gap (see the module docstring).

    Messages: :class:`~perception.messages.PoseSample` (LOCAL_POSITION_NED) restarts the prediction;
    :class:`~perception.messages.AttitudeSample` gives the attitude; the thrust is the one that holds
    the height at that attitude, T = m g / (cos(roll) cos(pitch)). The state is ``healthy`` while
    the newest pose is at most ``timeout`` old, and the prediction flagged unhealthy after that (the
    controller brakes along the path on it: position control goes on); :class:`HoldBudget` bounds
    how long.

    Args:
        mass: the controller's vehicle mass, kg.
        gravity: m/s^2.
        timeout: pose age at which the state stops being healthy, s.
    """

    def __init__(self, mass: float, gravity: float, timeout: float = 0.3) -> None:
        self.timeout = timeout
        self.mass, self.gravity = mass, gravity
        self.dr = DeadReckoning(mass, gravity)
        self.pose: Any = None
        self.attitude: Any = None
        self._fresh = False

    def feed(self, message: Any) -> None:
        from perception.messages import AttitudeSample, PoseSample

        if isinstance(message, PoseSample):
            if self.pose is None or message.time >= self.pose.time:
                self.pose = message
                self._fresh = True
        elif isinstance(message, AttitudeSample):
            self.attitude = message

    def state(self, now: float) -> VehicleState | None:
        p, a = self.pose, self.attitude
        if p is None or a is None:
            return None
        age = now - p.time
        if self._fresh:
            self._fresh = False
            lag = min(max(age, 0.0), self.timeout)
            pred = self.dr.reset(now, p.position + lag * p.velocity, p.velocity)
        else:
            tilt = max(math.cos(a.roll) * math.cos(a.pitch), 0.5)
            got = self.dr.predict(now, self.mass * self.gravity / tilt, a.roll, a.pitch, a.yaw)
            pred = got if got is not None else self.dr.reset(now, p.position, p.velocity)
        return VehicleState(
            now,
            pred.position.copy(),
            pred.velocity.copy(),
            a.yaw,
            a.roll,
            a.pitch,
            healthy=age <= self.timeout + 1e-9,
        )


class HoldBudget:
    """A state source whose unhealthy state is flown for at most ``hold_time``: while the state is
    unhealthy the controller brakes and holds on it (position control goes on); unhealthy for longer
    (position telemetry still missing, visual odometry still lost), the state is None and the
    runtime hands the landing to the autopilot.

    Args:
        source: the state source (the predicted autopilot pose, or the on-board estimator).
        hold_time: s.
    """

    def __init__(self, source: Any, hold_time: float = 2.0) -> None:
        self.source = source
        self.hold_time = hold_time
        self.unhealthy_since: float | None = None
        self.expired = False

    def feed(self, message: Any) -> None:
        self.source.feed(message)

    def state(self, now: float) -> VehicleState | None:
        s = self.source.state(now)
        if s is not None and s.healthy:
            self.unhealthy_since = None
            return s
        if self.unhealthy_since is None:
            self.unhealthy_since = now
        if now - self.unhealthy_since > self.hold_time + 1e-9:
            self.expired = True
            return None
        return s

    def __getattr__(self, name: str) -> Any:  # metrics(), position_covariance... of the source
        return getattr(self.source, name)
