"""Worlds made of geometric primitives, with exact distances and their rasterised distance field.

The exact geometry is the simulator's truth (collisions, the true distance to obstacles in the
summary). The controller never sees it: it reads a voxel occupancy grid of the world through its
EDT (:class:`perception.distance_field.GridDistanceField`), like the on-board map.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from perception.distance_field import GridDistanceField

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

    def signed_distance(self, points: ArrayLike) -> FloatArray:
        """Exact distance from each point to the closest obstacle surface (negative inside), m."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        if not self.obstacles:
            return np.full(len(p), np.inf)
        return np.min(np.stack([o.signed_distance(p) for o in self.obstacles]), axis=0)

    def rasterize(
        self, resolution: float, region: tuple[ArrayLike, ArrayLike] | None = None
    ) -> tuple[NDArray[np.bool_], FloatArray]:
        """Occupancy grid: a voxel is occupied when its centre lies inside an obstacle. With the
        field's half-voxel surface offset this places surfaces within +-half a voxel of the truth,
        unbiased; an obstacle thinner than a voxel may fall between centres (the worlds here are
        built of nothing thinner than 0.3 m). Returns (occupied, origin)."""
        lo, hi = (np.asarray(x, dtype=float) for x in (region or self.bounds))
        shape = np.maximum(np.ceil((hi - lo) / resolution).astype(int), 1)
        axes = [lo[k] + (np.arange(shape[k]) + 0.5) * resolution for k in range(3)]
        occ = np.zeros(shape, dtype=bool)
        gx, gy = np.meshgrid(axes[0], axes[1], indexing="ij")
        for k, z in enumerate(axes[2]):
            pts = np.stack([gx, gy, np.full_like(gx, z)], axis=-1).reshape(-1, 3)
            occ[:, :, k] = (self.signed_distance(pts) <= 0.0).reshape(shape[0], shape[1])
        return occ, lo

    def distance_field(
        self, resolution: float = 0.1, region: tuple[ArrayLike, ArrayLike] | None = None
    ) -> GridDistanceField:
        """The voxel map of this world and its EDT."""
        occ, origin = self.rasterize(resolution, region)
        return GridDistanceField(occ, origin, resolution)

    def without(self, *names: str) -> World:
        """The same world without the named obstacles (what the mission planner expected)."""
        return World(
            tuple(o for o in self.obstacles if o.name not in names), self.bounds, self.name, self.unforeseen
        )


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
