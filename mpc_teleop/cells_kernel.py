"""The obstacle memory's grid cells of a batch of points, compiled (numba): one loop.

:meth:`mpc_teleop.supervisor.ObstacleMemory.observe` files each obstacle point the path scan found
inside the avoidance ellipsoid (some seventy a step near a wall) under its grid cell,
``floor(point / cell)``, and looks up the distinct cells. In numpy and Python that is three array
calls and a tuple per point; here one loop gives the distinct cells (the same integers: an IEEE
division and ``floor``, no fused multiply-adds), and a tuple is made per distinct cell only. The
Python path stays the fallback where numba is missing, and for coordinates whose cell is beyond
what an int64 holds (the two are compared in the tests). The kernel has explicit signatures: it
is compiled (or loaded from numba's on-disk cache) when the first memory is built, never in a step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .compiled import compiled_once

#: a cell index at or beyond this magnitude is left to numpy (its cast is then not an integer's)
CELL_LIMIT = 2.0**62


def _build(nb: Any) -> tuple[Callable[..., Any], list[Any]]:
    def cells(points: Any, cell: float, limit: float) -> Any:
        """(the distinct rows of ``floor(points / cell)`` as int64, (K, 3), in order of first
        appearance; True), or (no rows, False) when some cell index reaches ``limit`` in magnitude."""
        m = points.shape[0]
        out = np.empty((m, 3), dtype=np.int64)
        k = 0
        for p in range(m):
            a = np.floor(points[p, 0] / cell)
            b = np.floor(points[p, 1] / cell)
            c = np.floor(points[p, 2] / cell)
            if not (abs(a) < limit and abs(b) < limit and abs(c) < limit):
                return out[:0], False
            i, j, h = int(a), int(b), int(c)
            seen = False
            for q in range(k):
                if out[q, 0] == i and out[q, 1] == j and out[q, 2] == h:
                    seen = True
                    break
            if not seen:
                out[k, 0] = i
                out[k, 1] = j
                out[k, 2] = h
                k += 1
        return out[:k], True

    matrix = nb.types.Array(nb.float64, 2, "C")
    readonly = nb.types.Array(nb.float64, 2, "C", readonly=True)
    result = nb.types.Tuple((nb.types.Array(nb.int64, 2, "A"), nb.types.boolean))
    return cells, [result(points, nb.float64, nb.float64) for points in (matrix, readonly)]


cells_kernel = compiled_once(_build, "obstacle memory cells")
"""The compiled kernel (compiled, or loaded from numba's cache, on the first call), or None without
numba."""
