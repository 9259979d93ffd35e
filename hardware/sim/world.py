"""Worlds made of geometric primitives, with exact distances and their rasterised distance field.

The exact geometry is the simulator's truth (collisions, the true distance to obstacles in the
summary). The controller never sees it: it reads a voxel occupancy grid of the world through its
EDT (:class:`perception.distance_field.GridDistanceField`), like the on-board map.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from perception.distance_field import GridDistanceField
from perception.errors import MapError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Box:
    """Axis-aligned box between ``lo`` and ``hi`` (world ENU, m)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    name: str = "box"

    def __post_init__(self) -> None:
        if not all(h > lo for lo, h in zip(self.lo, self.hi, strict=True)):
            raise ValueError(f"{self.name}: every hi must exceed lo, got lo={self.lo} hi={self.hi}")

    def signed_distance(self, p: FloatArray) -> FloatArray:
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        c, e = (lo + hi) / 2, (hi - lo) / 2
        q = np.abs(p - c) - e
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        inside = np.minimum(np.max(q, axis=-1), 0.0)
        return outside + inside


@dataclass(frozen=True)
class Cylinder:
    """Vertical cylinder of ``radius`` around (x, y) from ``z0`` to ``z1`` (m)."""

    x: float
    y: float
    radius: float
    z0: float
    z1: float
    name: str = "cylinder"

    def __post_init__(self) -> None:
        if not (self.radius > 0 and self.z1 > self.z0):
            raise ValueError(f"{self.name}: need radius > 0 and z1 > z0")

    def signed_distance(self, p: FloatArray) -> FloatArray:
        r = np.hypot(p[..., 0] - self.x, p[..., 1] - self.y) - self.radius
        zc, ze = (self.z0 + self.z1) / 2, (self.z1 - self.z0) / 2
        h = np.abs(p[..., 2] - zc) - ze
        q = np.stack([r, h], axis=-1)
        return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(np.max(q, axis=-1), 0.0)


Primitive = Box | Cylinder


