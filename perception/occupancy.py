"""A voxel occupancy map with OctoMap's semantics, dense over the mission volume and vectorised.

Each voxel holds the log-odds L = log(p / (1 - p)) of being occupied (section IV-B: the paper's map
is an OctoMap). Inserting a point cloud taken from a sensor origin works as OctoMap's
``insertPointCloud``:

* every voxel a ray crosses on its way to its end point is a *miss* (free space along the ray), the
  end point's voxel is a *hit*; a voxel that is hit by any ray of the cloud is not also a miss;
* a ray longer than ``max_range`` is cut there and clears free space only (no hit);
* rays ending in the same voxel are cast once (OctoMap's ``discretize=True``);
* each voxel is updated once per cloud, however many rays touch it:
  L <- clamp(L + log-odds(p_hit or p_miss), L_min, L_max) (clamping keeps the map able to change);
* a voxel never touched is *unknown*; it is *occupied* when L > log-odds(occupancy_threshold),
  *free* otherwise.

Besides the log-odds, each voxel keeps where in it its end points fell (:attr:`OccupancyMap.surface`):
the sums of their offsets from the voxel's centre and of their squares, weighted by the inverse
variance of a stereo point's depth (w = (1 m / r)^4 at a range r: the depth error grows as r^2),
and the sum of the weights. They give a sub-voxel estimate of the surface inside the voxel, the
points' weighted mean and their scatter about it per axis (:meth:`OccupancyMap.surface_points`),
which the distance field uses instead of the voxel's near face: a face lying on a voxel boundary
spreads its noisy points over the two voxels either side of it, and the near face of the front one
is a whole voxel in front of the surface, while the mean of the points that fell in it lies just
in front of the surface.

Rays are traversed by sampling them every ``ray_step * resolution`` (1.0 by default: a ray that
only clips the corner of a voxel can miss it, where OctoMap's exact traversal would count it).
The grid is dense and bounded: points and ray parts outside it are ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import MapError
from .ray_kernel import carve_kernel
from .surface_kernel import add_kernel, gather_kernel

FloatArray = NDArray[np.float64]

UNKNOWN, FREE, OCCUPIED = -1, 0, 1


def logodds(p: float) -> float:
    """log(p / (1 - p))."""
    return math.log(p / (1.0 - p))


@dataclass(frozen=True)
class OccupancyParams:
    """Occupancy map settings (defaults are OctoMap's).

    Attributes:
        resolution: voxel edge, m.
        prob_hit: p(occupied | hit), OctoMap's probHit.
        prob_miss: p(occupied | ray passed through), OctoMap's probMiss.
        clamp_min: lower clamping probability, OctoMap's clampingThresMin.
        clamp_max: upper clamping probability, OctoMap's clampingThresMax.
        occupancy_threshold: a voxel is occupied above this probability.
        max_range: rays are cut at this length from the sensor, m (<= 0: no limit).
        ray_step: sampling step along the rays, as a fraction of the resolution.
    """

    resolution: float = 0.1
    prob_hit: float = 0.7
    prob_miss: float = 0.4
    clamp_min: float = 0.1192
    clamp_max: float = 0.971
    occupancy_threshold: float = 0.5
    max_range: float = 6.0
    ray_step: float = 1.0

    def __post_init__(self) -> None:
        def bad(name: str, allowed: str) -> MapError:
            return MapError(f"OccupancyParams.{name} = {getattr(self, name)!r}: allowed range is {allowed}")

        if not (math.isfinite(self.resolution) and 0.01 <= self.resolution <= 2.0):
            raise bad("resolution", "[0.01, 2] m")
        if not 0.5 < self.prob_hit < 1.0:
            raise bad("prob_hit", "(0.5, 1)")
        if not 0.0 < self.prob_miss < 0.5:
            raise bad("prob_miss", "(0, 0.5)")
        if not 0.0 < self.clamp_min < self.occupancy_threshold < self.clamp_max < 1.0:
            raise MapError(
                "OccupancyParams: need 0 < clamp_min < occupancy_threshold < clamp_max < 1, got "
                f"{self.clamp_min}, {self.occupancy_threshold}, {self.clamp_max}"
            )
        if not (math.isfinite(self.max_range) and self.max_range <= 1000.0):
            raise bad("max_range", "(-inf, 1000] m")
        if not 0.05 <= self.ray_step <= 1.0:
            raise bad("ray_step", "[0.05, 1]")


@dataclass(frozen=True)
class InsertStats:
    """What one insertion changed: numbers of rays, hit voxels and free voxels updated."""

    rays: int
    hits: int
    misses: int


class OccupancyMap:
    """Dense log-odds voxel grid over ``[lo, hi)``.

    Args:
        lo, hi: corners of the mapped volume, world ENU, m.
        params: resolution, sensor model and clamping.
        compiled: carve free space with the compiled kernel of :mod:`perception.ray_kernel` (the
            same voxels, several times faster) and gather the surface estimates with that of
            :mod:`perception.surface_kernel` (the same values); None: where numba is installed;
            False: numpy.
    """

    def __init__(
        self, lo: ArrayLike, hi: ArrayLike, params: OccupancyParams | None = None, compiled: bool | None = None
    ) -> None:
        self.params = p = params or OccupancyParams()
        lo_a, hi_a = np.asarray(lo, dtype=float).reshape(3), np.asarray(hi, dtype=float).reshape(3)
        if not (np.all(np.isfinite(lo_a)) and np.all(np.isfinite(hi_a)) and np.all(hi_a > lo_a)):
            raise MapError(f"map bounds need finite lo < hi, got lo={lo_a.tolist()} hi={hi_a.tolist()}")
        self.origin = lo_a
        self.resolution = p.resolution
        self.shape = tuple(int(n) for n in np.maximum(np.ceil((hi_a - lo_a) / p.resolution), 1))
        size = int(np.prod(self.shape))
        if size > 200_000_000:
            raise MapError(
                f"map of {self.shape} voxels is too large; enlarge the resolution or shrink the volume"
            )
        self.logodds = np.zeros(self.shape, dtype=np.float32)
        self.observed = np.zeros(self.shape, dtype=bool)
        self.l_hit = np.float32(logodds(p.prob_hit))
        self.l_miss = np.float32(logodds(p.prob_miss))
        self.l_min = np.float32(logodds(p.clamp_min))
        self.l_max = np.float32(logodds(p.clamp_max))
        self.l_occ = np.float32(logodds(p.occupancy_threshold))
        self._strides = np.array([self.shape[1] * self.shape[2], self.shape[2], 1], dtype=np.int64)
        self._mark = np.zeros(size, dtype=np.int32)  # half the memory traffic of int64 in _unique
        self._is_hit = np.zeros(size, dtype=bool)
        # per voxel: the weighted sums of its end points' offsets from its centre (x, y, z, in
        # voxels), the sum of their weights, and the weighted sums of the offsets' squares (see the
        # module)
        self.surface = np.zeros((size, 7), dtype=np.float32)
        self._kernel = carve_kernel() if compiled is not False else None
        self._gather = gather_kernel() if compiled is not False else None
        self._add = add_kernel() if compiled is not False else None
        if compiled and self._kernel is None:
            raise MapError("OccupancyMap(compiled=True) needs numba, which is not installed")
        # the kernel stamps the voxels it has taken in _mark with a negative number per insertion:
        # _unique only writes positions (>= 0) there, so the two never mistake each other's marks
        self._stamp = 0
        # write every page now: zeroed pages the kernel hands out lazily would otherwise be faulted
        # in by the first clouds that reach them, making those insertions several times slower
        for a in (self.logodds, self.observed, self._mark, self._is_hit, self.surface):
            a.fill(0)
        self.updates = 0

    @property
    def hi(self) -> FloatArray:
        return self.origin + np.asarray(self.shape) * self.resolution

    def _flat(self, pts: NDArray[np.floating[Any]]) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Flat voxel index of each point (float64 or float32) and whether it lies inside the grid."""
        flat = np.zeros(len(pts), dtype=np.int64)
        inside = np.ones(len(pts), dtype=bool)
        inv = 1.0 / self.resolution
        for k in range(3):
            i = np.floor((pts[:, k] - self.origin[k]) * inv).astype(np.int64)
            inside &= (i >= 0) & (i < self.shape[k])
            flat += i * self._strides[k]
        return flat, inside

    def _span(self, o: FloatArray, unit: FloatArray, length: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Where each ray ``o + t unit``, 0 <= t <= length, lies inside the map's box: [start, stop]
        along the ray (start is 0 when ``o`` is inside), m; stop <= start when the ray misses it."""
        lo, hi = self.origin, self.hi
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / unit
            a = (lo - o) * inv
            b = (hi - o) * inv
        near = np.where(np.isnan(a), -np.inf, np.minimum(a, b))
        far = np.where(np.isnan(a), np.inf, np.maximum(a, b))
        # an axis the ray is parallel to: inside the slab for ever, or never
        parallel = unit == 0.0
        outside = parallel & ((o < lo) | (o > hi))
        near = np.where(parallel, -np.inf, near)
        far = np.where(parallel, np.where(outside, -np.inf, np.inf), far)
        start = np.maximum(np.max(near, axis=1), 0.0)
        stop = np.minimum(np.min(far, axis=1), length)
        return start, stop

    def _unique(self, flat: NDArray[np.int64]) -> NDArray[np.signedinteger[Any]]:
        """Positions of one occurrence of each distinct value of ``flat``, in O(n) (no sort)."""
        pos: NDArray[np.signedinteger[Any]] = np.arange(flat.size, dtype=np.int32 if flat.size < 2**31 else np.int64)
        if flat.size == 0:
            return pos
        self._mark[flat] = pos  # whichever duplicate wins, exactly one position matches it
        return pos[self._mark[flat] == pos]

    def insert_point_cloud(self, points: ArrayLike, origin: ArrayLike) -> InsertStats:
        """Insert a cloud of end points seen from the sensor ``origin`` (world frame, m).

        Raises:
            MapError: points not (N, 3), or a non-finite origin.
        """
        pts = np.asarray(points, dtype=float)
        o = np.asarray(origin, dtype=float).reshape(-1)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise MapError(f"a point cloud must be (N, 3), got shape {pts.shape}")
        if o.size != 3 or not np.all(np.isfinite(o)):
            raise MapError(f"the sensor origin must be 3 finite values, got {o.tolist()}")
        finite = np.isfinite(pts[:, 0] + pts[:, 1] + pts[:, 2])  # a nan or inf coordinate, or both infs
        if not finite.all():
            pts = pts[finite]
        if len(pts) == 0:
            return InsertStats(0, 0, 0)
        p = self.params
        d = pts - o
        r = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + d[:, 2] ** 2)
        keep = r > 1e-9
        if not keep.all():
            pts, d, r = pts[keep], d[keep], r[keep]
        unit = d / r[:, None]
        limited = p.max_range > 0
        is_hit = (r <= p.max_range) if limited else np.ones(len(r), dtype=bool)
        length = np.minimum(r, p.max_range) if limited else r
        end = o + unit * length[:, None]

        # hits: the end voxel of each ray that ends within range
        hit_pts = pts[is_hit]
        hit_flat, hit_in = self._flat(hit_pts)
        if not hit_in.all():
            hit_flat, hit_pts = hit_flat[hit_in], hit_pts[hit_in]
        first = self._unique(hit_flat)
        hits = hit_flat[first]
        if hits.size:
            self._add_surface(hit_pts, hit_flat, first, o)

        # misses: the free voxels crossed short of each ray's end voxel (see _free_voxels)
        end_flat, end_in = self._flat(end)
        free = self._free_voxels(o, unit, length, end_flat, end_in)
        if free.size and hits.size:
            self._is_hit[hits] = True
            free = free[~self._is_hit[free]]
            self._is_hit[hits] = False

        lo_v = self.logodds.reshape(-1)
        obs = self.observed.reshape(-1)
        if free.size:
            lo_v[free] = np.clip(lo_v[free] + self.l_miss, self.l_min, self.l_max)
            obs[free] = True
        if hits.size:
            lo_v[hits] = np.clip(lo_v[hits] + self.l_hit, self.l_min, self.l_max)
            obs[hits] = True
        self.updates += 1
        return InsertStats(len(pts), int(hits.size), int(free.size))

    def _add_surface(
        self,
        pts: FloatArray,
        flat: NDArray[np.int64],
        first: NDArray[np.signedinteger[Any]],
        o: FloatArray,
    ) -> None:
        """Add the end points ``pts`` (in voxels ``flat``, whose distinct ones are at positions
        ``first``, as :meth:`_unique` just left them in ``_mark``) to their voxels' surface sums."""
        if self._add is not None:
            self._add(
                np.ascontiguousarray(pts, dtype=float),
                np.ascontiguousarray(flat, dtype=np.int64),
                np.asarray(first, dtype=np.int64),
                self._mark,
                self.origin,
                1.0 / self.resolution,
                np.ascontiguousarray(o, dtype=float),
                self.surface,
            )
            return
        v = (pts - self.origin) * (1.0 / self.resolution)
        offset = v - np.floor(v) - 0.5  # in [-0.5, 0.5) voxel
        d = pts - o
        r2 = np.maximum(d[:, 0] ** 2 + d[:, 1] ** 2 + d[:, 2] ** 2, 1e-4)
        w = 1.0 / (r2 * r2)  # (1 m / r)^4: the inverse variance of a stereo depth, up to a constant
        owner = self._mark[flat]  # each point's voxel's representative position (O(n), no sort)
        n = len(flat)
        sums = np.empty((len(first), 7))
        for k in range(3):
            wo = w * offset[:, k]
            sums[:, k] = np.bincount(owner, weights=wo, minlength=n)[first]
            sums[:, 4 + k] = np.bincount(owner, weights=wo * offset[:, k], minlength=n)[first]
        sums[:, 3] = np.bincount(owner, weights=w, minlength=n)[first]
        self.surface[flat[first]] += sums.astype(np.float32)

    def _free_voxels(
        self,
        o: FloatArray,
        unit: FloatArray,
        length: FloatArray,
        end_flat: NDArray[np.int64],
        end_in: NDArray[np.bool_],
    ) -> NDArray[np.int64]:
        """Distinct flat indices of the voxels the rays ``o + t unit`` cross before their end voxel
        (``end_flat``), sampled inside the grid every ``ray_step`` voxel from the grid's entry up to
        one step short of ``length`` (a sample nearer the end point falls in the end voxel or, for a
        ray grazing a surface, in a voxel of that surface).

        The samples are computed in voxel units as int32 keys, ray by ray in a 2-D block per
        class of lengths (rays up to 8, 16, 32, ... voxels), so that a short ray does not pay
        for the longest one's samples.
        """
        inv = 1.0 / self.resolution
        step = self.params.ray_step
        # one ray per distinct end voxel (rays into the same voxel cross the same ones, as
        # OctoMap's discretized insertion), and only where it crosses the mapped volume: a far point
        # (or no max_range) costs what the map's size allows, not what the ray's length asks
        inner = np.flatnonzero(end_in)
        rep = np.concatenate([inner[self._unique(end_flat[inner])], np.flatnonzero(~end_in)])
        unit, end_flat = unit[rep], end_flat[rep]
        start, stop = self._span(o, unit, length[rep])
        start, stop = start * inv, stop * inv  # in voxels
        live = (stop > start) & np.isfinite(stop)  # (the span is finite: the grid is)
        if not live.all():
            unit, start, stop, end_flat = unit[live], start[live], stop[live], end_flat[live]
        if stop.size == 0:
            return np.zeros(0, dtype=np.int64)
        top = (np.asarray(self.shape) - 1).astype(np.float32)
        o32 = ((o - self.origin) * inv).astype(np.float32)  # the origin in voxel units
        u32 = unit.astype(np.float32)
        if self._kernel is not None:
            if self._stamp <= -(2**31) + 2:  # stamps used up: start again from a clean scratch
                self._mark.fill(0)
                self._stamp = 0
            self._stamp -= 1
            bound = int(np.sum(np.ceil((stop - start) / step))) + 2 * len(stop)
            keys = np.empty(min(bound, self._mark.size), dtype=np.int64)
            n = self._kernel(
                o32, u32, start, stop, end_flat, top, self._strides, step, self._mark, self._stamp, keys
            )
            return keys[:n]
        strides = self._strides.astype(np.int32)
        out = []
        edge = 8.0
        lower = 0.0
        longest = float(stop.max())
        while lower < longest:
            sel = np.flatnonzero((stop > lower) & (stop <= edge))
            lower, edge = edge, 2.0 * edge
            if sel.size == 0:
                continue
            first = float(np.floor(start[sel].min() / step))
            k_max = int(np.ceil(stop[sel].max() / step)) + 1 - int(first)
            t = ((first + np.arange(k_max, dtype=np.float32)) * np.float32(step))[None, :]
            valid = (t >= start[sel, None]) & (t <= stop[sel, None] - step)
            flat = np.zeros(valid.shape, dtype=np.int32)
            for k in range(3):
                c = o32[k] + u32[sel, k, None] * t
                np.clip(c, 0.0, top[k], out=c)  # the span keeps samples inside, up to rounding
                flat += c.astype(np.int32) * strides[k]
            valid &= flat != end_flat[sel, None]
            # consecutive samples of a ray often share a voxel: drop those repeats first (cheap,
            # sequential) before the random-access de-duplication over the whole grid
            repeat = (flat[:, 1:] == flat[:, :-1]) & valid[:, :-1]
            valid[:, 1:] &= ~repeat
            out.append(flat[valid])
        if not out:
            return np.zeros(0, dtype=np.int64)
        flat_all = np.concatenate(out).astype(np.int64)
        return flat_all[self._unique(flat_all)]

    # --- reading the map -------------------------------------------------------------------------

    def occupied(self) -> NDArray[np.bool_]:
        """(nx, ny, nz) True where the voxel is occupied."""
        return self.observed & (self.logodds > self.l_occ)

    def free(self) -> NDArray[np.bool_]:
        return self.observed & (self.logodds <= self.l_occ)

    def unknown(self) -> NDArray[np.bool_]:
        return ~self.observed

    def state(self) -> NDArray[np.int8]:
        """UNKNOWN (-1), FREE (0) or OCCUPIED (1) per voxel."""
        out = np.full(self.shape, UNKNOWN, dtype=np.int8)
        out[self.free()] = FREE
        out[self.occupied()] = OCCUPIED
        return out

    def probability(self) -> NDArray[np.float32]:
        """p(occupied) per voxel (0.5 where unknown)."""
        return (1.0 / (1.0 + np.exp(-self.logodds))).astype(np.float32)

    def state_at(self, points: ArrayLike) -> NDArray[np.int8]:
        """UNKNOWN/FREE/OCCUPIED at world points (UNKNOWN outside the grid)."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        flat, inside = self._flat(pts)
        out = np.full(len(pts), UNKNOWN, dtype=np.int8)
        f = flat[inside]
        occ = self.observed.reshape(-1)[f]
        val = self.logodds.reshape(-1)[f]
        out[inside] = np.where(occ, np.where(val > self.l_occ, OCCUPIED, FREE), UNKNOWN)
        return out

    def surface_points(self, flat: NDArray[np.integer]) -> tuple[FloatArray, FloatArray]:
        """The surface estimate in each voxel of the flat indices ``flat``: the weighted mean of the
        end points that fell in it (world, m; inside the voxel) and their weighted standard
        deviation about it along x, y and z (m), NaN where no point did (a voxel set occupied
        otherwise)."""
        flat = np.asarray(flat, dtype=np.intp)
        return self._surface_at(flat, np.unravel_index(flat, self.shape), self.origin)

    def surface_in(
        self, window: tuple[slice, slice, slice], mask: NDArray[np.bool_]
    ) -> tuple[NDArray[np.intp], FloatArray, FloatArray]:
        """The voxels of ``window`` where ``mask`` (its shape) is True, as flat indices into the
        window (C order), and their surface estimates (:meth:`surface_points`)."""
        start = [w.start for w in window]
        if self._gather is not None:
            local_c, points, std = self._gather(
                np.ascontiguousarray(mask, dtype=bool),
                np.asarray(start, dtype=np.int64),
                self._strides,
                self.surface,
                self.origin + np.asarray(start) * self.resolution,
                self.resolution,
                int(np.count_nonzero(mask)),
            )
            return local_c.astype(np.intp), points, std
        local = np.flatnonzero(mask)
        ijk = np.unravel_index(local, mask.shape)
        s0, s1, _ = self._strides
        flat = (ijk[0] + start[0]) * s0 + (ijk[1] + start[1]) * s1 + (ijk[2] + start[2])
        return (local, *self._surface_at(flat, ijk, self.origin + np.asarray(start) * self.resolution))

    def _surface_at(
        self, flat: NDArray[np.integer], ijk: tuple[NDArray[np.intp], ...], origin: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        s = self.surface[flat]
        with np.errstate(invalid="ignore", divide="ignore"):
            inv = 1.0 / s[:, 3:4].astype(float)
            mean = s[:, :3] * inv
            std = np.sqrt(np.maximum(s[:, 4:] * inv - mean * mean, 0.0)) * self.resolution
        none = ~(s[:, 3] > 0.0)
        mean[none] = np.nan
        std[none] = np.nan
        points = np.empty((len(flat), 3))
        for a in range(3):
            points[:, a] = (ijk[a] + 0.5 + np.clip(mean[:, a], -0.5, 0.5)) * self.resolution + origin[a]
        return points, std

    def centres(self, mask: NDArray[np.bool_]) -> FloatArray:
        """World centres of the voxels where ``mask`` is True, m."""
        return self.origin + (np.argwhere(mask) + 0.5) * self.resolution

    def index_window(self, lo: ArrayLike, hi: ArrayLike) -> tuple[slice, slice, slice]:
        """Index slices of the voxels overlapping the box [lo, hi] (clipped to the grid)."""
        a = np.floor((np.asarray(lo, dtype=float) - self.origin) / self.resolution).astype(int)
        b = np.ceil((np.asarray(hi, dtype=float) - self.origin) / self.resolution).astype(int)
        a = np.clip(a, 0, np.asarray(self.shape))
        b = np.clip(b, a, np.asarray(self.shape))
        return (slice(a[0], b[0]), slice(a[1], b[1]), slice(a[2], b[2]))
