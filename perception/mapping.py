"""The occupancy map's distance field: the EDT of a window around the MAV, after each map update.

Section IV-B: "an Euclidean Distance Transform is applied after each Octomap update", so that the
collision filter can ask for the distance d_obs and the closest obstacle h_obs of any point. A full
EDT of the mission volume costs more than a camera period, so the transform is taken over a window
centred on the MAV, large enough for the path scanned ahead (``lookahead_length`` of
``mpc_teleop.obstacles``: about 6 m at the default speeds) plus the avoidance ellipsoid. Points outside
the window read as obstacle-free (inf), like the unknown space under the default policy below.

The EDT (the ``edt`` package of the ``perception`` extra, two threads; scipy's exact EDT, slower,
on the core install) gives distances only; the closest obstacle point is found
by following the field's steepest descent from the query point, h_obs = xi + d_obs * g, where g is
the unit descent direction of the voxel distances. One-sided differences toward the smaller
neighbour keep g defined on the ridges half-way between two obstacles (the middle of an aisle).

Unknown space (never observed) is a policy, ``MappingParams.unknown``:

* ``"free"`` (default): unknown voxels do not repel. This is OctoMap/DynamicEDT3D's default
  (``treatUnknownAsOccupied=False``) and what lets a MAV fly where its camera does not look: in the
  wall and pillar missions the camera faces the inspected structure, not the path, so the corridor
  ahead is never observed before the MAV is in it. Safety then relies on the camera seeing the
  path ahead in time; see docs/perception.md for what that means for the wall mission's crates.
* ``"occupied"``: unknown voxels count as obstacles (the cautious choice for a camera looking
  along the path: the MAV only advances into space it has seen free).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import distance_transform_edt

try:  # the fast multi-threaded EDT of the "perception" extra
    import edt as fast_edt
except ImportError:  # the core install: scipy's, the same exact distances
    fast_edt = None

from mpc_teleop.field import DistanceField

from .errors import MapError
from .occupancy import OccupancyMap
from .surface_kernel import refine_kernel

FloatArray = NDArray[np.float64]

UNKNOWN_POLICIES = ("free", "occupied")


@dataclass(frozen=True)
class MappingParams:
    """Distance-field settings.

    Attributes:
        window_half_extent: half size of the EDT window around the MAV, (x, y, z), m.
        unknown: "free" or "occupied": how never-observed voxels count (see the module).
        threads: threads of the EDT.
        surface_estimate: the distances reach each obstacle voxel's sub-voxel surface estimate (the
            mean of the points that fell in it) instead of its near face (see
            :meth:`MapDistanceField.query`).
        surface_spread: how many standard deviations of a voxel's points about their mean the
            estimate is moved towards the query point (along the line of sight), so that a voxel
            holding only the far side of a surface's scatter does not place it behind itself.
    """

    window_half_extent: tuple[float, float, float] = (6.0, 6.0, 2.0)
    unknown: str = "free"
    threads: int = 2
    surface_estimate: bool = True
    surface_spread: float = 1.0

    def __post_init__(self) -> None:
        w = tuple(float(x) for x in self.window_half_extent)
        if len(w) != 3 or not all(math.isfinite(x) and 0.2 <= x <= 100.0 for x in w):
            raise MapError(
                f"MappingParams.window_half_extent = {self.window_half_extent}: three values in [0.2, 100] m"
            )
        object.__setattr__(self, "window_half_extent", w)
        if self.unknown not in UNKNOWN_POLICIES:
            raise MapError(f"MappingParams.unknown = {self.unknown!r}: choose one of {UNKNOWN_POLICIES}")
        if not 1 <= self.threads <= 64:
            raise MapError(f"MappingParams.threads = {self.threads}: allowed range is [1, 64]")
        if not (math.isfinite(self.surface_spread) and 0.0 <= self.surface_spread <= 5.0):
            raise MapError(f"MappingParams.surface_spread = {self.surface_spread}: allowed range is [0, 5]")


class MapDistanceField(DistanceField):
    """A snapshot of the map's EDT over a window (implements :class:`mpc_teleop.field.DistanceField`).

    Args:
        distance: (nx, ny, nz) distance from each voxel centre to the closest obstacle voxel centre, m
            (inf when the window holds no obstacle).
        origin: world position of the window's minimum corner, m.
        resolution: voxel edge, m.
        stamp: time of the newest image in the map, s.
        observed: (nx, ny, nz) which voxels were ever observed (None: all).
        surface: the obstacle voxels' sub-voxel surface estimates, (flat indices into the window,
            (M,) in C order; their points, (M, 3) world, m, NaN where a voxel has none; how far
            each is moved towards a query point along each axis, (M, 3), m: the points' scatter
            times ``MappingParams.surface_spread``); None: every obstacle at its voxel's near face
            (see :meth:`query`).
        compiled: refine with the compiled loop of :mod:`perception.surface_kernel` (the same
            answers, bit for bit); None: where numba is installed; False: numpy.
    """

    def __init__(
        self,
        distance: NDArray[np.float32],
        origin: ArrayLike,
        resolution: float,
        stamp: float,
        observed: NDArray[np.bool_] | None = None,
        surface: tuple[NDArray[np.integer], FloatArray, FloatArray] | None = None,
        compiled: bool | None = None,
    ) -> None:
        d = np.asarray(distance, dtype=np.float32)
        if d.ndim != 3 or min(d.shape) < 1:
            raise MapError(f"distance grid must be 3-D and non-empty, got shape {d.shape}")
        if observed is not None and np.shape(observed) != d.shape:
            raise MapError(f"observed grid shape {np.shape(observed)} differs from the distances' {d.shape}")
        # which voxels were ever observed (None: all); outside the window nothing is
        self.observed_grid = None if observed is None else np.asarray(observed, dtype=bool)
        self.grid = d
        self.origin = np.asarray(origin, dtype=float).reshape(3)
        self.resolution = float(resolution)
        self._stamp = float(stamp)
        if math.isnan(self._stamp) or self._stamp == -math.inf:
            raise MapError(f"a distance field's stamp must be a time or inf, got {stamp!r}")
        self._has_obstacle = bool(np.isfinite(d).any())
        self._shape = np.asarray(d.shape, dtype=np.intp)
        self._flat = np.ascontiguousarray(d).reshape(-1)
        self._strides = np.array([d.shape[1] * d.shape[2], d.shape[2], 1], dtype=np.intp)
        # the surface estimates by voxel: slot of each window voxel in _surface (-1: none)
        self._slots: NDArray[np.int32] | None = None
        self._surface = np.zeros((0, 3))
        self._spread = np.zeros((0, 3))
        self._shape64 = self._shape.astype(np.int64)
        self._strides64 = self._strides.astype(np.int64)
        if surface is not None and len(surface[0]) and self._has_obstacle:
            flat = np.asarray(surface[0], dtype=np.intp)
            pts = np.asarray(surface[1], dtype=float).reshape(len(flat), 3)
            spread = np.asarray(surface[2], dtype=float).reshape(len(flat), 3)
            if flat.min() < 0 or flat.max() >= d.size:
                raise MapError("surface estimates for voxels outside the window")
            self._slots = np.full(d.size, -1, dtype=np.int32)
            self._slots[flat] = np.arange(len(flat), dtype=np.int32)
            self._surface = np.ascontiguousarray(pts)
            self._spread = np.ascontiguousarray(spread)
        self._kernel = refine_kernel() if compiled is not False and self._slots is not None else None
        if compiled and self._slots is not None and self._kernel is None:
            raise MapError("MapDistanceField(compiled=True) needs numba, which is not installed")

    def __getstate__(self) -> dict[str, object]:
        # sent between processes (the simulator's frame worker): not the compiled kernel (the
        # receiver loads its own) nor the window-sized slot table (rebuilt from the voxels' list)
        state = dict(self.__dict__)
        state["_kernel"] = self._kernel is not None
        if self._slots is not None:
            state["_slots"] = np.flatnonzero(self._slots >= 0).astype(np.int32)
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        if self._slots is not None:
            local = self._slots
            self._slots = np.full(self.grid.size, -1, dtype=np.int32)
            self._slots[local] = np.arange(len(local), dtype=np.int32)
        self._kernel = refine_kernel() if state["_kernel"] else None

    @property
    def stamp(self) -> float:
        return self._stamp

    @property
    def version(self) -> int:
        """Constant: the grids are fixed at construction (the stamp does not change the answers),
        so the controller may reuse an answer between steps (:attr:`mpc_teleop.field.DistanceField.version`)."""
        return 0

    def observed(self, points: FloatArray) -> NDArray[np.bool_]:
        """Which points lie in observed voxels of the window (unknown space and the space outside
        the window are not observed)."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        if self.observed_grid is None:
            return np.all(np.isfinite(pts), axis=1)
        shape = np.asarray(self.observed_grid.shape)
        finite = np.all(np.isfinite(pts), axis=1)
        ijk = np.floor((np.where(finite[:, None], pts, 0.0) - self.origin) / self.resolution).astype(np.intp)
        inside = finite & np.all((ijk >= 0) & (ijk < shape), axis=1)
        out = np.zeros(len(pts), dtype=bool)
        k = ijk[inside]
        out[inside] = self.observed_grid[k[:, 0], k[:, 1], k[:, 2]]
        return out

    def query(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        pts = np.asarray(points, dtype=float)
        if pts.ndim < 2:
            pts = np.atleast_2d(pts)
        n = len(pts)
        dist = np.full(n, np.inf)
        nearest = np.full((n, 3), np.nan)
        finite = np.isfinite(pts).all(axis=1)
        dist[~finite] = 0.0  # a non-finite query point is treated as touching an obstacle
        if not self._has_obstacle:
            return dist, nearest
        res = self.resolution
        shape = self._shape
        all_finite = bool(finite.all())
        c = ((pts if all_finite else np.where(finite[:, None], pts, 0.0)) - self.origin) / res - 0.5
        inside = ((c >= -0.5) & (c <= shape - 0.5)).all(axis=1)
        if not all_finite:
            inside &= finite
        everywhere = bool(inside.all())
        if not (everywhere or inside.any()):
            return dist, nearest
        p = pts if everywhere else pts[inside]
        c = c if everywhere else c[inside]
        np.maximum(c, 0.0, out=c)
        np.minimum(c, shape - 1, out=c)
        g = self._flat
        strides = self._strides
        # trilinear distance between the voxel centres: the 8 corners as flat indices, one gather
        i0 = np.minimum(np.floor(c).astype(np.intp), shape - 1)
        f = c - i0
        corners = (i0 @ strides)[:, None] + ((i0 < shape - 1) * strides) @ _CORNERS.T
        # weight of corner (dx, dy, dz): the product over the axes of f (d = 1) or 1 - f (d = 0)
        weights = np.where(_CORNER_BITS, f[:, None, :], 1.0 - f[:, None, :]).prod(axis=2)
        D = (weights * g[corners]).sum(axis=1)
        # steepest descent at the nearest voxel, one-sided toward the smaller neighbour: the six
        # neighbours in one gather (a neighbour beyond the window's edge is the voxel itself)
        k = np.clip(np.rint(c).astype(np.intp), 0, shape - 1)
        kb = k @ strides
        here = g[kb].astype(float)
        offsets = np.concatenate([(k < shape - 1) * strides, (k > 0) * -strides], axis=1)
        drop = np.where(offsets != 0, here[:, None] - g[kb[:, None] + offsets], 0.0)
        drop_up, drop_dn = drop[:, :3], drop[:, 3:]
        descent = np.where(drop_up >= drop_dn, np.maximum(drop_up, 0.0), -np.maximum(drop_dn, 0.0))
        norm = np.linalg.norm(descent, axis=1)
        unit = descent / np.maximum(norm, 1e-12)[:, None]
        surface = np.where(np.isfinite(D), np.maximum(D - 0.5 * res, 0.0), np.inf)
        if self._slots is not None:
            surface = self._refine(p, surface, unit * D[:, None])
        near = np.where((norm > 1e-9)[:, None], p + unit * surface[:, None], p)
        near = np.where(np.isfinite(surface)[:, None], near, np.nan)
        if everywhere:
            return surface, near
        dist[inside] = surface
        nearest[inside] = near
        return dist, nearest

    def _refine(self, p: FloatArray, face: FloatArray, reach: FloatArray) -> FloatArray:
        """The distances ``face`` (to the nearest obstacle voxel's near face) of the points ``p``,
        refined with the obstacle voxels' surface estimates.

        Among the obstacle voxels of the 3 x 3 x 3 block around the nearest one the field points
        to (``p + reach``, the descent direction times the distance between voxel centres), the
        distance g to each one's surface estimate (its points' mean m, moved towards the point by
        their scatter along the line of sight, ``spread`` per axis: g = |p - m| - |diag(spread)
        (p - m)| / |p - m|), at most the distance to its centre plus half a voxel (its far face
        along the line of sight); a voxel without an estimate counts at its near face, as before. The point's distance moves by the block's smallest g minus the block's
        smallest near-face distance: never by more than one voxel outwards; a block without
        estimates, a point in an obstacle voxel (``face`` 0) or with no obstacle voxel in the block
        keep ``face``.
        """
        res = self.resolution
        shape = self._shape
        assert self._slots is not None
        if self._kernel is not None:
            refined: FloatArray = self._kernel(
                np.ascontiguousarray(p, dtype=float),
                np.ascontiguousarray(face, dtype=float),
                np.ascontiguousarray(reach, dtype=float),
                self.origin,
                1.0 / res,
                res,
                self._shape64,
                self._strides64,
                self._slots,
                self._surface,
                self._spread,
            )
            return refined
        ok = np.isfinite(face) & (face > 0.0) & np.isfinite(reach).all(axis=1)
        if not ok.any():
            return face
        q = p[ok]
        k = np.floor((q + reach[ok] - self.origin) * (1.0 / res)).astype(np.intp)
        cand = k[:, None, :] + _BLOCK[None, :, :]  # (n, 27, 3)
        inside = ((cand >= 0) & (cand < shape)).all(axis=2)
        flat = np.clip(cand, 0, shape - 1) @ self._strides
        slot = np.where(inside, self._slots[flat], -1)
        found = slot >= 0
        centre = self.origin + (cand + 0.5) * res
        to_centre = np.sqrt(((q[:, None, :] - centre) ** 2).sum(axis=2))
        m = self._surface[np.maximum(slot, 0)]
        off = q[:, None, :] - m
        to_surface = np.sqrt((off**2).sum(axis=2))
        # the scatter along the line of sight: |diag(spread) off| / |off|
        along = np.sqrt(((off * self._spread[np.maximum(slot, 0)]) ** 2).sum(axis=2))
        to_surface = to_surface - along / np.maximum(to_surface, 1e-12)
        to_face = to_centre - 0.5 * res
        g = np.where(np.isnan(to_surface), to_face, np.minimum(to_surface, to_centre + 0.5 * res))
        g = np.where(found, g, np.inf).min(axis=1)
        # the correction is taken against the same block's near faces, so that the field keeps its
        # interpolation between voxel centres and a block without estimates changes nothing
        has = np.isfinite(g)
        shift = np.zeros_like(g)
        shift[has] = g[has] - np.where(found, to_face, np.inf).min(axis=1)[has]
        f = face[ok]
        out = face.copy()
        out[ok] = np.where(has, np.maximum(f + np.minimum(shift, res), 0.0), f)
        return out


#: the 27 voxels of a 3 x 3 x 3 block around its centre voxel, as offsets
_BLOCK = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], dtype=np.intp)

