"""The supervisor: the state machine that decides, each step, what the speed law's output becomes.

States are the step's :class:`~mpc_teleop.laws.base.Status`: the law's own (free, braking, hold) and
the stops the supervisor imposes on top of either law (emergency under d_safe, the late-obstacle
hard stop, the stale-map, estimate-lost and law-failed stops). Each step the wanted states are
requested in order of urgency; a request is taken only if :data:`TRANSITIONS` allows it from the
current state and its guards pass, so exactly one status and one reason come out of a step. Every
transition, and every refusal, is an :class:`Event` (a refusal repeated step after step is one
event with a count), kept in :attr:`Supervisor.events` and passed to the listeners.

Guards that carry the safety argument:

* entering the late-obstacle stop needs an obstacle that has *just entered the map*: its surface
  near the first collision point ahead has been mapped for less than ``late_obstacle_age`` (see
  :class:`ObstacleMemory`). An obstacle known in time is the speed law's business; a MAV pushed
  towards it (wind) is brought back by the guidance, not by a hard stop;
* leaving the late-obstacle stop for a law state needs the MAV nearly at rest, or the stop's time
  to be over (v / a_hard + slack: in gusts the speed may never settle);
* leaving the emergency needs the obstacle ahead at least ``emergency_release_margin`` beyond
  d_safe (hysteresis), or no obstacle ahead any more (the operator reversed: always allowed).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from .cells_kernel import CELL_LIMIT, cells_kernel
from .errors import ConfigError
from .laws.base import Reason, Status
from .params import AvoidanceParams
from .records import fast_frozen

FloatArray = NDArray[np.float64]

LAW_STATES = frozenset({Status.FREE, Status.BRAKING, Status.HOLD})
STOPS = frozenset(
    {Status.EMERGENCY, Status.STALE_MAP_STOP, Status.ESTIMATE_LOST_STOP, Status.LAW_FAILED_STOP}
)

TRANSITIONS: dict[Status, frozenset[Status]] = {
    Status.FREE: LAW_STATES | STOPS | {Status.LATE_OBSTACLE_STOP},
    Status.BRAKING: LAW_STATES | STOPS | {Status.LATE_OBSTACLE_STOP},
    # at rest before the obstacle, or stopping anyway: a hard stop has nothing to add
    Status.HOLD: LAW_STATES | STOPS,
    Status.EMERGENCY: LAW_STATES | STOPS,
    Status.LATE_OBSTACLE_STOP: LAW_STATES | STOPS,
    Status.STALE_MAP_STOP: LAW_STATES | STOPS,
    Status.ESTIMATE_LOST_STOP: LAW_STATES | STOPS,
    Status.LAW_FAILED_STOP: LAW_STATES | STOPS,
}

_LATE_STOP_REST = 0.1  # m/s: a hard stop may end when the MAV is this slow
_LATE_STOP_SLACK = 0.3  # s: or this long after it should have come to rest
_MEMORY_CELL = 0.2  # m: the obstacle memory's grid
_MEMORY_CAP = 200_000  # cells remembered at most (beyond, a new surface counts as new: the cautious side)


@fast_frozen
@dataclass(frozen=True)
class Observation:
    """What the supervisor sees at one step.

    Attributes:
        time: s.
        law_status: what the speed law decided (free, braking or hold).
        law_reason: why.
        law_detail: the law's reason for a human.
        law_failed: the law raised or returned a non-finite speed.
        law_error: what it raised.
        healthy: the state estimate is valid.
        estimate_fault: what was wrong with the state the step was given ("" : nothing).
        map_age: age of the distance field, s.
        map_fault: what was wrong with the field's stamp ("" : nothing).
        map_readable: the field answered the scan's query.
        map_error: what it raised when it did not.
        obstacle_ahead: eq. (14) holds somewhere ahead in the current direction.
        mav_distance: d_mav_obs to that obstacle, m (inf if none).
        obstacle_age: how long the obstacle's surface there has been in the map, s (inf if none).
        path_speed: the MAV's velocity along the path tangent, signed like the direction, m/s.
        mav_speed: |v|, m/s.
    """

    time: float
    law_status: Status
    law_reason: Reason
    law_detail: str
    law_failed: bool = False
    law_error: str = ""
    healthy: bool = True
    estimate_fault: str = ""
    map_age: float = 0.0
    map_fault: str = ""
    map_readable: bool = True
    map_error: str = ""
    obstacle_ahead: bool = False
    mav_distance: float = math.inf
    obstacle_age: float = math.inf
    path_speed: float = 0.0
    mav_speed: float = 0.0


@fast_frozen
@dataclass(frozen=True)
class Event:
    """A transition of the supervisor, or a refused one (``count`` times in a row)."""

    time: float  # s, first occurrence
    source: Status
    target: Status
    reason: Reason
    detail: str
    accepted: bool
    count: int = 1

    def text(self) -> str:
        verb = "->" if self.accepted else "refused ->"
        times = f" (x{self.count})" if self.count > 1 else ""
        return f"{self.source.value} {verb} {self.target.value}: {self.reason.value}, {self.detail}{times}"


@fast_frozen
@dataclass(frozen=True)
class Verdict:
    """The supervisor's decision for one step."""

    status: Status
    reason: Reason
    detail: str
    entered: bool  # the status was entered at this step


