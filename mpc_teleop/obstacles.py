"""Geometry shared by both speed laws: the closest obstacle along the predicted path (section III).

The anisotropic ellipsoid test of eq. (14) flags a path point whose nearest obstacle lies inside
the ellipsoid of semi-axes (d_des, d_des, alpha_z * d_des) around it. The scan walks the path from
the current progress index in the current direction (the index sets S+ or S-) and returns the first
flagged point that the path is *approaching*: a point inside the ellipsoid whose ellipsoid distance
grows along the scan is one the vehicle is backing away from, which is always allowed (the paper's
release when the operator reverses away from the obstacle).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigError
from .field import DistanceField
from .params import AvoidanceParams
from .records import fast_frozen
from .scan_kernel import ahead_kernel, inside_kernel, norms_kernel
from .trajectory import Trajectory

FloatArray = NDArray[np.float64]


def ellipsoid_weights(desired_distance: float, vertical_ratio: float) -> FloatArray:
    """diag(M^-1) of eq. (14): (1, 1, 1 / alpha_z^2) / d_des^2, 1/m^2; h^T M^-1 h = (h * h) @ this."""
    return np.array([1.0, 1.0, 1.0 / vertical_ratio**2]) / desired_distance**2


def ellipsoid_norm_sq(offset: FloatArray, desired_distance: float, vertical_ratio: float) -> FloatArray:
    """h^T M^-1 h with M = diag(d_des^2, d_des^2, (alpha_z d_des)^2), eq. (14), for (N, 3) offsets.

    Eq. (14), n^T M^-1 n <= 1 / d_obs^2 with h = d_obs n, is ``ellipsoid_norm_sq(h) <= 1``.
    """
    h = np.asarray(offset, dtype=float)
    if h.ndim == 1:
        h = h[None, :]
    out = (h * h) @ ellipsoid_weights(desired_distance, vertical_ratio)
    if math.isnan(float(out.sum())):  # a non-finite offset is never inside
        out[np.isnan(out)] = np.inf
    return out


def in_collision(offset: FloatArray, desired_distance: float, vertical_ratio: float) -> NDArray[np.bool_]:
    """Eq. (14): True where the obstacle offset lies inside the avoidance ellipsoid."""
    return ellipsoid_norm_sq(offset, desired_distance, vertical_ratio) <= 1.0


def collision_ahead(norm_sq: FloatArray) -> NDArray[np.bool_]:
    """Which scanned points count as collisions: inside the ellipsoid of eq. (14) (``norm_sq`` of
    :func:`ellipsoid_norm_sq` <= 1, one value per point in scan order) and *approached*: the
    ellipsoid distance did not grow on the way to the point (at the first point: does not grow
    from it to the next). A point the path is moving away from is one the vehicle may always back
    off from (section III's release when the operator reverses).
    """
    m = np.asarray(norm_sq, dtype=float)
    approaching = np.ones(len(m), dtype=bool)
    if len(m) > 1:
        approaching[0] = not (m[1] > m[0] + 1e-12)
        approaching[1:] = m[1:] <= m[:-1] + 1e-12
    return (m <= 1.0) & approaching


def lookahead_length(avoidance: AvoidanceParams, max_speed: float) -> float:
    """Path length worth scanning: beyond d_act + d_stop(v_max) + margin nothing changes the speed, m."""
    d_stop = max(
        max_speed**2 / (2 * avoidance.braking_acceleration),
        avoidance.activation_distance - avoidance.desired_distance,
    )
    return avoidance.activation_distance + d_stop + avoidance.lookahead_margin


@fast_frozen
@dataclass(frozen=True)
class PathScan:
    """The closest obstacle along the path ahead in the current direction.

    Attributes:
        found: a collision point (eq. 14) lies ahead within the scanned length.
        direction: s, +1 or -1, the direction scanned.
        index: fractional trajectory index of xi_obs, the first point in collision (nan if none).
        path_distance: path length from the current reference to xi_obs, m (inf if none).
        obstacle: h_obs(xi_obs), the obstacle point, m (nan if none).
        mav_distance: d_mav_obs = |h_obs(xi_obs) - xi_k|, m (inf if none).
        clearance: d_obs at the MAV's own position, m.
        free_index: fractional index of the last scanned point before xi_obs (the feasible end of
            the scanned window), in the scanned direction.
    """

    found: bool
    direction: int
    index: float
    path_distance: float
    obstacle: FloatArray
    mav_distance: float
    clearance: float
    free_index: float
    status_blind: bool = False  # the field could not be read: the controller stops
    reason_blind: str = ""
    # h_obs of every scanned point inside the ellipsoid of eq. (14), (M, 3), m
    collision_points: FloatArray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    # path length from the current reference to the first scanned point the map has not observed
    # (inf: the whole scanned path is known), m
    unseen_distance: float = float("inf")
    unseen_index: float = float("nan")  # fractional index of that point (nan: none)

    @classmethod
    def nothing_ahead(cls, direction: int, free_index: float, clearance: float, **rest: Any) -> PathScan:
        """A scan that found no collision point ahead (``rest``: the optional fields)."""
        return cls(False, direction, math.nan, math.inf, _NO_POINT, math.inf, clearance, free_index, **rest)


@fast_frozen
@dataclass(frozen=True)
class _ScanMemo:
    """The last scan and what it was made from (:meth:`PathScanner.scan`)."""

    field: object
    version: Hashable
    index: float
    direction: int
    scan: PathScan


_NO_POINT: FloatArray = np.full(3, np.nan)  # the obstacle point of a scan that found none (shared)
_NO_POINT.flags.writeable = False
_NO_POINTS: FloatArray = np.zeros((0, 3))
_NO_POINTS.flags.writeable = False
_NO_INDEX = np.zeros(0, dtype=np.intp)


class PathScanner:
    """Scans the path ahead for eq. (14); built once per trajectory, called every control step."""

    def __init__(
        self,
        trajectory: Trajectory,
        avoidance: AvoidanceParams,
        max_speed: float,
        compiled: bool | None = None,
    ) -> None:
        """``compiled``: compute the points ahead with the compiled loop of
        :mod:`mpc_teleop.scan_kernel` (the same points, bit for bit); None: where numba is
        installed; False: numpy."""
        self.trajectory = trajectory
        self.avoidance = avoidance
        self._body_radius_sq = avoidance.body_radius**2
        self.length = lookahead_length(avoidance, max_speed)
        s = trajectory.arc_length
        keep = np.concatenate([[True], np.diff(s) > 1e-9])
        self._s = s[keep]
        self._idx = np.flatnonzero(keep).astype(float)
        self._pos = trajectory.position[keep]
        # per kept sample j: (x, y, z, index) and the slope of each over arc length to sample j + 1,
        # the terms np.interp would compute (the same operations, so the same values), in one table
        values = np.column_stack([self._pos, self._idx])
        self._values = values
        slopes = np.diff(values, axis=0) / np.diff(self._s)[:, None] if len(self._s) > 1 else np.zeros((1, 4))
        self._table = np.hstack([slopes, values[: len(slopes)], self._s[: len(slopes), None]])
        self._top = max(len(self._s) - 2, 0)  # the last segment's index
        self._steps = (
            np.arange(int(np.ceil(self.length / avoidance.scan_spacing)) + 1) * avoidance.scan_spacing
        )
        self._weights = ellipsoid_weights(avoidance.desired_distance, avoidance.vertical_ratio)
        self._arc = trajectory.arc_length
        self._n = trajectory.n
        self._length = trajectory.length
        self._memo: _ScanMemo | None = None
        self._other_length, self._other_steps = math.nan, self._steps  # the last other length asked
        # the compiled points ahead (None without numba: numpy), on writeable C-ordered copies
        self._kernel = ahead_kernel() if compiled is not False else None
        if compiled and self._kernel is None:
            raise ConfigError("PathScanner(compiled=True) needs numba, which is not installed")
        self._inside = inside_kernel() if compiled is not False else None
        self._norms = norms_kernel() if compiled is not False else None
        self._norm_buffer = np.empty(len(self._steps))  # the scan's norms (the points ahead)
        self._rows = np.empty(len(self._steps), dtype=np.intp)  # the points inside, for that test
        if self._kernel is not None:
            self._kernel_args = tuple(
                np.array(a, dtype=float, order="C")
                for a in (self._arc, self._s, self._table, np.atleast_2d(self._values))
            )

    @property
    def compiled(self) -> bool:
        """The points ahead come from the compiled loop (False: from numpy)."""
        return self._kernel is not None

    def reset(self) -> None:
        """Forget the last scan (it is reused only for the same field version, index and direction)."""
        self._memo = None

    def points_ahead(
        self, index: float, direction: int, length: float | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Arc lengths, fractional indices and positions of the scanned points, from ``index``."""
        if length is None:
            steps = self._steps
        elif length == self._other_length:  # the hold point's search asks the same length each time
            steps = self._other_steps
        else:
            steps = (
                np.arange(int(np.ceil(length / self.avoidance.scan_spacing)) + 1) * self.avoidance.scan_spacing
            )
            self._other_length, self._other_steps = length, steps
        return self._ahead(index, direction, steps, 0)

    def _ahead(
        self, index: float, direction: int, steps: NDArray[np.floating[Any]], extra: int
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`points_ahead` with ``extra`` spare rows after the positions (one batch query)."""
        kernel = self._kernel
        if kernel is not None and index == index and steps.dtype == np.float64 and steps.flags.c_contiguous:
            arc, xp, table, values = self._kernel_args
            s_k, out_k = kernel(
                float(index),
                int(direction),
                steps,
                extra,
                self._n,
                arc,
                float(self._length),
                xp,
                table,
                values,
                self._top,
            )
            m_k = len(s_k)
            return s_k, out_k[:m_k, 3], out_k[:, :3]
        # Trajectory.arc_length_at, inlined
        n = self._n
        i = min(max(float(index), 0.0), float(n))
        k = min(int(i), n - 1)
        arc = self._arc
        a0 = float(arc[k])
        s0 = a0 + (i - k) * (float(arc[k + 1]) - a0)
        end = self._length if direction > 0 else 0.0
        room = end - s0 if direction > 0 else s0
        # the points before the end of the trajectory, then the end itself once
        count = int(steps.searchsorted(room, side="left"))
        m = min(count + 1, len(steps))
        # s0 + s * step: the sum or the difference, the same values in one operation
        s: FloatArray = np.add(steps[:m], s0) if direction > 0 else np.subtract(s0, steps[:m])
        if count < len(steps):
            s[count] = end
        # np.interp of positions and indices over arc length, its terms from one table: sample j
        # with xp[j] <= s < xp[j + 1], value fp[j] + slope_j (s - xp[j]); at or past the last sample
        # its value exactly
        xp = self._s
        j = xp.searchsorted(s, side="right")
        j -= 1
        top = self._top
        past = m > 0 and int(j[-1] if direction > 0 else j[0]) > top  # s is monotonic
        beyond = None
        if past:
            beyond = j > top
            np.minimum(j, top, out=j)
        t = self._table.take(j, axis=0)  # slope, value and arc length of sample j
        # (x, y, z, index) per point, with ``extra`` spare rows after them; the positions are a
        # view of the first three columns
        out = np.empty((m + extra, 4))
        rows = out[:m]
        np.multiply(t[:, :4], t[:, 8:9] - s[:, None], out=rows)
        np.subtract(t[:, 4:8], rows, out=rows)
        if beyond is not None:
            rows[beyond] = self._values[-1]
        if count < len(steps) and direction < 0:  # the start itself: its sample exactly
            rows[count] = self._values[0]
        idx = rows[:, 3]
        if m:
            idx[0] = index
        return s, idx, out[:, :3]

    def scan(self, index: float, direction: int, field: DistanceField, mav_position: FloatArray) -> PathScan:
        """Closest obstacle along the path in ``direction`` from ``index`` (section III).

        The points ahead depend on the path, the index and the direction only, their answers on
        the field: while all of these stand still (a hold, a stabilisation at rest) and the field
        reports the same :attr:`~mpc_teleop.field.DistanceField.version`, the last scan is reused
        and only the MAV's own clearance (and its distance to the obstacle) is queried anew.
        """
        version = getattr(field, "version", None)  # a duck-typed field may have none
        inner = getattr(field, "inner", field)  # a CheckedField's field
        memo = self._memo
        if (
            memo is not None
            and version is not None
            and memo.field is inner
            and memo.index == index
            and memo.direction == direction
            and memo.version == version
        ):
            dist, _ = field.query(np.asarray(mav_position, dtype=float).reshape(1, 3))
            last = memo.scan
            return PathScan(
                last.found,
                last.direction,
                last.index,
                last.path_distance,
                last.obstacle,
                math.dist(last.obstacle, mav_position) if last.found else math.inf,
                float(dist[0]),
                last.free_index,
                last.status_blind,
                last.reason_blind,
                last.collision_points,
                last.unseen_distance,
                last.unseen_index,
            )
        scan = self._scan(index, direction, field, mav_position)
        if version is None:
            self._memo = None
        else:
            scan.obstacle.flags.writeable = False  # shared with the next steps' scans
            scan.collision_points.flags.writeable = False
            self._memo = _ScanMemo(inner, version, index, direction, scan)
        return scan

    def _scan(self, index: float, direction: int, field: DistanceField, mav_position: FloatArray) -> PathScan:
        # one batched field query per step: the points ahead and the MAV
        s, idx, query = self._ahead(index, direction, self._steps, 1)
        query[-1] = mav_position
        dist, nearest = field.query(query)
        clearance = float(dist[-1])
        nearest = nearest[:-1]
        pos = query[:-1]
        m = self._norms_of(nearest, pos)  # ellipsoid_norm_sq of eq. (14)
        test = self._inside if len(m) <= len(self._rows) else None
        first = -1  # the first collision point ahead (-1: none)
        if test is not None:
            count, first = test(m, self._rows)  # the numpy path below, in one loop
            any_inside = count > 0
            seen = nearest.take(self._rows[:count], axis=0) if any_inside else _NO_POINTS
        elif len(m) and float(m.min()) > 1.0:  # nothing inside, and no NaN (the minimum would be NaN)
            any_inside, seen = False, _NO_POINTS
        else:
            if math.isnan(float(m.sum())):  # a non-finite offset is never inside
                m[np.isnan(m)] = np.inf
            inside = m <= 1.0
            any_inside = bool(inside.any())
            seen = nearest[inside] if any_inside else _NO_POINTS
        # a checked field of the interface's default observed() knows every point: nothing unseen
        everything = getattr(field, "observes_everything", False)
        observed = None if everything else np.asarray(field.observed(pos), dtype=bool)
        if observed is not None and not observed.all():
            # the space the MAV occupies (or occupied: obstacles do not move) is free, though its
            # cameras cannot see it
            near = pos - mav_position
            near *= near
            observed = observed | (near.sum(axis=1) <= self._body_radius_sq)
        if observed is None or observed.all():
            unseen, unseen_index = math.inf, math.nan
        else:
            u = int(np.argmin(observed))  # the first point not observed
            unseen, unseen_index = abs(float(s[u]) - float(s[0])), float(idx[u])
        if test is None:
            hits = np.flatnonzero(collision_ahead(m)) if any_inside else _NO_INDEX
            first = int(hits[0]) if hits.size else -1
        if first < 0:
            return PathScan.nothing_ahead(
                direction,
                float(idx[-1]),
                clearance,
                collision_points=seen,
                unseen_distance=unseen,
                unseen_index=unseen_index,
            )
        k = first
        obstacle = nearest[k]
        return PathScan(
            found=True,
            direction=direction,
            index=float(idx[k]),
            path_distance=abs(float(s[k]) - float(s[0])),
            obstacle=obstacle.copy(),
            mav_distance=math.dist(obstacle, mav_position),
            clearance=clearance,
            free_index=float(idx[max(k - 1, 0)]),
            collision_points=seen,
            unseen_distance=unseen,
            unseen_index=unseen_index,
        )

    def _norms_of(self, nearest: FloatArray, pos: FloatArray) -> FloatArray:
        """Eq. (14)'s ellipsoid_norm_sq of ``nearest - pos``, one per scanned point: by the compiled
        loop into the scanner's own buffer (the same to rounding), or numpy's."""
        kernel, out = self._norms, self._norm_buffer
        m = len(pos)
        if kernel is not None and m <= len(out) and nearest.shape == pos.shape:
            try:
                norms = out[:m]
                kernel(nearest, pos, self._weights, norms)
                return norms
            except TypeError:  # not float64 (a field of the caller's): numpy's
                pass
        h = nearest - pos
        h *= h
        return h @ self._weights

    def last_feasible_index(self, index: float, field: DistanceField, direction: int = 1) -> float:
        """Fractional index of the last point reachable from ``index`` before eq. (14) first holds on
        the whole remaining trajectory (the green sphere of Fig. 6a)."""
        s0 = self.trajectory.arc_length_at(index)
        remaining = (self.trajectory.length - s0) if direction > 0 else s0
        s, idx, pos = self.points_ahead(index, direction, length=remaining)
        dist, nearest = field.query(pos)
        m = ellipsoid_norm_sq(nearest - pos, self.avoidance.desired_distance, self.avoidance.vertical_ratio)
        hits = np.flatnonzero(collision_ahead(m))
        if hits.size == 0:
            return float(idx[-1])
        return float(idx[max(int(hits[0]) - 1, 0)])
