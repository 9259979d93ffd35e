"""The path scan's points ahead, compiled (numba): one loop over the scanned points.

:meth:`mpc_teleop.obstacles.PathScanner.points_ahead` computes the points at the progress index's
arc length plus multiples of the scan spacing and interpolates positions and indices over arc
length from one table of ``np.interp``'s own terms (slope, value and arc length per path sample).
In numpy that is some fifteen array calls of about a microsecond each on ~120 points; here it is
one loop with the same operations in the same order (no fused multiply-adds:
``fastmath=False``), so the points are the same bits. The numpy path stays the fallback where
numba is missing (the two are compared in the tests). The kernel has explicit signatures: it is
compiled (or loaded from numba's on-disk cache, ``cache=True``) when the first scanner is built,
never in a control step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from .compiled import compiled_once


def _build(nb: Any) -> tuple[Callable[..., Any], list[Any]]:
    """The kernel and its signatures, from the ``numba`` module."""

    def ahead(
        index: float,
        direction: int,
        steps: Any,
        extra: int,
        n: int,
        arc: Any,
        length: float,
        xp: Any,
        table: Any,
        values: Any,
        top: int,
    ) -> Any:
        """(arc lengths (m,), rows (m + extra, 4) of x, y, z, index) of the points ahead of a
        finite ``index``; the spare rows are left unset."""
        i = min(max(index, 0.0), float(n))
        k = min(int(i), n - 1)
        a0 = arc[k]
        s0 = a0 + (i - k) * (arc[k + 1] - a0)
        forward = direction > 0
        end = length if forward else 0.0
        room = end - s0 if forward else s0
        total = steps.shape[0]
        count = 0  # steps < room (searchsorted, side left)
        lo, hi = 0, total
        while lo < hi:
            mid = (lo + hi) // 2
            if steps[mid] < room:
                lo = mid + 1
            else:
                hi = mid
        count = lo
        m = min(count + 1, total)
        s = np.empty(m)
        for p in range(m):
            s[p] = steps[p] + s0 if forward else s0 - steps[p]
        if count < total:
            s[count] = end
        out = np.empty((m + extra, 4))
        nxp = xp.shape[0]
        for p in range(m):
            # the last sample j with xp[j] <= s (searchsorted, side right, less one)
            lo, hi = 0, nxp
            sp = s[p]
            while lo < hi:
                mid = (lo + hi) // 2
                if sp < xp[mid]:
                    hi = mid
                else:
                    lo = mid + 1
            j = lo - 1
            if j > top:  # past the last segment: the last sample's value exactly
                for c in range(4):
                    out[p, c] = values[values.shape[0] - 1, c]
                continue
            if j < 0:
                j += table.shape[0]  # numpy's take wraps a negative index
            gap = table[j, 8] - sp
            for c in range(4):
                out[p, c] = table[j, 4 + c] - table[j, c] * gap
        if count < total and not forward:  # the start itself: its sample exactly
            for c in range(4):
                out[count, c] = values[0, c]
        out[0, 3] = index
        return s, out

    vector = nb.types.Array(nb.float64, 1, "C")
    matrix = nb.types.Array(nb.float64, 2, "C")
    signature = nb.types.Tuple((vector, matrix))(
        nb.float64, nb.int64, vector, nb.int64, nb.int64, vector, nb.float64, vector, matrix, matrix, nb.int64
    )
    return ahead, [signature]


ahead_kernel = compiled_once(_build, "path scan ahead")
"""The compiled kernel (compiled, or loaded from numba's cache, on the first call), or None without
numba."""


def _build_inside(nb: Any) -> tuple[Callable[..., Any], list[Any]]:
    """The test of the scanned points against eq. (14), from their ellipsoid norms."""

    def inside(norm_sq: Any, rows: Any) -> Any:
        """(how many points lie inside the ellipsoid, the first of them that is also approached or
        -1) for the squared ellipsoid norms ``norm_sq`` in scan order; a NaN norm becomes inf in
        place (never inside), the indices of the points inside go to ``rows``. The approach test is
        :func:`mpc_teleop.obstacles.collision_ahead`'s."""
        m = norm_sq.shape[0]
        count = 0
        for j in range(m):
            if norm_sq[j] != norm_sq[j]:
                norm_sq[j] = np.inf
            if norm_sq[j] <= 1.0:
                rows[count] = j
                count += 1
        first = -1
        for c in range(count):
            j = rows[c]
            if j == 0:
                approaching = not (norm_sq[1] > norm_sq[0] + 1e-12) if m > 1 else True
            else:
                approaching = norm_sq[j] <= norm_sq[j - 1] + 1e-12
            if approaching:
                first = j
                break
        return count, first

    vector = nb.types.Array(nb.float64, 1, "C")
    index = nb.types.Array(nb.intp, 1, "C")
    return inside, [nb.types.UniTuple(nb.int64, 2)(vector, index)]


inside_kernel = compiled_once(_build_inside, "path scan inside")
"""The compiled test of the scanned points (compiled, or loaded from numba's cache, on the first
call), or None without numba."""


def _build_norms(nb: Any) -> tuple[Callable[..., Any], list[Any]]:
    """Eq. (14)'s squared ellipsoid norms of the scanned points' offsets, in one loop."""

    def norms(nearest: Any, points: Any, weights: Any, out: Any) -> None:
        """Into ``out[:m]`` (m = len(points)) the squared ellipsoid norms (nearest - point)^2 .
        ``weights`` of the rows, x, y and z summed in that order (numpy's ``h @ weights`` sums them
        with BLAS's fused multiply-adds: the same to rounding)."""
        w0, w1, w2 = weights[0], weights[1], weights[2]
        for j in range(points.shape[0]):
            dx = nearest[j, 0] - points[j, 0]
            dy = nearest[j, 1] - points[j, 1]
            dz = nearest[j, 2] - points[j, 2]
            out[j] = dx * dx * w0 + dy * dy * w1 + dz * dz * w2

    rows = nb.types.Array(nb.float64, 2, "A")
    vector = nb.types.Array(nb.float64, 1, "C")
    return norms, [nb.types.void(rows, rows, vector, vector)]


norms_kernel = compiled_once(_build_norms, "path scan norms")
"""The compiled norms of the scanned points (compiled, or loaded from numba's cache, on the first
call), or None without numba."""


def _build_answer(nb: Any) -> tuple[Callable[..., Any], list[Any]]:
    """The check of a distance field's answer to a query, in one loop."""

    def answer(dist: Any, nearest: Any) -> int:
        """0 for a good answer; 1 when a distance is NaN or negative; 2 when a point at a finite
        distance has a nearest obstacle point that is not finite."""
        n = dist.shape[0]
        for j in range(n):
            if not dist[j] >= 0.0:
                return 1
        for j in range(n):
            if math.isfinite(dist[j]) and not (
                math.isfinite(nearest[j, 0]) and math.isfinite(nearest[j, 1]) and math.isfinite(nearest[j, 2])
            ):
                return 2
        return 0

    vector = nb.types.Array(nb.float64, 1, "A")
    rows = nb.types.Array(nb.float64, 2, "A")
    return answer, [nb.int64(vector, rows)]


answer_kernel = compiled_once(_build_answer, "field answer check")
"""The compiled check of a field's answer (compiled, or loaded from numba's cache, on the first
call), or None without numba."""