Guard = Callable[[Observation], tuple[bool, str]]


class Supervisor:
    """The state machine (see the module).

    Args:
        avoidance: distances, accelerations and the guards' thresholds.
        listeners: called with every event.
        max_events: events kept in :attr:`events` (the oldest are dropped).
    """

    def __init__(
        self,
        avoidance: AvoidanceParams,
        listeners: list[Callable[[Event], None]] | None = None,
        max_events: int = 1000,
    ) -> None:
        self.avoidance = avoidance
        self.listeners = list(listeners or [])
        self.events: deque[Event] = deque(maxlen=max_events)
        self.entry_guards: dict[Status, Guard] = {Status.LATE_OBSTACLE_STOP: self._obstacle_is_new}
        self.exit_guards: dict[Status, Guard] = {
            Status.LATE_OBSTACLE_STOP: self._hard_stop_over,
            Status.EMERGENCY: self._out_of_safety,
        }
        self.reset()

    def reset(self) -> None:
        self.state = Status.FREE
        self.entered_at = -math.inf
        self.late_stop_until = -math.inf

    # -- the table and its guards ---------------------------------------------------------------
    def _obstacle_is_new(self, obs: Observation) -> tuple[bool, str]:
        limit = self.avoidance.late_obstacle_age
        if obs.obstacle_age < limit:
            return True, ""
        return False, f"the obstacle has been in the map for {obs.obstacle_age:.1f} s (>= {limit} s)"

    def _hard_stop_over(self, obs: Observation) -> tuple[bool, str]:
        if obs.mav_speed <= _LATE_STOP_REST or obs.time > self.late_stop_until:
            return True, ""
        return False, f"hard stop under way ({obs.mav_speed:.2f} m/s)"

    def _out_of_safety(self, obs: Observation) -> tuple[bool, str]:
        av = self.avoidance
        release = av.safety_distance + av.emergency_release_margin
        if not obs.obstacle_ahead or obs.mav_distance >= release:
            return True, ""
        return False, f"obstacle {obs.mav_distance:.2f} m ahead, under d_safe + margin {release:.2f} m"

    def request(self, target: Status, obs: Observation, reason: Reason, detail: str) -> bool:
        """Move to ``target`` if the table allows it and the guards pass; record the event."""
        if target is self.state:
            return True
        ok = target in TRANSITIONS[self.state]
        why = detail
        if not ok:
            why = f"not allowed from {self.state.value} ({detail})"
        else:
            for guard in (
                self.exit_guards.get(self.state) if target in LAW_STATES else None,
                self.entry_guards.get(target),
            ):
                if guard is None:
                    continue
                ok, refusal = guard(obs)
                if not ok:
                    why = f"{detail}; refused: {refusal}"
                    break
        self._record(Event(obs.time, self.state, target, reason, why, ok))
        if ok:
            self.state = target
            self.entered_at = obs.time
            if target is Status.LATE_OBSTACLE_STOP:
                av = self.avoidance
                self.late_stop_until = (
                    obs.time + abs(obs.path_speed) / av.hard_braking_acceleration + _LATE_STOP_SLACK
                )
        return ok

    def _record(self, ev: Event) -> None:
        last = self.events[-1] if self.events else None
        if (
            not ev.accepted
            and last is not None
            and not last.accepted
            and (last.source, last.target, last.reason) == (ev.source, ev.target, ev.reason)
        ):
            self.events[-1] = replace(last, count=last.count + 1)
        else:
            self.events.append(ev)
        for listener in self.listeners:
            listener(ev)

    # -- one step -----------------------------------------------------------------------------
    def wanted(self, obs: Observation) -> list[tuple[Status, Reason, str]]:
        """The states this observation calls for, most urgent first, ending with the law's."""
        av = self.avoidance
        out: list[tuple[Status, Reason, str]] = []
        if obs.obstacle_ahead and obs.mav_distance < av.safety_distance:
            out.append(
                (
                    Status.EMERGENCY,
                    Reason.WITHIN_SAFETY,
                    f"obstacle {obs.mav_distance:.2f} m ahead, under d_safe {av.safety_distance} m",
                )
            )
        if not obs.healthy:
            out.append(
                (Status.ESTIMATE_LOST_STOP, Reason.ESTIMATE_LOST, obs.estimate_fault or "state estimate lost")
            )
        if not obs.map_readable:
            out.append(
                (Status.STALE_MAP_STOP, Reason.MAP_UNREADABLE, f"distance field failed: {obs.map_error}")
            )
        elif obs.map_age > av.max_map_age:
            out.append(
                (
                    Status.STALE_MAP_STOP,
                    Reason.MAP_TOO_OLD,
                    obs.map_fault or f"map is {obs.map_age:.1f} s old",
                )
            )
        if obs.obstacle_ahead and obs.path_speed > av.late_stop_speed:
            room = max(obs.mav_distance - av.desired_distance, 0.0)
            if obs.path_speed**2 > 2.0 * av.braking_acceleration * room:
                out.append(
                    (
                        Status.LATE_OBSTACLE_STOP,
                        Reason.LATE_OBSTACLE,
                        f"obstacle found {obs.mav_distance:.2f} m ahead at {obs.path_speed:.2f} m/s, inside "
                        f"the braking distance: hard stop at {av.hard_braking_acceleration} m/s^2",
                    )
                )
        if obs.law_failed:
            out.append((Status.LAW_FAILED_STOP, Reason.LAW_ERROR, obs.law_error))
        out.append((obs.law_status, obs.law_reason, obs.law_detail))
        return out

    def step(self, obs: Observation) -> Verdict:
        """Request the wanted states in order; the first one taken (or the current state, when every
        request is refused) is this step's status."""
        before, since = self.state, self.entered_at
        for status, reason, detail in self.wanted(obs):
            if self.request(status, obs, reason, detail):
                return Verdict(status, reason, detail, self.state is not before or self.entered_at != since)
        return Verdict(self.state, *self._staying(obs), False)

    def _staying(self, obs: Observation) -> tuple[Reason, str]:
        """Reason of a state kept because leaving it was refused."""
        av = self.avoidance
        if self.state is Status.LATE_OBSTACLE_STOP:
            return Reason.LATE_OBSTACLE, f"hard stop at {av.hard_braking_acceleration} m/s^2 under way"
        if self.state is Status.EMERGENCY:
            return Reason.WITHIN_SAFETY, (
                f"obstacle {obs.mav_distance:.2f} m ahead, under d_safe + margin "
                f"{av.safety_distance + av.emergency_release_margin:.2f} m"
            )
        return obs.law_reason, obs.law_detail


