"""The map distance field's sub-voxel refinement, compiled (numba): one loop over the points and the
27 voxels of each one's block; and the gather of a window's surface estimates at each refresh.

:meth:`perception.mapping.MapDistanceField._refine` in numpy works on (points x 27) arrays, some
thirty array calls of a few microseconds each on the controller's ~120 points. Here each candidate
voxel costs one loop iteration. The arithmetic is that of the numpy path operation for operation
(no fused multiply-adds: ``fastmath=False``; each squared norm summed x then y then z, as numpy
reduces a row of three; the minimum and maximum taken as numpy's ``minimum`` and ``maximum`` take
them), so the two paths give the same bits; numpy stays the fallback where numba is missing (the
two are compared in the tests).

The kernel has explicit signatures: it is compiled (or loaded from numba's on-disk cache) when the
first field with surface estimates is built, never in a query.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from mpc_teleop.compiled import compiled_once


def _build(nb: Any) -> tuple[Callable[..., Any], list[Any]]:
    """The kernel and its signatures, from the ``numba`` module."""

    def refine(
        p: Any,
        face: Any,
        reach: Any,
        origin: Any,
        inv_res: float,
        res: float,
        shape: Any,
        strides: Any,
        slots: Any,
        surface: Any,
        spread: Any,
    ) -> Any:
        """``face`` (N,) refined with the surface estimates ``surface`` (M, 3) of the voxels whose
        slots (flat window index -> row of ``surface``, -1: none) are ``slots``, moved towards
        the point by ``spread`` (M, 3); ``p`` and ``reach`` (N, 3) as in the numpy path."""
        n = p.shape[0]
        out = face.copy()
        half = 0.5 * res
        for i in range(n):
            f = face[i]
            if not (f > 0.0 and f < math.inf):  # also NaN
                continue
            if not (math.isfinite(reach[i, 0]) and math.isfinite(reach[i, 1]) and math.isfinite(reach[i, 2])):
                continue
            k0 = int(math.floor((p[i, 0] + reach[i, 0] - origin[0]) * inv_res))
            k1 = int(math.floor((p[i, 1] + reach[i, 1] - origin[1]) * inv_res))
            k2 = int(math.floor((p[i, 2] + reach[i, 2] - origin[2]) * inv_res))
            g = math.inf
            nearest_face = math.inf
            for a in range(-1, 2):
                c0 = k0 + a
                if c0 < 0 or c0 >= shape[0]:
                    continue
                for b in range(-1, 2):
                    c1 = k1 + b
                    if c1 < 0 or c1 >= shape[1]:
                        continue
                    for c in range(-1, 2):
                        c2 = k2 + c
                        if c2 < 0 or c2 >= shape[2]:
                            continue
                        slot = slots[c0 * strides[0] + c1 * strides[1] + c2 * strides[2]]
                        if slot < 0:
                            continue
                        x = p[i, 0] - (origin[0] + (c0 + 0.5) * res)
                        y = p[i, 1] - (origin[1] + (c1 + 0.5) * res)
                        z = p[i, 2] - (origin[2] + (c2 + 0.5) * res)
                        to_centre = math.sqrt(x * x + y * y + z * z)
                        to_face = to_centre - half
                        x = p[i, 0] - surface[slot, 0]
                        y = p[i, 1] - surface[slot, 1]
                        z = p[i, 2] - surface[slot, 2]
                        to_surface = math.sqrt(x * x + y * y + z * z)
                        sx = x * spread[slot, 0]
                        sy = y * spread[slot, 1]
                        sz = z * spread[slot, 2]
                        along = math.sqrt(sx * sx + sy * sy + sz * sz)
                        to_surface = to_surface - along / (to_surface if to_surface >= 1e-12 else 1e-12)
                        if to_surface != to_surface:  # no estimate: the near face
                            gv = to_face
                        else:
                            far = to_centre + half
                            gv = to_surface if to_surface <= far else far
                        if gv < g:
                            g = gv
                        if to_face < nearest_face:
                            nearest_face = to_face
            if g < math.inf:
                shift = g - nearest_face
                e = f + (shift if shift <= res else res)
                out[i] = e if e >= 0.0 else 0.0
        return out

    points = nb.types.Array(nb.float64, 2, "C")
    vector = nb.types.Array(nb.float64, 1, "C")
    ints = nb.types.Array(nb.int64, 1, "C")
    signatures = [
        vector(
            points,
            vector,
            points,
            vector,
            nb.float64,
            nb.float64,
            ints,
            ints,
            nb.types.Array(nb.int32, 1, "C"),
            points,
            points,
        )
    ]
    return refine, signatures


refine_kernel = compiled_once(_build, "map surface refinement")
"""The compiled kernel (compiled, or loaded from numba's cache, on the first call), or None without
numba."""


def _build_gather(nb: Any) -> tuple[Callable[..., Any], list[Any]]:
    """The gather of a window's surface estimates, and its signatures."""

    def gather(mask: Any, start: Any, strides: Any, surface: Any, origin: Any, res: float, n: int) -> Any:
        """(flat window indices (n,), points (n, 3), scatter (n, 3)) of the ``n`` voxels where
        the window's ``mask`` is True, as :meth:`perception.occupancy.OccupancyMap.surface_in`."""
        local = np.empty(n, dtype=np.int64)
        points = np.empty((n, 3))
        std = np.empty((n, 3))
        nx, ny, nz = mask.shape
        row = 0
        for i in range(nx):
            for j in range(ny):
                base = (i + start[0]) * strides[0] + (j + start[1]) * strides[1] + start[2]
                for k in range(nz):
                    if not mask[i, j, k]:
                        continue
                    local[row] = (i * ny + j) * nz + k
                    s = surface[base + k]
                    w = np.float64(s[3])
                    inv = 1.0 / w if w != 0.0 else math.inf
                    for a in range(3):
                        c = i if a == 0 else (j if a == 1 else k)
                        if w > 0.0:
                            mean = np.float64(s[a]) * inv
                            var = np.float64(s[4 + a]) * inv - mean * mean
                            std[row, a] = math.sqrt(var if var > 0.0 else 0.0) * res
                            off = mean if mean >= -0.5 else -0.5
                            off = off if off <= 0.5 else 0.5
                            points[row, a] = (c + 0.5 + off) * res + origin[a]
                        else:
                            std[row, a] = math.nan
                            points[row, a] = math.nan
                    row += 1
        return local, points, std

    ints = nb.types.Array(nb.int64, 1, "C")
    vector = nb.types.Array(nb.float64, 1, "C")
    answer = nb.types.Tuple((ints, nb.types.Array(nb.float64, 2, "C"), nb.types.Array(nb.float64, 2, "C")))
    signatures = [
        answer(
            nb.types.Array(nb.bool_, 3, "C"),
            ints,
            ints,
            nb.types.Array(nb.float32, 2, "C"),
            vector,
            nb.float64,
            nb.int64,
        )
    ]
    return gather, signatures


gather_kernel = compiled_once(_build_gather, "map surface gather")
"""The compiled gather of a window's surface estimates, or None without numba."""


def _build_add(nb: Any) -> tuple[Callable[..., Any], list[Any]]:
    """The accumulation of a cloud's end points into their voxels' surface sums, and its signatures."""

    def add(
        pts: Any, flat: Any, first: Any, mark: Any, origin: Any, inv_res: float, o: Any, surface: Any
    ) -> None:
        """:meth:`perception.occupancy.OccupancyMap._add_surface`: the same sums, in the same
        order (each voxel's points in the cloud's order, in float64, then added in float32)."""
        n = pts.shape[0]
        acc = np.zeros((n, 7))
        for i in range(n):
            owner = mark[flat[i]]
            d0 = pts[i, 0] - o[0]
            d1 = pts[i, 1] - o[1]
            d2 = pts[i, 2] - o[2]
            r2 = d0 * d0 + d1 * d1 + d2 * d2
            if not r2 >= 1e-4:  # np.maximum(r2, 1e-4), NaN kept
                r2 = r2 if r2 != r2 else 1e-4
            w = 1.0 / (r2 * r2)
            for a in range(3):
                v = (pts[i, a] - origin[a]) * inv_res
                off = v - math.floor(v) - 0.5
                wo = w * off
                acc[owner, a] += wo
                acc[owner, 4 + a] += wo * off
            acc[owner, 3] += w
        for r in range(first.shape[0]):
            f = first[r]
            g = flat[f]
            for c in range(7):
                surface[g, c] += np.float32(acc[f, c])

    points = nb.types.Array(nb.float64, 2, "C")
    vector = nb.types.Array(nb.float64, 1, "C")
    ints = nb.types.Array(nb.int64, 1, "C")
    signatures = [
        nb.types.void(
            points,
            ints,
            ints,
            nb.types.Array(nb.int32, 1, "C"),
            vector,
            nb.float64,
            vector,
            nb.types.Array(nb.float32, 2, "C"),
        )
    ]
    return add, signatures


add_kernel = compiled_once(_build_add, "map surface insertion")
"""The compiled accumulation of surface sums, or None without numba."""
