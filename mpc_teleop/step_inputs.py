"""The control step's inputs, checked at its boundary before anything uses them.

:meth:`InputScreen.screen` runs first in :meth:`mpc_teleop.controller.Controller.step`. Whatever the
caller hands over, it returns inputs the rest of the step can use without a check of its own, and
says what was wrong:

* **state** (:class:`~mpc_teleop.state.VehicleState`): every field must be a finite real number (or
  a 3-vector of them), within physical bounds (:data:`MAX_POSITION`, :data:`MAX_SPEED`,
  :data:`MAX_ANGLE`), ``healthy`` a boolean. Otherwise the state is a fault: the last good state
  stands in for it (marked unhealthy), so that no filter, no yaw integrator and no law sees the bad
  sample, the supervisor brakes the speed to rest, and the command is the level hover of
  :func:`hover_command` (an attitude computed from a state that is not known is not flown);
* **clock** (``now``, default ``state.time``): a finite real number that does not go backwards.
  Otherwise the last good time plus one timestep stands in for it, and the step brakes as for a
  state fault (the map's age cannot be known);
* **distance field**: its ``stamp`` must be a real number, not NaN, not -inf (+inf is the interface's
  "always fresh") and not in the future; otherwise the map's age is infinite and the step brakes
  with the reason. Its queries go through :class:`CheckedField`, which refuses answers of the wrong
  shape, NaN or negative distances, and finite distances without a finite nearest point: the scan
  then reads the map as unreadable (a braking stop), never as free space;
* **operator**: anything but an :class:`~mpc_teleop.operator.OperatorInput` is the zero input,
  flagged as rejected; booleans are not speeds.

Nothing here raises: a property that raises, a value whose conversion raises, all become faults.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Hashable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .errors import MpcTeleopError
from .field import DistanceField
from .operator import OperatorInput
from .params import VehicleParams
from .records import fast_frozen
from .scan_kernel import answer_kernel
from .state import AttitudeCommand, VehicleState

FloatArray = NDArray[np.float64]

#: bounds of a plausible state; beyond them a value is taken for a corrupted sample
MAX_POSITION = 1e5  # m from the world origin
MAX_SPEED = 100.0  # m/s
MAX_ANGLE = 1e4  # rad (a yaw may be left unwrapped for a while; roll and pitch are far below)
MAX_COVARIANCE = 1e8  # m^2
#: a map stamped more than this after the controller's clock is taken for a clock mismatch, s
MAX_MAP_LEAD = 1.0
#: the fault texts are cut to this many characters
_DETAIL = 120


_STATE_FIELDS = ("time", "position", "velocity", "yaw", "roll", "pitch", "healthy", "covariance_trace")


class FieldOutputError(MpcTeleopError):
    """A distance field answered a query with something that is not a distance field's answer."""


def _real(x: object) -> float | None:
    """``x`` as a float if it is a real number (not a boolean), else None; never raises."""
    if type(x) is float:  # the common case, without the abstract base class's isinstance
        return x
    if isinstance(x, float):  # a float subclass (numpy's float64): a real number, as below
        try:
            return float(x)
        except (OverflowError, ValueError, TypeError):
            return None
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        return None
    try:
        return float(x)
    except (OverflowError, ValueError, TypeError):
        return None


def _vector(x: object) -> FloatArray | None:
    """``x`` as a finite float 3-vector (a copy), else None; never raises."""
    if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == (3,):
        a, b, c = x.tolist()
        if math.isfinite(a + b + c):  # the sum is finite only if every component is
            return x.copy()
    if isinstance(x, str | bytes):
        return None
    try:
        v = np.asarray(x, dtype=float)
    except Exception:  # any object: its __array__ or __float__ may raise anything
        return None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        return None
    return np.array(v, dtype=float)


def _attribute(obj: object, name: str) -> tuple[object, str | None]:
    try:
        return getattr(obj, name), None
    except Exception as exc:  # a property that raises is a bad input, not a crash
        return None, f"{name} raised {type(exc).__name__}"


def hover_command(vehicle: VehicleParams) -> AttitudeCommand:
    """Level attitude, the thrust that holds the vehicle's weight, no yaw rate: what is flown while
    the state cannot be trusted (the autopilot keeps the attitude level)."""
    return AttitudeCommand(
        thrust=vehicle.mass * vehicle.gravity, roll=0.0, pitch=0.0, yaw_rate=0.0, acceleration=np.zeros(3)
    )


