"""Linear Kalman filter of section IV-B: IMU prediction, delayed visual-odometry pose correction.

State (14): position p and velocity v (world ENU), the accelerometer bias b (body FLU), the
offset dpsi between the true yaw and the autopilot's yaw estimate, and the drift of the visual
odometry's frame: its position offset d and yaw offset dchi (the odometry reports p + d and
yaw + dchi; both take a random step each time it switches keyframes)::

    x = [p (3), v (3), b (3), dpsi, d (3), dchi]

Prediction, one IMU sample (specific force f, the autopilot's roll, pitch and yaw) over dt, with
R = R(roll, pitch, yaw + dpsi) taken from the attitude measurement (an input, as in the paper)::

    a  = R (f - b) - g e3
    p' = p + v dt + a dt^2 / 2
    v' = v + a dt
    F  = [[I, dt I, -dt^2/2 R, 0], [0, I, -dt R, 0], [0, 0, I, 0], [0, 0, 0, 1]]
    Q  = white acceleration noise q_a per axis ([[dt^3/3, dt^2/2], [dt^2/2, dt]] q_a),
         bias random walk q_b dt, yaw-offset random walk q_psi dt, a small odometry drift
         at rest q_dt dt per axis

Corrections:

- a visual-odometry pose z = [p_vo, psi_vo - psi_autopilot], H = [[I 0 0 0 I 0], [0 0 0 1 0 1]]:
  the odometry measures the position in its own frame, so it constrains velocity and the position
  relative to where it started, not the absolute position; the absolute uncertainty grows with
  the distance flown, as the odometry's true error does (fusing its poses as absolute positions
  would make the filter grow confident of a position that in fact drifts);
- a height z = p_z from the downward telemeter (the floor is the reference), H = e_z: bounds the
  vertical drift;
- a keyframe switch after the odometry moved a distance s from its previous keyframe: its drift
  takes a step, P_dd += q_d s I and P_chichi += q_chi s (a keyframe-based odometry drifts only at
  its switches; within a keyframe its poses are trusted as the true motion);
- an odometry anchor (the odometry started a keyframe at the fused estimate, after a loss): the
  frame offset becomes d = a - p (a the anchor), so its error is minus the position's, e_d = -e_p;
  the covariance is mapped through that reset exactly (d is fully anti-correlated with p).
A pose arrives late (the image's processing time): the filter keeps a short history of its
posteriors and inputs; a measurement stamped in the past is applied at the step of its stamp and
the later inputs are propagated again, which gives exactly the estimate an on-time measurement
would have given. Innovations whose squared Mahalanobis distance y^T S^-1 y exceeds the gate (a
chi-square quantile) are rejected as outliers.

``predict`` and ``correct`` never raise on bad data: a non-finite or absurd input (a value that is not
a number, a prediction over more than :data:`MAX_PREDICT_GAP`, a specific force beyond
:data:`MAX_SPECIFIC_FORCE`) is skipped and counted, a rejected measurement (non-finite, a standard
deviation outside (0, :data:`MAX_STD`]) is returned as a :class:`Correction` with its reason, and a
step whose result would not be finite is not taken: the state stays finite and the covariance
positive semi-definite.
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

#: a prediction over a longer gap is skipped (the estimate is lost; the filter must be started again), s
MAX_PREDICT_GAP = 10.0
#: an accelerometer reading beyond this is a corrupted sample, m/s^2
MAX_SPECIFIC_FORCE = 1e3
#: a measurement standard deviation beyond this is refused (m for positions, rad for yaws)
MAX_STD = 1e3
_MAX_ANGLE = 1e4  # rad
_MAX_POSITION = 1e7  # m: a measured position beyond this is a corrupted sample


def _finite(*values: object) -> bool:
    """Every value a finite real number (arrays element-wise); never raises."""
    try:
        arr = np.concatenate([np.asarray(v, dtype=float).reshape(-1) for v in values])
    except Exception:  # not numbers at all
        return False
    return bool(np.all(np.isfinite(arr)))


def _std_ok(std: object) -> bool:
    return std is None or (_finite(std) and 0.0 < float(std) <= MAX_STD)  # type: ignore[arg-type]


STATE_SIZE = 14
P, V, B, PSI, D, CHI = slice(0, 3), slice(3, 6), slice(6, 9), 9, slice(10, 13), 13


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
    drift_walk: float = (
        0.04  # sqrt(q_d), odometry drift per axis per keyframe switch, m/sqrt(m between keyframes)
    )
    drift_time_walk: float = 1e-3  # sqrt(q_dt), odometry drift within a keyframe, m/sqrt(s)
    yaw_drift_walk: float = 0.01  # sqrt(q_chi), odometry yaw drift per switch, rad/sqrt(m between keyframes)
    position_noise: float = 0.03  # std of a visual-odometry position, m
    yaw_noise: float = 0.02  # std of a visual-odometry yaw, rad
    height_noise: float = 0.03  # std of a telemeter height, m
    initial_position_std: float = 0.02  # m
    initial_velocity_std: float = 0.05  # m/s
    initial_bias_std: float = 0.1  # m/s^2
    initial_yaw_offset_std: float = 0.05  # rad
    initial_drift_std: float = 0.0  # the odometry starts at the known first pose, m and rad
    gate: float = 18.47  # squared Mahalanobis gate of a pose, chi-square(4 dof) at 99.9 %
    height_gate: float = 10.83  # squared Mahalanobis gate of a height, chi-square(1 dof) at 99.9 %
    history: float = 1.0  # how far back a late measurement is still applied, s
    time_tolerance: float = 6e-3  # a stamp this close to a filter step is applied at that step, s

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise EstimationError(f"KalmanParams.{f.name} = {value!r}: expected a finite number")
            strict = f.name in (
                "gravity",
                "position_noise",
                "yaw_noise",
                "height_noise",
                "gate",
                "height_gate",
                "history",
                "time_tolerance",
            )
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
        position: body position in the odometry's frame (world ENU axes, offset by its drift), m.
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
class HeightMeasurement:
    """Height of the body above the floor plane z = 0, from the downward telemeter (its range
    already tilt-compensated and the floor height added).

    Attributes:
        time: s.
        height: body z, world ENU, m.
        std: its std, m (None: the filter's default).
    """

    time: float
    height: float
    std: float | None = None


@dataclass(frozen=True)
class VoAnchor:
    """The odometry (re)started its frame at a pose given by the filter: from here on its poses are
    relative to that anchor.

    Attributes:
        time: the image's time, s (a filter step).
        position: body position the odometry started at, m.
        yaw: body yaw it started at, rad.
        autopilot_yaw: the autopilot's yaw at ``time``, rad.
    """

    time: float
    position: FloatArray
    yaw: float
    autopilot_yaw: float


@dataclass(frozen=True)
class KeyframeSwitch:
    """The odometry took a new keyframe ``distance`` metres from its previous one, at the image
    stamped ``time``: its later poses carry a new drift step.

    Attributes:
        time: the image's time, s (its pose is applied before the switch).
        distance: from the previous keyframe, m.
    """

    time: float
    distance: float


Measurement = PoseMeasurement | HeightMeasurement | VoAnchor | KeyframeSwitch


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
    measurements: list[Measurement] = field(default_factory=list)


def measurement_matrix() -> FloatArray:
    """H of a pose, (4, 14): position in the odometry's frame and its yaw offset."""
    h = np.zeros((4, STATE_SIZE))
    h[0:3, P] = np.eye(3)
    h[0:3, D] = np.eye(3)
    h[3, PSI] = 1.0
    h[3, CHI] = 1.0
    return h


def height_matrix() -> FloatArray:
    """H of a height, (1, 14)."""
    h = np.zeros((1, STATE_SIZE))
    h[0, 2] = 1.0
    return h


def anchor_matrix() -> FloatArray:
    """J of an odometry anchor, e <- J e: e_d = -e_p, e_chi = -e_dpsi, the rest unchanged."""
    j = np.eye(STATE_SIZE)
    j[D, D] = 0.0
    j[D, P] = -np.eye(3)
    j[CHI, CHI] = 0.0
    j[CHI, PSI] = -1.0
    return j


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
            [p.initial_drift_std] * 4,
        ]
        self._h = measurement_matrix()
        self._h_height = height_matrix()
        self._j_anchor = anchor_matrix()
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
    def odometry_drift(self) -> FloatArray:
        """d, the offset of the odometry's frame, m (a copy)."""
        return self._history[-1].x[D].copy()

    @property
    def position_covariance(self) -> FloatArray:
        """The position block of P, (3, 3), m^2 (a copy)."""
        return self._history[-1].P[P, P].copy()

    @property
    def position_covariance_trace(self) -> float:
        """trace of the position block of P, m^2: how well the absolute position is known."""
        return float(np.trace(self._history[-1].P[P, P]))

    @property
    def local_position_covariance_trace(self) -> float:
        """trace of the covariance of p + d, m^2: how well the position is known relative to what the
        odometry (and a map built along with it) saw recently; it stays small while the odometry
        tracks, grows fast when only the IMU is left."""
        pm = self._history[-1].P
        return float(np.trace(pm[P, P] + pm[D, D] + pm[P, D] + pm[D, P]))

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
        q[D, D] = p.drift_time_walk**2 * dt * np.eye(3)
        return xn, f, q

    def predict(self, u: InertialInput) -> bool:
        """Propagate to ``u.time`` with the IMU sample ``u``; False (and nothing done) when the
        sample is not finite or not after the current estimate."""
        last = self._history[-1]
        usable = (
            _finite(u.specific_force, u.roll, u.pitch, u.yaw, u.time)
            and np.asarray(u.specific_force, dtype=float).shape == (3,)
            and float(np.max(np.abs(u.specific_force))) <= MAX_SPECIFIC_FORCE
            and max(abs(float(u.roll)), abs(float(u.pitch)), abs(float(u.yaw))) <= _MAX_ANGLE
        )
        dt = float(u.time) - last.time if usable else math.nan
        if not usable or not 0.0 < dt <= MAX_PREDICT_GAP:
            self.skipped_inputs += 1
            return False
        x, pm = self._propagate(last.x, last.P, u, dt)
        if not _finite(x, pm):
            self.skipped_inputs += 1
            return False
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
    def _model(
        self, x: FloatArray, z: PoseMeasurement | HeightMeasurement
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Innovation y, H and R of a measurement against the state x."""
        p = self.params
        if isinstance(z, HeightMeasurement):
            std = p.height_noise if z.std is None else z.std
            return np.array([float(z.height) - x[2]]), self._h_height, np.array([[std * std]])
        pos_std = p.position_noise if z.position_std is None else z.position_std
        yaw_std = p.yaw_noise if z.yaw_std is None else z.yaw_std
        rm = np.diag([pos_std**2] * 3 + [yaw_std**2])
        offset = float(wrap_angle(z.yaw - z.autopilot_yaw))
        y = np.r_[
            np.asarray(z.position, dtype=float) - x[P] - x[D], float(wrap_angle(offset - x[PSI] - x[CHI]))
        ]
        return y, self._h, rm

    def innovation(
        self, x: FloatArray, pm: FloatArray, z: PoseMeasurement | HeightMeasurement
    ) -> tuple[FloatArray, FloatArray]:
        """Innovation y and its covariance S of ``z`` against the state (x, P)."""
        y, h, rm = self._model(x, z)
        return y, h @ pm @ h.T + rm

    def _update(
        self, x: FloatArray, pm: FloatArray, y: FloatArray, h: FloatArray, rm: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        s = h @ pm @ h.T + rm
        k = np.linalg.solve(s, h @ pm).T  # K = P H^T S^-1 (S symmetric)
        xn = x + k @ y
        xn[PSI] = float(wrap_angle(xn[PSI]))
        xn[CHI] = float(wrap_angle(xn[CHI]))
        ikh = np.eye(STATE_SIZE) - k @ h
        # Joseph form: stays symmetric positive semi-definite under rounding
        pn = ikh @ pm @ ikh.T + k @ rm @ k.T
        return xn, 0.5 * (pn + pn.T)

    def _reset(self, x: FloatArray, pm: FloatArray, a: VoAnchor) -> tuple[FloatArray, FloatArray]:
        xn = x.copy()
        xn[D] = np.asarray(a.position, dtype=float) - x[P]
        xn[CHI] = float(wrap_angle(a.yaw - a.autopilot_yaw - x[PSI]))
        j = self._j_anchor
        pn = j @ pm @ j.T
        return xn, 0.5 * (pn + pn.T)

    def _switch(self, pm: FloatArray, k: KeyframeSwitch) -> FloatArray:
        p = self.params
        pn = pm.copy()
        s = max(float(k.distance), 0.0)
        pn[D, D] += p.drift_walk**2 * s * np.eye(3)
        pn[CHI, CHI] += p.yaw_drift_walk**2 * s
        return pn

    def _apply(self, x: FloatArray, pm: FloatArray, z: Measurement) -> tuple[FloatArray, FloatArray]:
        if isinstance(z, VoAnchor):
            return self._reset(x, pm, z)
        if isinstance(z, KeyframeSwitch):
            return x, self._switch(pm, z)
        return self._update(x, pm, *self._model(x, z))

    def _find(self, z: Measurement) -> tuple[int, Correction | None]:
        """The history step of ``z``'s stamp, or why there is none."""
        hist = self._history
        now = hist[-1].time
        delay = now - float(z.time) if _finite(z.time) else math.nan
        tol = self.params.time_tolerance
        if isinstance(z, HeightMeasurement):
            ok, stds = _finite(z.height, z.time) and abs(float(z.height)) <= _MAX_POSITION, [z.std]
        elif isinstance(z, KeyframeSwitch):
            ok, stds = _finite(z.distance, z.time), []
        else:
            ok = (
                _finite(z.position, z.yaw, z.autopilot_yaw, z.time)
                and np.size(z.position) == 3
                and float(np.max(np.abs(np.asarray(z.position, dtype=float)))) <= _MAX_POSITION
            )
            stds = [z.position_std, z.yaw_std] if isinstance(z, PoseMeasurement) else []
        if not ok:
            return -1, Correction(False, "non-finite", delay=delay)
        if not all(_std_ok(s) for s in stds):
            return -1, Correction(False, "bad std", delay=delay)
        if z.time > now + tol:
            return -1, Correction(False, "in the future", delay=delay)
        if z.time < hist[0].time - tol:
            return -1, Correction(False, "too old", delay=delay)
        times = np.fromiter((s.time for s in hist), float, len(hist))
        j = int(np.argmin(np.abs(times - z.time)))
        if abs(times[j] - z.time) > tol:
            return -1, Correction(False, "no filter step at its time", delay=delay)
        return j, None

    def correct(self, z: PoseMeasurement | HeightMeasurement) -> Correction:
        """Apply a pose or height measurement stamped ``z.time`` (now or in the recent past)."""
        j, refused = self._find(z)
        if refused is not None:
            self.rejected += 1
            return refused
        step = self._history[j]
        delay = self._history[-1].time - float(z.time)
        y, h, rm = self._model(step.x, z)
        s = h @ step.P @ h.T + rm
        try:
            d2 = float(y @ np.linalg.solve(s, y))
        except np.linalg.LinAlgError:
            self.rejected += 1
            return Correction(False, "non-finite", delay=delay)
        gate = self.params.height_gate if isinstance(z, HeightMeasurement) else self.params.gate
        if not d2 <= gate:
            self.rejected += 1
            return Correction(False, "outlier", d2, delay)
        x, pm = self._update(step.x, step.P, y, h, rm)
        if not _finite(x, pm):
            self.rejected += 1
            return Correction(False, "non-finite", d2, delay)
        step.x, step.P = x, pm
        step.measurements.append(z)
        replayed = self._replay(j)
        self.accepted += 1
        return Correction(True, "ok", d2, delay, replayed)

    def anchor(self, a: VoAnchor) -> Correction:
        """The odometry started its frame at ``a`` (a pose the filter gave it): reset d and dchi."""
        return self._event(a)

    def keyframe(self, k: KeyframeSwitch) -> Correction:
        """The odometry switched keyframes: its drift takes a step (applied at ``k.time``)."""
        return self._event(k)

    def _event(self, z: VoAnchor | KeyframeSwitch) -> Correction:
        """Apply an odometry event at its stamp (never gated) and propagate the later steps again."""
        j, refused = self._find(z)
        if refused is not None:
            return refused
        step = self._history[j]
        step.x, step.P = self._apply(step.x, step.P, z)
        step.measurements.append(z)
        replayed = self._replay(j)
        return Correction(True, "ok", delay=self._history[-1].time - float(z.time), replayed=replayed)

    def _replay(self, j: int) -> int:
        """Propagate again every step after ``j`` (and re-apply what was applied there)."""
        hist = self._history
        for i in range(j + 1, len(hist)):
            prev, step = hist[i - 1], hist[i]
            if step.u is None:  # only the oldest step has no input
                continue
            x, pm = self._propagate(prev.x, prev.P, step.u, step.time - prev.time)
            for z in step.measurements:
                x, pm = self._apply(x, pm, z)
            step.x, step.P = x, pm
        return len(hist) - 1 - j


def _vector3(value: FloatArray, name: str) -> FloatArray:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise EstimationError(f"{name} must be 3 finite numbers, got {value!r}")
    return v.copy()
