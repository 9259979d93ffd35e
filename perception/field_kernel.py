"""The grid distance field's query, compiled (numba): one loop over the points.

:meth:`perception.distance_field.GridDistanceField.query` in numpy takes some fifteen array calls
(voxel indices, flat keys, the gather, offsets, norms, the surface points), each of about a
microsecond on the controller's ~120 points, most of it call overhead. Here each point costs one
loop iteration. The arithmetic is that of the numpy path operation for operation (no fused
multiply-adds: ``fastmath=False``; the squared norm summed in numpy's order, x then y then z), and
the edge cases are treated the same way (a coordinate below the grid, NaN or too large for an
integer index goes to voxel 0 as numpy's cast and clip send it; a point in an obstacle's voxel gets
distance 0 and that voxel's centre; a non-finite point, when some point is inside, distance 0), so
the two paths give the same bits; numpy stays the fallback where numba is missing (the two are
compared in the tests).

The kernel has explicit signatures: it is compiled (or loaded from numba's on-disk cache,
``cache=True``, where a cache directory is writable) when the first field is built, never in a
query.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mpc_teleop.compiled import compiled_once

# an index this large or larger is out of int64's range: numpy's cast gives the minimum integer,
# which the clip sends to voxel 0
_INT_RANGE = 9.223372036854775808e18


def _build(nb: Any) -> tuple[Callable[..., Any], list[Any]]:
    """The kernel and its signatures, from the ``numba`` module."""

    def query(
        pts: Any, origin: Any, inv_res: float, res: float, shape: Any, nearest: Any, centre0: Any
    ) -> Any:
        """(distance (N,), surface point (N, 3)) of (N, 3) ``pts`` on the grid of ``shape`` whose
        voxels' nearest occupied voxels are the flat (nx ny nz, 3) ``nearest``."""
        n = pts.shape[0]
        dist = np.empty(n)
        surface = np.empty((n, 3))
        d_all = np.empty(n)
        voxel = np.empty(n, dtype=np.int64)
        half = 0.5 * res
        common = half >= 1e-12
        for p in range(n):
            flat = 0
            for a in range(3):
                c = (pts[p, a] - origin[a]) * inv_res
                if not (c >= 0.0 and c < _INT_RANGE):  # also NaN and inf
                    i = 0
                else:
                    i = int(c)
                    top = shape[a] - 1
                    if i > top:
                        i = top
                flat = flat * shape[a] + i if a else i
            voxel[p] = flat
            d2 = 0.0
            for a in range(3):
                centre = nearest[flat, a] * res + centre0[a]
                off = centre - pts[p, a]
                surface[p, a] = off
                d2 = d2 + off * off if a else off * off
            d = math.sqrt(d2)
            d_all[p] = d
            dist[p] = d - half
            if not dist[p] > 0.0:
                common = False
        if common or n == 0:
            # no point in an obstacle's voxel and none NaN: the surface point is pts + off d_obs / d
            for p in range(n):
                q = dist[p] / d_all[p]
                for a in range(3):
                    surface[p, a] = surface[p, a] * q + pts[p, a]
            return dist, surface
        any_inside = False
        for p in range(n):
            if not dist[p] > 0.0:
                any_inside = True
                break
        for p in range(n):
            inside = not dist[p] > 0.0
            e = dist[p]
            if e < 0.0:  # numpy's maximum: NaN stays NaN
                e = 0.0
            dist[p] = e
            dm = d_all[p]
            if not dm >= 1e-12:  # np.maximum(d, 1e-12), NaN kept
                dm = dm if dm != dm else 1e-12
            q = e / dm
            if inside:
                flat = voxel[p]  # that obstacle voxel's centre
                for a in range(3):
                    surface[p, a] = nearest[flat, a] * res + centre0[a]
            else:
                for a in range(3):
                    surface[p, a] = pts[p, a] + surface[p, a] * q
            if any_inside and not (
                math.isfinite(pts[p, 0]) and math.isfinite(pts[p, 1]) and math.isfinite(pts[p, 2])
            ):
                dist[p] = 0.0
        return dist, surface

    # explicit signatures: compiled (or loaded from the cache) here, once, and never again in a
    # query; a C-contiguous batch passes as one of any layout
    points = nb.types.Array(nb.float64, 2, "A")
    vector = nb.types.Array(nb.float64, 1, "C")
    answer = nb.types.Tuple((nb.types.Array(nb.float64, 1, "C"), nb.types.Array(nb.float64, 2, "C")))
    signatures = [
        answer(points, vector, nb.float64, nb.float64, nb.types.Array(nb.int64, 1, "C"), table, vector)
        for table in (nb.types.Array(nb.int16, 2, "C"), nb.types.Array(nb.int32, 2, "C"))
    ]
    return query, signatures


def kernel_table(nearest: NDArray[np.integer]) -> NDArray[np.integer]:
    """The (M, 3) nearest-voxel table as the kernel takes it: C-contiguous int16 or int32."""
    if nearest.dtype not in (np.int16, np.int32):
        nearest = nearest.astype(np.int32)
    return np.ascontiguousarray(nearest)


query_kernel = compiled_once(_build, "distance-field query")
"""The compiled kernel (compiled, or loaded from numba's cache, on the first call), or None without
numba."""
