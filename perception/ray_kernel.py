"""The occupancy map's free-space carving, compiled (numba): one pass over the rays' samples.

:meth:`perception.occupancy.OccupancyMap.insert_point_cloud` samples each ray every ``ray_step``
voxel and keeps the distinct voxels crossed before the end voxel. In numpy that takes some twenty
passes over every sample (coordinates, clipping, keys, masks, de-duplication through a scratch
array); here each sample costs one loop iteration and the de-duplication is a stamp per voxel. The
samples, their float32 arithmetic and so the voxels are those of the numpy path, which stays the
fallback where numba is missing (the two are compared in the tests).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from mpc_teleop.compiled import registered

_KERNEL: list[Callable[..., int] | None] = []


@registered("ray carving")
def carve_kernel() -> Callable[..., int] | None:
    """The compiled kernel (compiled, or loaded from numba's cache, on the first call), or None
    without numba."""
    if not _KERNEL:
        _KERNEL.append(_compile())
    return _KERNEL[0]


def _compile() -> Callable[..., int] | None:
    try:
        import numba as nb
    except ImportError:
        return None

    def carve(
        o32: Any,
        u32: Any,
        start: Any,
        stop: Any,
        end_flat: Any,
        top: Any,
        strides: Any,
        step: float,
        mark: Any,
        stamp: int,
        out: Any,
    ) -> int:
        """Write into ``out`` the distinct flat keys of the samples t = k step (float32), start <= t
        <= stop - step, of the rays o32 + t u32 (voxel units), other than each ray's end voxel and
        not yet stamped ``stamp`` in ``mark`` (stamping them); returns how many."""
        step32 = np.float32(step)
        count = 0
        for i in range(u32.shape[0]):
            lo = start[i]
            hi = stop[i] - step
            k = max(int(math.floor(lo / step)) - 1, 0)
            end = end_flat[i]
            last = -1
            while True:
                t = np.float32(k) * step32
                k += 1
                if t < lo:
                    continue
                if t > hi:
                    break
                flat = 0
                for a in range(3):
                    c = o32[a] + u32[i, a] * t
                    if not c >= 0.0:  # also a nan: never an index outside the grid
                        c = np.float32(0.0)
                    elif c > top[a]:
                        c = top[a]
                    flat += int(c) * strides[a]
                if flat == end or flat == last:
                    continue
                last = flat
                if mark[flat] != stamp:
                    mark[flat] = stamp
                    out[count] = flat
                    count += 1
        return count

    try:
        jitted = nb.njit(cache=True, fastmath=False, error_model="numpy", nogil=True)(carve)
    except RuntimeError:  # "no locator available": nowhere to write numba's cache
        jitted = nb.njit(cache=False, fastmath=False, error_model="numpy", nogil=True)(carve)
    # compile now (or load the cache) on a single one-voxel ray, not in the first insertion
    one = np.zeros(1, dtype=np.float64)
    jitted(
        np.zeros(3, np.float32),
        np.ones((1, 3), np.float32),
        one,
        one + 1.5,
        np.full(1, -1, np.int64),
        np.ones(3, np.float32),
        np.array([1, 1, 1], np.int64),
        1.0,
        np.zeros(8, np.int32),
        1,
        np.zeros(4, np.int64),
    )
    return jitted
