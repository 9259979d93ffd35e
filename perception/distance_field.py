"""Distance field of a voxel occupancy grid: the Euclidean distance transform (EDT) of its free space.

Queries return the distance from a point to the closest occupied voxel's surface and that surface
point (distance to the voxel centre minus half a voxel, so a 0.1 m grid is within about 0.05 m of
the exact geometry). Implements :class:`mpc_teleop.field.DistanceField`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import distance_transform_edt

from mpc_teleop.field import DistanceField

from .errors import MapError
from .field_kernel import kernel_table, query_kernel

FloatArray = NDArray[np.float64]


class GridDistanceField(DistanceField):
    """EDT of a boolean occupancy grid (True = occupied).

    Args:
        occupied: (nx, ny, nz) bool, voxel (i, j, k) covers origin + [i, i+1) * resolution etc.
        origin: world position of the grid's minimum corner, m.
        resolution: voxel edge, m.
        stamp: time of the data, s (inf: always fresh).
        nearest: the EDT's nearest occupied voxel per voxel, (nx, ny, nz, 3) integer indices, as
            :attr:`nearest` gives it (a cached field); computed when None.
        compiled: answer queries with the compiled loop of :mod:`perception.field_kernel` (the same
            answers, bit for bit, in a few microseconds); None: where numba is installed; False:
            numpy. The kernel is compiled (or loaded from numba's cache) here, not in a query.
    """

    def __init__(
        self,
        occupied: NDArray[np.bool_],
        origin: FloatArray,
        resolution: float,
        stamp: float = np.inf,
        nearest: NDArray[np.integer] | None = None,
        compiled: bool | None = None,
    ):
        occ = np.asarray(occupied, dtype=bool)
        if occ.ndim != 3 or min(occ.shape) < 1:
            raise MapError(f"occupancy grid must be 3-D and non-empty, got shape {occ.shape}")
        if not (np.isfinite(resolution) and resolution > 0):
            raise MapError(f"resolution must be positive, got {resolution}")
        self.occupied = occ
        self.origin = np.asarray(origin, dtype=float).reshape(3)
        self.resolution = float(resolution)
        self._stamp = float(stamp)
        self._has_obstacle = bool(occ.any())
        self._nearest: NDArray[np.integer] | None
        if self._has_obstacle and nearest is not None:
            if nearest.shape != (*occ.shape, 3):
                raise MapError(f"nearest indices of shape {nearest.shape} for a grid of shape {occ.shape}")
            self._nearest = nearest
            self._nearest_flat = np.ascontiguousarray(self._nearest.reshape(-1, 3))
        elif self._has_obstacle:
            _, idx = distance_transform_edt(~occ, return_distances=True, return_indices=True)
            # nearest occupied voxel centre for every voxel, as int16 to keep memory low
            self._nearest = np.moveaxis(idx, 0, -1).astype(np.int16 if max(occ.shape) < 32767 else np.int32)
            self._nearest_flat = np.ascontiguousarray(self._nearest.reshape(-1, 3))
        else:
            self._nearest = None
        self._centre0 = self.origin + 0.5 * self.resolution
        self._kernel = query_kernel() if compiled is not False else None
        if compiled and self._kernel is None:
            raise MapError("GridDistanceField(compiled=True) needs numba, which is not installed")
        if self._nearest is None:
            self._kernel = None  # nothing to look up: the answer is inf everywhere
        if self._kernel is not None:
            self._shape = np.array(occ.shape, dtype=np.int64)
            self._inv_res = 1.0 / self.resolution
            self._origin_c = np.ascontiguousarray(self.origin)
            self._table = kernel_table(self._nearest_flat)

    def __getstate__(self) -> dict[str, object]:
        # the compiled kernel is not sent (a process that receives the field loads its own)
        state = dict(self.__dict__)
        state["_kernel"] = self._kernel is not None
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._kernel = query_kernel() if state["_kernel"] else None

    @property
    def compiled(self) -> bool:
        """Queries are answered by the compiled kernel (False: by numpy)."""
        return self._kernel is not None

    @property
    def stamp(self) -> float:
        return self._stamp

    @stamp.setter
    def stamp(self, value: float) -> None:
        self._stamp = float(value)

    @property
    def version(self) -> int:
        """Constant: the grids are fixed at construction (the stamp does not change the answers),
        so the controller may reuse an answer between steps (:attr:`mpc_teleop.field.DistanceField.version`)."""
        return 0

    @property
    def nearest(self) -> NDArray[np.integer] | None:
        """(nx, ny, nz, 3) indices of each voxel's nearest occupied voxel (None: no obstacle)."""
        return self._nearest

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.occupied.shape

    def voxel_of(self, points: FloatArray) -> NDArray[np.intp]:
        """Voxel indices containing ``points`` (clamped to the grid)."""
        ijk = np.floor((np.atleast_2d(points) - self.origin) / self.resolution).astype(np.intp)
        return np.clip(ijk, 0, np.array(self.shape) - 1)

    def centre_of(self, ijk: NDArray[np.intp]) -> FloatArray:
        return self.origin + (np.asarray(ijk, dtype=float) + 0.5) * self.resolution

    def query(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        pts = np.asarray(points, dtype=float)
        if pts.ndim == 1:
            pts = pts[None, :]
        if self._nearest is None:
            return np.full(len(pts), np.inf), np.full((len(pts), 3), np.nan)
        if self._kernel is not None and pts.ndim == 2 and pts.shape[1] == 3:
            if not pts.flags.writeable:
                pts = pts.copy()  # the kernel's signatures take writeable arrays
            return self._kernel(
                pts,
                self._origin_c,
                self._inv_res,
                self.resolution,
                self._shape,
                self._table,
                self._centre0,
            )
        if len(pts) == 0:
            return np.zeros(0), np.zeros((0, 3))
        # voxel of each point (clamped), then its nearest occupied voxel's centre: few numpy calls,
        # the controller queries ~120 points per step
        ijk = ((pts - self.origin) * (1.0 / self.resolution)).astype(np.intp)  # floor once clamped at 0
        flat = np.ravel_multi_index(ijk.T, self.occupied.shape, mode="clip")
        centre = self._nearest_flat.take(flat, axis=0) * self.resolution + self._centre0
        off = centre - pts
        d = off * off
        d = np.sqrt(np.add.reduce(d, axis=1))
        half = 0.5 * self.resolution
        dist = d - half
        if float(dist.min()) > 0.0 and half >= 1e-12:
            # the common case: no point in an obstacle's voxel and none NaN, so d > half >= 1e-12
            # and both clamps below would change nothing
            off *= (dist / d)[:, None]
            off += pts
            return dist, off
        inside = ~(dist > 0.0)  # in the obstacle's voxel (or a non-finite point)
        np.maximum(dist, 0.0, out=dist)
        surface = pts + off * (dist / np.maximum(d, 1e-12))[:, None]
        if inside.any():
            surface[inside] = centre[inside]
            if not math.isfinite(float(pts.sum())):  # a non-finite point is treated as touching an obstacle
                dist[~np.isfinite(pts).all(axis=1)] = 0.0
        return dist, surface