@dataclass(frozen=True)
class World:
    """A set of obstacles inside a flight volume.

    Attributes:
        obstacles: the primitives, m.
        bounds: ((xmin, ymin, zmin), (xmax, ymax, zmax)) of the flight volume, m.
        name: for plots and logs.
    """

    obstacles: tuple[Primitive, ...]
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]]
    name: str = "world"
    unforeseen: tuple[str, ...] = field(default=())  # names of obstacles the mission does not expect

    @cached_property
    def _arrays(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """The obstacles as arrays: box centres and half extents (B, 3), cylinder axes and radii
        (C, 3: x, y, radius) and their vertical centres and half heights (C, 2), m."""
        boxes = [o for o in self.obstacles if isinstance(o, Box)]
        cyls = [o for o in self.obstacles if isinstance(o, Cylinder)]
        lo = np.array([b.lo for b in boxes], dtype=float).reshape(-1, 3)
        hi = np.array([b.hi for b in boxes], dtype=float).reshape(-1, 3)
        axes = np.array([(c.x, c.y, c.radius) for c in cyls], dtype=float).reshape(-1, 3)
        zs = np.array([((c.z0 + c.z1) / 2, (c.z1 - c.z0) / 2) for c in cyls], dtype=float).reshape(-1, 2)
        return (lo + hi) / 2, (hi - lo) / 2, axes, zs

    def signed_distance(self, points: ArrayLike) -> FloatArray:
        """Exact distance from each point to the closest obstacle surface (negative inside), m.

        All obstacles at once (the same formulas as :meth:`Box.signed_distance` and
        :meth:`Cylinder.signed_distance`, broadcast over (points, obstacles))."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        if not self.obstacles:
            return np.full(len(p), np.inf)
        centre, half, axes, zs = self._arrays
        best = np.full(len(p), np.inf)
        if len(centre):
            q = np.abs(p[:, None, :] - centre[None]) - half[None]
            d = np.sqrt(np.sum(np.maximum(q, 0.0) ** 2, axis=-1)) + np.minimum(np.max(q, axis=-1), 0.0)
            best = np.min(d, axis=1)
        if len(axes):
            r = (
                np.hypot(p[:, 0, None] - axes[None, :, 0], p[:, 1, None] - axes[None, :, 1])
                - axes[None, :, 2]
            )
            h = np.abs(p[:, 2, None] - zs[None, :, 0]) - zs[None, :, 1]
            d = np.hypot(np.maximum(r, 0.0), np.maximum(h, 0.0)) + np.minimum(np.maximum(r, h), 0.0)
            best = np.minimum(best, np.min(d, axis=1))
        return best

    def rasterize(
        self, resolution: float, region: tuple[ArrayLike, ArrayLike] | None = None
    ) -> tuple[NDArray[np.bool_], FloatArray]:
        """Occupancy grid: a voxel is occupied when its centre lies inside an obstacle. With the
        field's half-voxel surface offset this places surfaces within +-half a voxel of the truth,
        unbiased; an obstacle thinner than a voxel may fall between centres (the worlds here are
        built of nothing thinner than 0.3 m). Returns (occupied, origin).

        The test is separable: a box is the product of three intervals along the grid's axes, a
        vertical cylinder a disc in (x, y) times an interval in z; each is written into its own
        sub-block of the grid (the same per-axis tests as ``signed_distance(centre) <= 0``)."""
        lo, hi = (np.asarray(x, dtype=float) for x in (region or self.bounds))
        shape = np.maximum(np.ceil((hi - lo) / resolution).astype(int), 1)
        axes = [lo[k] + (np.arange(shape[k]) + 0.5) * resolution for k in range(3)]
        occ = np.zeros(shape, dtype=bool)

        def span(k: int, inside: NDArray[np.bool_]) -> slice | None:
            idx = np.flatnonzero(inside)
            return slice(int(idx[0]), int(idx[-1]) + 1) if idx.size else None

        for o in self.obstacles:
            if isinstance(o, Box):
                c = (np.asarray(o.lo) + np.asarray(o.hi)) / 2
                e = (np.asarray(o.hi) - np.asarray(o.lo)) / 2
                spans = [span(k, np.abs(axes[k] - c[k]) - e[k] <= 0.0) for k in range(3)]
                if all(sl is not None for sl in spans):
                    occ[spans[0], spans[1], spans[2]] = True
            else:
                sx = span(0, np.abs(axes[0] - o.x) - o.radius <= 0.0)
                sy = span(1, np.abs(axes[1] - o.y) - o.radius <= 0.0)
                zc, ze = (o.z0 + o.z1) / 2, (o.z1 - o.z0) / 2
                sz = span(2, np.abs(axes[2] - zc) - ze <= 0.0)
                if sx is None or sy is None or sz is None:
                    continue
                disc = np.hypot(axes[0][sx, None] - o.x, axes[1][None, sy] - o.y) - o.radius <= 0.0
                occ[sx, sy, sz] |= disc[:, :, None]
        return occ, lo

    def distance_field(
        self,
        resolution: float = 0.1,
        region: tuple[ArrayLike, ArrayLike] | None = None,
        cache: Path | Literal["default"] | None = "default",
    ) -> GridDistanceField:
        """The voxel map of this world and its EDT.

        Args:
            resolution: voxel edge, m.
            region: (lo, hi) corners of the mapped volume, m (default: the world's bounds).
            cache: a directory keeping the EDTs already computed, keyed by the occupancy grid, its
                placement and the EDT's code; "default": :func:`field_cache`; None: computed every
                time. A start-up of ``mpc-teleop sim`` is then the rasterisation (milliseconds) and
                one file read instead of the EDT (0.6 s of CPU for the wall mission's 2.1 M voxels).
        """
        occ, origin = self.rasterize(resolution, region)
        if cache == "default":
            cache = field_cache()
        if cache is None:
            return GridDistanceField(occ, origin, resolution)
        import hashlib

        import perception.distance_field as module

        key = hashlib.sha256()
        for part in (np.packbits(occ).tobytes(), repr(occ.shape).encode(), origin.tobytes()):
            key.update(part)
        key.update(repr(float(resolution)).encode())
        key.update(Path(module.__file__ or "").read_bytes())  # a changed EDT invalidates the cache
        path = cache / f"edt-{key.hexdigest()[:32]}.npy"
        if path.exists():
            try:
                return GridDistanceField(occ, origin, resolution, nearest=np.load(path))
            except (OSError, ValueError, MapError):
                pass  # a damaged or foreign file: computed again below
        fld = GridDistanceField(occ, origin, resolution)
        if fld.nearest is not None:
            try:
                cache.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(f".{os.getpid()}.tmp")
                with open(tmp, "wb") as f:
                    np.save(f, fld.nearest)
                os.replace(tmp, path)  # atomic: concurrent flights never read half a file
            except OSError:
                pass  # a read-only cache only costs time
        return fld

    def without(self, *names: str) -> World:
        """The same world without the named obstacles (what the mission planner expected)."""
        return World(
            tuple(o for o in self.obstacles if o.name not in names), self.bounds, self.name, self.unforeseen
        )


def field_cache() -> Path | None:
    """Where the simulator keeps the EDTs of its worlds' voxel maps: ``$MPC_TELEOP_CACHE/fields``,
    else ``$XDG_CACHE_HOME/mpc-teleop/fields``, else ``~/.cache/mpc-teleop/fields``;
    ``MPC_TELEOP_CACHE=off`` keeps nothing (None)."""
    root = os.environ.get("MPC_TELEOP_CACHE")
    if root is not None:
        return None if root.strip().lower() in ("", "0", "off", "none") else Path(root) / "fields"
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "mpc-teleop" / "fields"


def hall(size: tuple[float, float, float], thickness: float = 0.5) -> tuple[Box, ...]:
    """Floor, ceiling and four walls enclosing [0, size] (m)."""
    x, y, z = size
    t = thickness
    return (
        Box((-t, -t, -t), (x + t, y + t, 0.0), "floor"),
        Box((-t, -t, z), (x + t, y + t, z + t), "ceiling"),
        Box((-t, -t, 0.0), (0.0, y + t, z), "wall_west"),
        Box((x, -t, 0.0), (x + t, y + t, z), "wall_east"),
        Box((-t, -t, 0.0), (x + t, 0.0, z), "wall_south"),
        Box((-t, y, 0.0), (x + t, y + t, z), "wall_north"),
    )