def _plain_points(points: object) -> bool:
    """A C-ordered float64 (M, 3) array of some points: what the compiled cells loop takes as it is."""
    return (
        type(points) is np.ndarray
        and points.dtype == np.float64
        and points.ndim == 2
        and points.shape[1] == 3
        and points.shape[0] > 0
        and points.flags.c_contiguous
    )


class ObstacleMemory:
    """When each piece of obstacle surface entered the map, on a coarse grid (``_MEMORY_CELL``).

    Fed every step with the obstacle points the path scan found inside the avoidance ellipsoid;
    asked for the age of the surface around a point (the oldest first sighting within one cell). A
    cell seen for the first time next to a cell known before inherits that cell's time: the
    nearest point of a long wall slides along it as the MAV moves, and the wall stays as old as
    its first sighting. A surface seen only now with nothing known beside it (an obstacle just
    mapped) has age 0.
    """

    def __init__(self, compiled: bool | None = None) -> None:
        """``compiled``: the cells of a batch from the compiled loop of
        :mod:`mpc_teleop.cells_kernel` (the same cells); None: where numba is installed; False:
        numpy."""
        self.first_seen: dict[tuple[int, int, int], float] = {}
        self._kernel = cells_kernel() if compiled is not False else None
        if compiled and self._kernel is None:
            raise ConfigError("ObstacleMemory(compiled=True) needs numba, which is not installed")
        self._last_points: FloatArray | None = None  # the last read-only batch observed
        self._last_cells = b""  # the last batch's distinct cells from the compiled loop, as bytes
        self._last_age: tuple[tuple[int, int, int], int, float] | None = None  # cell, cells known, oldest

    def reset(self) -> None:
        self.first_seen.clear()
        self._last_points = None
        self._last_cells = b""
        self._last_age = None

    def _oldest_around(self, key: tuple[int, int, int]) -> float:
        i, j, k = key
        get = self.first_seen.get
        return min(
            get((i + a, j + b, k + c), math.inf) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
        )

    def observe(self, points: FloatArray, now: float) -> None:
        if points is self._last_points:
            # the same read-only batch as the last call (a scan reused while the MAV holds): its
            # cells are all known already (or the memory was full then, and it still is)
            return
        if isinstance(points, np.ndarray) and not points.flags.writeable:
            self._last_points = points
        if len(self.first_seen) >= _MEMORY_CAP:
            return
        # the distinct cells (a set of tuples: np.unique over rows sorts, ten times dearer here);
        # the compiled loop gives them without a tuple per point. A float64 (M, 3) batch goes to it
        # as it is: it declines a batch with a non-finite (or huge) coordinate, which the general
        # path below then filters
        kernel = self._kernel
        rows = self._compiled_cells(points) if _plain_points(points) else None
        if rows is None:
            pts = np.asarray(points, dtype=float).reshape(-1, 3)
            if not math.isfinite(float(pts.sum())):  # a finite sum: every coordinate is finite
                pts = pts[np.all(np.isfinite(pts), axis=1)]
            if kernel is not None and pts.dtype == np.float64 and pts.flags.c_contiguous:
                rows = self._compiled_cells(pts)
            if rows is None:
                rows = np.floor(pts / _MEMORY_CELL).astype(np.int64).tolist()
        if not rows:
            return
        cells = set(map(tuple, rows))
        new = sorted(c for c in cells if c not in self.first_seen)
        times = [min(self._oldest_around(c), now) for c in new]  # from the cells known before
        self.first_seen.update(zip(new, times, strict=True))

    def _compiled_cells(self, pts: FloatArray) -> list[list[int]] | None:
        """The distinct cells of ``pts`` from the compiled loop ([] when they are the last batch's:
        the last call filed every one of them), or None where it declines (no numba, a non-finite
        or huge coordinate)."""
        kernel = self._kernel
        if kernel is None:
            return None
        distinct, ok = kernel(pts, _MEMORY_CELL, CELL_LIMIT)
        if not ok:
            return None
        # the same distinct cells as the last batch: the nearest points of a wall sliding within
        # their cells while the MAV moves
        cells = distinct.tobytes()
        if cells == self._last_cells:
            return []
        self._last_cells = cells
        rows: list[list[int]] = distinct.tolist()
        return rows

    def age(self, point: FloatArray, now: float) -> float:
        """How long the surface within one cell of ``point`` has been known, s (0 if never seen)."""
        p = np.asarray(point, dtype=float)
        if p.shape == (3,):
            x, y, z = p.tolist()
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
                return 0.0
            key = (math.floor(x / _MEMORY_CELL), math.floor(y / _MEMORY_CELL), math.floor(z / _MEMORY_CELL))
        else:
            if not np.all(np.isfinite(p)):
                return 0.0
            i, j, k = (int(v) for v in np.floor(p / _MEMORY_CELL))
            key = (i, j, k)
        known = len(self.first_seen)  # cells are only ever added: the same count, the same memory
        last = self._last_age
        if last is not None and last[0] == key and last[1] == known:
            first = last[2]
        else:
            first = self._oldest_around(key)
            self._last_age = (key, known, first)
        return 0.0 if math.isinf(first) else max(now - first, 0.0)
