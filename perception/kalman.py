"""Linear Kalman filter of section IV-B: IMU prediction, delayed visual-odometry pose correction.

State (10): position p and velocity v (world ENU), the accelerometer bias b (body FLU) and the
offset dpsi between the true yaw and the autopilot's yaw estimate::

    x = [p (3), v (3), b (3), dpsi]

Prediction, one IMU sample (specific force f, the autopilot's roll, pitch and yaw) over dt, with
R = R(roll, pitch, yaw + dpsi) taken from the attitude measurement (an input, as in the paper)::

    a  = R (f - b) - g e3
    p' = p + v dt + a dt^2 / 2
    v' = v + a dt
    F  = [[I, dt I, -dt^2/2 R, 0], [0, I, -dt R, 0], [0, 0, I, 0], [0, 0, 0, 1]]
    Q  = white acceleration noise q_a per axis ([[dt^3/3, dt^2/2], [dt^2/2, dt]] q_a),
         bias random walk q_b dt, yaw-offset random walk q_psi dt

Correction, a visual-odometry pose z = [p_vo, psi_vo - psi_autopilot] with H = [[I 0 0 0], [0 0 0 1]].
A pose arrives late (the image's processing time): the filter keeps a short history of its
posteriors and inputs; a measurement stamped in the past is applied at the step of its stamp and
the later inputs are propagated again, which gives exactly the estimate an on-time measurement
would have given. Innovations whose squared Mahalanobis distance y^T S^-1 y exceeds the gate (a
chi-square quantile) are rejected as outliers.

``predict`` and ``correct`` never raise on bad data: a non-finite input is skipped and counted, a
rejected measurement is returned as a :class:`Correction` with its reason.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import NDArray

from mpc_teleop.state import rotation, wrap_angle

from .errors import PerceptionError

FloatArray = NDArray[np.float64]

STATE_SIZE = 10
P, V, B, PSI = slice(0, 3), slice(3, 6), slice(6, 9), 9


class EstimationError(PerceptionError, ValueError):
    """A state estimator was configured or initialised with bad values."""


@dataclass(frozen=True)
class KalmanParams:
    """Noise model and gating of the filter (defaults tuned for :mod:`hardware.sim.imu`'s IMU and the
    stereo odometry of :mod:`perception.vo`)."""

    gravity: float = 9.81  # g, m/s^2
    accel_noise_density: float = 0.03  # sqrt(q_a), white acceleration noise, m/s^2/sqrt(Hz)
    bias_walk: float = 3e-3  # sqrt(q_b), accelerometer bias random walk, m/s^2/sqrt(s)
    yaw_offset_walk: float = 5e-3  # sqrt(q_psi), yaw-offset random walk, rad/sqrt(s)
    position_noise: float = 0.03  # std of a visual-odometry position, m
    yaw_noise: float = 0.02  # std of a visual-odometry yaw, rad
    initial_position_std: float = 0.02  # m
    initial_velocity_std: float = 0.05  # m/s
    initial_bias_std: float = 0.1  # m/s^2
    initial_yaw_offset_std: float = 0.05  # rad
    gate: float = 18.47  # squared Mahalanobis gate, chi-square(4 dof) at 99.9 %
    history: float = 1.0  # how far back a late measurement is still applied, s
    time_tolerance: float = 6e-3  # a stamp this close to a filter step is applied at that step, s

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise EstimationError(f"KalmanParams.{f.name} = {value!r}: expected a finite number")
            strict = f.name in ("gravity", "position_noise", "yaw_noise", "gate", "history", "time_tolerance")
            if value < 0 or (strict and value <= 0):
                bound = "(0, inf)" if strict else "[0, inf)"
                raise EstimationError(f"KalmanParams.{f.name} = {value!r}: allowed range is {bound}")
            object.__setattr__(self, f.name, float(value))


@dataclass(frozen=True)
class InertialInput:
    """One IMU sample as the filter uses it.

    Attributes:
        time: s.
        specific_force: accelerometer f, body FLU, m/s^2.
        roll: the autopilot's roll, rad.
        pitch: the autopilot's pitch, rad.
        yaw: the autopilot's yaw, rad.
    """

    time: float
    specific_force: FloatArray
    roll: float
    pitch: float
    yaw: float


@dataclass(frozen=True)
class PoseMeasurement:
    """A visual-odometry pose of the body, stamped with its image's time.

    Attributes:
        time: when the image was taken, s.
        position: body position, world ENU, m.
        yaw: body yaw, rad.
        autopilot_yaw: the autopilot's yaw at ``time``, rad (the yaw offset is measured against it).
        position_std: std of the position, m (None: the filter's default).
        yaw_std: std of the yaw, rad (None: the filter's default).
    """

    time: float
    position: FloatArray
    yaw: float
    autopilot_yaw: float
    position_std: float | None = None
    yaw_std: float | None = None


@dataclass(frozen=True)
class Correction:
    """What became of a measurement.

    Attributes:
        accepted: it corrected the estimate.
        reason: "ok", "outlier", "too old", "in the future", "no filter step at its time",
            "non-finite".
        mahalanobis2: y^T S^-1 y of its innovation (nan when not computed).
        delay: how long after its stamp it arrived, s.
        replayed: filter steps propagated again after it.
    """

    accepted: bool
    reason: str
    mahalanobis2: float = math.nan
    delay: float = 0.0
    replayed: int = 0


@dataclass
class _Step:
    """One filter step in the history: its input, posterior and the measurements applied at it."""

    time: float
    u: InertialInput | None
    x: FloatArray
    P: FloatArray
    measurements: list[PoseMeasurement] = field(default_factory=list)


def measurement_matrix() -> FloatArray:
    """H, (4, 10): position and yaw offset."""
    h = np.zeros((4, STATE_SIZE))
    h[0:3, P] = np.eye(3)
    h[3, PSI] = 1.0
    return h


class KalmanFilter:
    """The filter. Construct at a known pose (the paper's inertial frame is the initial IMU frame;
    here the MAV starts at the trajectory's known first point).

    Args:
        params: noise model, gate, history length.
        time: time of the initial state, s.
        position: initial position, world ENU, m.
        velocity: initial velocity, m/s.
        yaw_offset: initial dpsi, true yaw minus the autopilot's, rad.
    """

    def __init__(
        self,
        params: KalmanParams | None = None,
        time: float = 0.0,
        position: FloatArray | None = None,
        velocity: FloatArray | None = None,
        yaw_offset: float = 0.0,
    ) -> None:
        self.params = p = params or KalmanParams()
        x = np.zeros(STATE_SIZE)
        if position is not None:
            x[P] = _vector3(position, "position")
        if velocity is not None:
            x[V] = _vector3(velocity, "velocity")
        if not math.isfinite(yaw_offset):
            raise EstimationError(f"yaw_offset must be finite, got {yaw_offset!r}")
        x[PSI] = float(wrap_angle(yaw_offset))
        std = np.r_[
            [p.initial_position_std] * 3,
            [p.initial_velocity_std] * 3,
            [p.initial_bias_std] * 3,
            p.initial_yaw_offset_std,
        ]
        self._h = measurement_matrix()
        self._history: deque[_Step] = deque([_Step(float(time), None, x, np.diag(std**2))])
        self.skipped_inputs = 0
        self.accepted = 0
        self.rejected = 0

    # -- state --------------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Time of the current estimate, s."""
        return self._history[-1].time

    @property
    def x(self) -> FloatArray:
        """State [p, v, b, dpsi] (a copy)."""
        return self._history[-1].x.copy()

    @property
    def P(self) -> FloatArray:  # noqa: N802 - the filter's own letter
        """Covariance (10, 10) (a copy)."""
        return self._history[-1].P.copy()

    @property
    def position(self) -> FloatArray:
        return self._history[-1].x[P].copy()

    @property
    def velocity(self) -> FloatArray:
        return self._history[-1].x[V].copy()

    @property
    def accel_bias(self) -> FloatArray:
        return self._history[-1].x[B].copy()

    @property
    def yaw_offset(self) -> float:
        return float(self._history[-1].x[PSI])

    @property
    def position_covariance_trace(self) -> float:
        """trace of the position block of P, m^2."""
        return float(np.trace(self._history[-1].P[P, P]))

    def yaw(self, autopilot_yaw: float) -> float:
        """The fused yaw: the autopilot's yaw plus the estimated offset, rad."""
        return float(wrap_angle(autopilot_yaw + self.yaw_offset))

    # -- prediction ---------------------------------------------------------------------------------
    def transition(
        self, x: FloatArray, u: InertialInput, dt: float
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """x_{k+1}, F and Q for one input over ``dt`` (pure: no state changes)."""
        p = self.params
        r = rotation(u.roll, u.pitch, u.yaw + x[PSI])
        a = r @ (np.asarray(u.specific_force, dtype=float) - x[B]) - np.array([0.0, 0.0, p.gravity])
        xn = x.copy()
        xn[P] = x[P] + x[V] * dt + 0.5 * a * dt * dt
        xn[V] = x[V] + a * dt
        f = np.eye(STATE_SIZE)
        f[P, V] = dt * np.eye(3)
        f[P, B] = -0.5 * dt * dt * r
        f[V, B] = -dt * r
        qa = p.accel_noise_density**2
        q = np.zeros((STATE_SIZE, STATE_SIZE))
        q[P, P] = qa * dt**3 / 3 * np.eye(3)
        q[P, V] = q[V, P] = qa * dt**2 / 2 * np.eye(3)
        q[V, V] = qa * dt * np.eye(3)
        q[B, B] = p.bias_walk**2 * dt * np.eye(3)
        q[PSI, PSI] = p.yaw_offset_walk**2 * dt
        return xn, f, q

    def predict(self, u: InertialInput) -> bool:
        """Propagate to ``u.time`` with the IMU sample ``u``; False (and nothing done) when the
        sample is not finite or not after the current estimate."""
        last = self._history[-1]
        dt = float(u.time) - last.time
        finite = np.all(np.isfinite(u.specific_force)) and math.isfinite(u.roll + u.pitch + u.yaw + u.time)
        if not finite or dt <= 0.0:
            self.skipped_inputs += 1
            return False
        x, pm = self._propagate(last.x, last.P, u, dt)
        self._history.append(_Step(float(u.time), u, x, pm))
        horizon = self._history[-1].time - self.params.history
        while len(self._history) > 2 and self._history[1].time < horizon:
            self._history.popleft()
        return True

    def _propagate(
        self, x: FloatArray, pm: FloatArray, u: InertialInput, dt: float
    ) -> tuple[FloatArray, FloatArray]:
        xn, f, q = self.transition(x, u, dt)
        return xn, f @ pm @ f.T + q

    # -- correction ---------------------------------------------------------------------------------
    def innovation(self, x: FloatArray, pm: FloatArray, z: PoseMeasurement) -> tuple[FloatArray, FloatArray]:
        """Innovation y and its covariance S of ``z`` against the state (x, P)."""
        p = self.params
        pos_std = p.position_noise if z.position_std is None else z.position_std
        yaw_std = p.yaw_noise if z.yaw_std is None else z.yaw_std
        rm = np.diag([pos_std**2] * 3 + [yaw_std**2])
        offset = float(wrap_angle(z.yaw - z.autopilot_yaw))
        y = np.r_[np.asarray(z.position, dtype=float) - x[P], float(wrap_angle(offset - x[PSI]))]
        s = self._h @ pm @ self._h.T + rm
        return y, s

    def _update(
        self, x: FloatArray, pm: FloatArray, y: FloatArray, s: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        h = self._h
        k = np.linalg.solve(s, h @ pm).T  # K = P H^T S^-1 (S symmetric)
        xn = x + k @ y
        xn[PSI] = float(wrap_angle(xn[PSI]))
        ikh = np.eye(STATE_SIZE) - k @ h
        # Joseph form: stays symmetric positive definite under rounding
        rm = s - h @ pm @ h.T
        pn = ikh @ pm @ ikh.T + k @ rm @ k.T
        return xn, 0.5 * (pn + pn.T)

    def correct(self, z: PoseMeasurement) -> Correction:
        """Apply a pose measurement stamped ``z.time`` (now or in the recent past)."""
        hist = self._history
        now = hist[-1].time
        delay = now - float(z.time)
        tol = self.params.time_tolerance
        finite = np.all(np.isfinite(z.position)) and math.isfinite(z.yaw + z.autopilot_yaw + z.time)
        if not finite:
            self.rejected += 1
            return Correction(False, "non-finite", delay=delay)
        if z.time > now + tol:
            self.rejected += 1
            return Correction(False, "in the future", delay=delay)
        if z.time < hist[0].time - tol:
            self.rejected += 1
            return Correction(False, "too old", delay=delay)
        times = np.fromiter((s.time for s in hist), float, len(hist))
        j = int(np.argmin(np.abs(times - z.time)))
        if abs(times[j] - z.time) > tol:
            self.rejected += 1
            return Correction(False, "no filter step at its time", delay=delay)
        step = hist[j]
        y, s = self.innovation(step.x, step.P, z)
        try:
            d2 = float(y @ np.linalg.solve(s, y))
        except np.linalg.LinAlgError:
            self.rejected += 1
            return Correction(False, "non-finite", delay=delay)
        if not d2 <= self.params.gate:
            self.rejected += 1
            return Correction(False, "outlier", d2, delay)
        step.x, step.P = self._update(step.x, step.P, y, s)
        step.measurements.append(z)
        replayed = self._replay(j)
        self.accepted += 1
        return Correction(True, "ok", d2, delay, replayed)

    def _replay(self, j: int) -> int:
        """Propagate again every step after ``j`` (and re-apply what was applied there)."""
        hist = self._history
        for i in range(j + 1, len(hist)):
            prev, step = hist[i - 1], hist[i]
            if step.u is None:  # only the oldest step has no input
                continue
            x, pm = self._propagate(prev.x, prev.P, step.u, step.time - prev.time)
            for z in step.measurements:
                y, s = self.innovation(x, pm, z)
                x, pm = self._update(x, pm, y, s)
            step.x, step.P = x, pm
        return len(hist) - 1 - j


def _vector3(value: FloatArray, name: str) -> FloatArray:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise EstimationError(f"{name} must be 3 finite numbers, got {value!r}")
    return v.copy()