#: the 8 corners of a voxel cell, (dx, dy, dz) in {0, 1}, in x-major order
_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=np.intp)
_CORNER_BITS = _CORNERS[None, :, :] == 1


@dataclass(frozen=True)
class RefreshStats:
    """One distance-field refresh: window shape and seconds spent."""

    shape: tuple[int, int, int]
    seconds: float


class MapDistanceTransform:
    """Turns an :class:`OccupancyMap` into a :class:`MapDistanceField` around a centre, on demand.

    Args:
        occupancy: the map.
        params: window, unknown-space policy, threads.
    """

    def __init__(self, occupancy: OccupancyMap, params: MappingParams | None = None) -> None:
        self.map = occupancy
        self.params = params or MappingParams()
        # the last window, its obstacles and their EDT: reused while neither changes (a MAV that
        # holds or hovers, a view that adds no obstacle voxel), the transform being 10-50 ms
        self._last: tuple[tuple[slice, slice, slice], NDArray[np.bool_], NDArray[np.float32]] | None = None
        self.reused = 0

    def obstacles(self, window: tuple[slice, slice, slice]) -> NDArray[np.bool_]:
        """What repels in the window: occupied voxels, plus unknown ones under the "occupied" policy."""
        m = self.map
        occ = m.observed[window] & (m.logodds[window] > m.l_occ)
        if self.params.unknown == "occupied":
            occ |= ~m.observed[window]
        return occ

    def refresh(self, centre: ArrayLike, stamp: float) -> tuple[MapDistanceField, RefreshStats]:
        """The EDT of the window around ``centre`` (world, m), stamped ``stamp`` (s, finite).

        Raises:
            MapError: a non-finite centre or stamp.
        """
        if not (isinstance(stamp, int | float) and math.isfinite(stamp)):
            raise MapError(f"refresh stamp must be a finite time, got {stamp!r}")
        t0 = time.perf_counter()
        c = np.asarray(centre, dtype=float).reshape(3)
        if not np.all(np.isfinite(c)):
            raise MapError(f"window centre must be finite, got {c.tolist()}")
        h = np.asarray(self.params.window_half_extent)
        win = self.map.index_window(c - h, c + h)
        if any(s.stop <= s.start for s in win):  # the MAV is outside the mapped volume
            win = tuple(slice(0, 1) if s.stop <= s.start else s for s in win)  # type: ignore[assignment]
        occ = self.obstacles(win)
        origin = self.map.origin + np.array([s.start for s in win]) * self.map.resolution
        res = self.map.resolution
        last = self._last
        if last is not None and last[0] == win and np.array_equal(last[1], occ):
            dist = last[2]
            self.reused += 1
        elif occ.any():
            free = np.ascontiguousarray((~occ).astype(np.uint8))
            if fast_edt is not None:
                dist = fast_edt.edt(free, anisotropy=(res, res, res), black_border=False, parallel=self.params.threads)
            else:
                dist = distance_transform_edt(free, sampling=(res, res, res))
            dist = np.asarray(dist, dtype=np.float32)
        else:
            dist = np.full(occ.shape, np.inf, dtype=np.float32)
        self._last = (win, occ, dist)
        surface = None
        if self.params.surface_estimate and occ.any():
            local, points, std = self.map.surface_in(win, occ)
            surface = (local, points, std * self.params.surface_spread)
        field = MapDistanceField(dist, origin, res, stamp, observed=self.map.observed[win].copy(), surface=surface)
        return field, RefreshStats(occ.shape, time.perf_counter() - t0)