@fast_frozen
@dataclass(frozen=True)
class ScreenedInputs:
    """The step's inputs after :meth:`InputScreen.screen`.

    Attributes:
        state: finite and well-shaped; on a state or clock fault, the last good state, unhealthy.
        operator: an :class:`OperatorInput` (the zero input if the caller's was not one).
        operator_rejected: the caller's operator input was not an :class:`OperatorInput`.
        field: the caller's field behind :class:`CheckedField`.
        now: the step's time, s (finite, never decreasing).
        map_age: age of the field's data, s (0 for an always-fresh field, inf for an unusable stamp).
        state_fault: what was wrong with the state or the clock (None: nothing).
        map_fault: what was wrong with the field's stamp (None: nothing).
    """

    state: VehicleState
    operator: OperatorInput
    operator_rejected: bool
    field: DistanceField
    now: float
    map_age: float
    state_fault: str | None
    map_fault: str | None


class CheckedField(DistanceField):
    """A distance field whose answers are checked: a malformed answer raises
    :class:`FieldOutputError` (which the path scan reads as an unreadable map)."""

    def __init__(self, inner: object, stamp: float) -> None:
        self.inner = inner
        self._stamp = stamp
        # a field that keeps the interface's default observed() knows the whole world
        try:
            method = getattr(inner, "observed", None)
            self.observes_everything = getattr(method, "__func__", None) is DistanceField.observed
        except Exception:  # an attribute that raises: ask it (and fail closed) when scanning
            self.observes_everything = False

    @property
    def stamp(self) -> float:
        """The inner field's stamp as screened (-inf when it was unusable), s."""
        return self._stamp

    @property
    def version(self) -> Hashable | None:
        """The inner field's :attr:`~mpc_teleop.field.DistanceField.version` (None when it has none,
        or reading it raises, or it is not hashable: nothing is then reused)."""
        try:
            version = getattr(self.inner, "version", None)
            hash(version)
        except Exception:  # a property that raises or an unhashable value: unknown
            return None
        return version

    def query(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        pts = _float_rows(points)
        answer = self.inner.query(pts)  # type: ignore[attr-defined]
        try:
            dist_raw, nearest_raw = answer
            dist = (
                dist_raw
                if type(dist_raw) is np.ndarray and dist_raw.dtype == np.float64
                else np.asarray(dist_raw, dtype=float)
            )
            nearest = (
                nearest_raw
                if type(nearest_raw) is np.ndarray and nearest_raw.dtype == np.float64
                else np.asarray(nearest_raw, dtype=float)
            )
        except Exception as exc:
            raise FieldOutputError(f"query answered {type(answer).__name__}: {type(exc).__name__}") from None
        n = len(pts)
        if dist.shape != (n,) or nearest.shape != (n, 3):
            raise FieldOutputError(
                f"query of {n} points answered shapes {dist.shape} and {nearest.shape}, expected ({n},), ({n}, 3)"
            )
        if n == 0:
            return dist, nearest
        fault = _answer_fault(dist, nearest)
        if fault == 1:
            raise FieldOutputError("query answered NaN or negative distances")
        if fault == 2:
            raise FieldOutputError("query answered a finite distance without a finite nearest obstacle point")
        return dist, nearest

    def observed(self, points: FloatArray) -> NDArray[np.bool_]:
        """The inner field's observed space; an answer of the wrong shape counts as nothing
        observed (unknown space fails closed)."""
        pts = _float_rows(points)
        if self.observes_everything:
            return np.ones(len(pts), dtype=bool)
        answer = getattr(self.inner, "observed", None)
        if answer is None:
            return np.ones(len(pts), dtype=bool)
        try:
            seen = np.asarray(answer(pts), dtype=bool)
        except Exception as exc:
            raise FieldOutputError(f"observed() raised {type(exc).__name__}") from None
        return seen if seen.shape == (len(pts),) else np.zeros(len(pts), dtype=bool)


def _float_rows(points: object) -> FloatArray:
    """``np.atleast_2d(np.asarray(points, dtype=float))``, without the calls for a float64 (N, 3)
    array (the scan's)."""
    if type(points) is np.ndarray and points.ndim == 2 and points.dtype == np.float64:
        return points
    return np.atleast_2d(np.asarray(points, dtype=float))


def _answer_fault(dist: FloatArray, nearest: FloatArray, compiled: bool = True) -> int:
    """0 for a good answer of a query (float64, of the query's shapes); 1 when a distance is NaN or
    negative; 2 when a point at a finite distance has a nearest obstacle point that is not finite.
    By the compiled loop of :mod:`mpc_teleop.scan_kernel` (``compiled``, where numba is installed)
    or by numpy."""
    check = answer_kernel() if compiled else None
    if check is not None:
        try:
            return int(check(dist, nearest))
        except TypeError:  # numba's dispatch refuses it: numpy's checks below
            pass
    # two reductions for the common answer: a minimum that is >= 0 has no NaN (NaN propagates) and
    # no negative; a finite sum has every term finite (inf and NaN propagate)
    if not float(dist.min()) >= 0.0:
        return 1
    if not (math.isfinite(float(nearest.sum())) or _finite_where_known(dist, nearest)):
        return 2
    return 0


def _finite_where_known(dist: FloatArray, nearest: FloatArray) -> bool:
    """Every point at a finite distance has a finite nearest obstacle point."""
    return bool(np.all(np.isfinite(nearest[np.isfinite(dist)])))


def _plain_state(state: VehicleState) -> VehicleState | None:
    """The clean copy of a state made of the common types (float64 3-vectors, floats, a bool)
    within bounds, as :meth:`InputScreen._check_state` makes it, without its generic conversions;
    None for anything else (the general check then says what is wrong)."""
    position, velocity = state.position, state.velocity
    if not (
        type(position) is np.ndarray
        and type(velocity) is np.ndarray
        and position.dtype == np.float64
        and velocity.dtype == np.float64
        and position.shape == (3,)
        and velocity.shape == (3,)
    ):
        return None
    t, yaw, roll, pitch = state.time, state.yaw, state.roll, state.pitch
    healthy, cov = state.healthy, state.covariance_trace
    if not (
        type(t) is float
        and type(yaw) is float
        and type(roll) is float
        and type(pitch) is float
        and type(healthy) is bool
        and type(cov) is float
    ):
        return None
    px, py, pz = position.tolist()
    vx, vy, vz = velocity.tolist()
    # every comparison is False for NaN: a non-finite value is left to the general check
    if not (abs(px) <= MAX_POSITION and abs(py) <= MAX_POSITION and abs(pz) <= MAX_POSITION):
        return None
    if not (
        abs(vx) <= MAX_SPEED
        and abs(vy) <= MAX_SPEED
        and abs(vz) <= MAX_SPEED
        and math.sqrt(vx * vx + vy * vy + vz * vz) <= MAX_SPEED
    ):
        return None
    if not (abs(yaw) <= MAX_ANGLE and abs(roll) <= MAX_ANGLE and abs(pitch) <= MAX_ANGLE):
        return None
    if not 0.0 <= cov <= MAX_COVARIANCE:
        return None
    return VehicleState(t, position.copy(), velocity.copy(), yaw, roll, pitch, healthy, cov)


class InputScreen:
    """Checks each step's inputs and remembers the last good state and time.

    Args:
        timestep: t_s, the control period, s.
        state: the state the tele-operation starts from, if known (else the first good one).
    """

    def __init__(self, timestep: float, state: VehicleState | None = None) -> None:
        self.timestep = timestep
        self.last_state: VehicleState | None = None
        self.last_time = -math.inf
        self.reset(state)

    def reset(self, state: VehicleState | None = None) -> None:
        """Forget the past (a new tele-operation); ``state`` is the first good one if valid."""
        self.last_state = None
        self.last_time = -math.inf
        if state is not None:
            clean, fault = self._check_state(state)
            if fault is None:
                self.last_state = clean

    # ----------------------------------------------------------------------------------------------
    def screen(self, state: object, operator: object, field: object, now: object) -> ScreenedInputs:
        """Check one step's inputs (see the module's description); never raises."""
        clean, state_fault = self._check_state(state)
        t, clock_fault = self._check_clock(state, now, clean)
        if state_fault is None and clock_fault is None and clean is not None:
            self.last_state = clean
            self.last_time = t
            good = clean
        else:
            good = self._stand_in(t)
            self.last_time = t
        stamp, map_age, map_fault = self._check_stamp(field, t)
        if isinstance(operator, OperatorInput):
            op, rejected = operator, False
            if isinstance(operator.speed, bool) or isinstance(operator.yaw_rate, bool):
                op, rejected = OperatorInput(), True
        else:
            op, rejected = OperatorInput(), True
        fault = state_fault or clock_fault
        return ScreenedInputs(
            state=good,
            operator=op,
            operator_rejected=rejected,
            field=CheckedField(field, stamp),
            now=t,
            map_age=map_age,
            state_fault=None if fault is None else fault[:_DETAIL],
            map_fault=None if map_fault is None else map_fault[:_DETAIL],
        )

    def _stand_in(self, t: float) -> VehicleState:
        """The last good state at time ``t``, unhealthy, at rest (its velocity is not known any more)."""
        last = self.last_state
        if last is None:
            return VehicleState(t, np.zeros(3), np.zeros(3), healthy=False)
        return VehicleState(
            t,
            last.position.copy(),
            np.zeros(3),
            last.yaw,
            last.roll,
            last.pitch,
            False,
            last.covariance_trace,
        )

    def _check_state(self, state: object) -> tuple[VehicleState | None, str | None]:
        if type(state) is VehicleState:
            plain = _plain_state(state)
            if plain is not None:
                return plain, None
        if not isinstance(state, VehicleState):
            return None, f"state is {type(state).__name__}, not a VehicleState"
        values: dict[str, object] = {}
        for name in _STATE_FIELDS:
            value, problem = _attribute(state, name)
            if problem:
                return None, f"state.{problem}"
            values[name] = value
        position, velocity = _vector(values["position"]), _vector(values["velocity"])
        if position is None:
            return None, "state.position is not a finite 3-vector"
        if velocity is None:
            return None, "state.velocity is not a finite 3-vector"
        px, py, pz = position.tolist()
        if max(abs(px), abs(py), abs(pz)) > MAX_POSITION:
            return None, f"state.position is over {MAX_POSITION:g} m from the origin"
        vx, vy, vz = velocity.tolist()
        if max(abs(vx), abs(vy), abs(vz)) > MAX_SPEED or math.sqrt(vx * vx + vy * vy + vz * vz) > MAX_SPEED:
            return None, f"state.velocity is over {MAX_SPEED:g} m/s"
        angles = {}
        for name in ("yaw", "roll", "pitch"):
            x = _real(values[name])
            if x is None or not math.isfinite(x) or abs(x) > MAX_ANGLE:
                return None, f"state.{name} is not a finite angle"
            angles[name] = x
        if not isinstance(values["healthy"], bool | np.bool_):
            return None, "state.healthy is not a boolean"
        cov = _real(values["covariance_trace"])
        if cov is None or not 0.0 <= cov <= MAX_COVARIANCE:
            return None, "state.covariance_trace is not a finite non-negative number"
        t = _real(values["time"])
        clean = VehicleState(
            t if t is not None else math.nan,
            position,
            velocity,
            angles["yaw"],
            angles["roll"],
            angles["pitch"],
            bool(values["healthy"]),
            cov,
        )
        return clean, None

    def _check_clock(
        self, state: object, now: object, clean: VehicleState | None
    ) -> tuple[float, str | None]:
        fallback = self.last_time + self.timestep if math.isfinite(self.last_time) else 0.0
        if now is None:
            t = clean.time if clean is not None else None
            source = "state.time"
        else:
            t = _real(now)
            source = "now"
        if t is None or not math.isfinite(t):
            return fallback, f"clock: {source} is not a finite time"
        if t < self.last_time - 1e-9:
            # the step's time stays where the clock was (not a step further each time): a clock that
            # jumped back and runs on at the step rate passes it again after the jump, and the stop ends
            return self.last_time, f"clock: {source} = {t:.6g} s went back from {self.last_time:.6g} s"
        return t, None

    def _check_stamp(self, field: object, now: float) -> tuple[float, float, str | None]:
        raw, problem = _attribute(field, "stamp")
        if problem:
            return -math.inf, math.inf, f"distance field: stamp {problem.split(' ', 1)[1]}"
        stamp = _real(raw)
        if stamp is None or math.isnan(stamp) or stamp == -math.inf:
            return -math.inf, math.inf, f"distance field: stamp {str(raw)[:30]!r} is not a time"
        if stamp == math.inf:
            return stamp, 0.0, None
        if stamp > now + MAX_MAP_LEAD:
            return (
                -math.inf,
                math.inf,
                f"distance field: stamp {stamp:.6g} s is ahead of the clock {now:.6g} s",
            )
        return stamp, max(now - stamp, 0.0), None
