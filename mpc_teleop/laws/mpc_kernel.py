"""The MPC law's per-step vector work, compiled (numba): the boundary refinement's path points and
the QP's bounds, each in one loop.

In numpy the refinement between the scan's last free point and its first hit (path points at
fractional indices, their offsets from the obstacle point, squared) takes some fifteen array calls
on ~11 points, and the per-cycle bounds (the first-input box, the speed rows shifted by v_0, the
boundary rows b - v_0 t) and the tracking term's v_0 - r another seven, most of each call being
overhead. Here each is one loop with the numpy path's operations in the same order (no fused
multiply-adds: ``fastmath=False``), so the values are the same bits. The products with a matrix
(the tracking gain, the ellipsoid weights) stay numpy's, whose BLAS kernels use fused
multiply-adds that a plain loop would not reproduce. The numpy path stays the fallback where
numba is missing (the two are compared in the tests). The kernels have explicit signatures: they
are compiled (or loaded from numba's on-disk cache) when the first law is built, never in a step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ..compiled import compiled_once


def _build_refine(nb: Any) -> tuple[Callable[..., Any], list[Any]]:
    def refine(
        grid: Any,
        start: float,
        end: float,
        top: float,
        last: int,
        position: Any,
        steps: Any,
        obstacle: Any,
        index: Any,
        squared: Any,
    ) -> None:
        """Into ``index`` the fractional indices ``start + grid (end - start)``, into ``squared``
        the squared offsets (obstacle - xi(index))^2 of the path points there, (len(grid), 3); the
        indices clamped to [0, top] (``np.clip``) unless they all lie within it already. ``start``
        and ``end`` are finite."""
        m = grid.shape[0]
        span = end - start
        for j in range(m):
            index[j] = grid[j] * span
            index[j] += start
        first, final = index[0], index[m - 1]
        within = 0.0 <= min(first, final) and max(first, final) <= top
        for j in range(m):
            i = index[j]
            if not within:
                i = i if i > 0.0 else 0.0  # np.clip: the maximum first, then the minimum
                i = i if i < top else top
            k = int(i)
            if k > last:
                k = last
            w = i - k
            for c in range(3):
                off = obstacle[c] - (position[k, c] + w * steps[k, c])
                squared[j, c] = off * off

    vector = nb.types.Array(nb.float64, 1, "C")
    matrix = nb.types.Array(nb.float64, 2, "C")
    readonly = nb.types.Array(nb.float64, 1, "C", readonly=True)
    signatures = [
        nb.types.void(
            vector, nb.float64, nb.float64, nb.float64, nb.int64, matrix, matrix, obstacle, vector, matrix
        )
        for obstacle in (vector, readonly)
    ]
    return refine, signatures


def _build_margin(nb: Any) -> tuple[Callable[..., Any], list[Any]]:
    def margin(upper: Any, start: int, planned: Any) -> float:
        """``(upper[start:start + len(planned)] - planned).min()``: NaN when any difference is NaN
        (as numpy's minimum)."""
        low = upper[start] - planned[0]
        for j in range(1, planned.shape[0]):
            if low != low:
                return low
            d = upper[start + j] - planned[j]
            if d < low or d != d:
                low = d
        return low

    vector = nb.types.Array(nb.float64, 1, "C")
    return margin, [nb.float64(vector, nb.int64, vector)]


def _build_bounds(nb: Any) -> tuple[Callable[..., Any], list[Any]]:
    def bounds(
        reference: Any,
        make_reference: bool,
        decay: Any,
        scale: float,
        shift: float,
        speed: float,
        max_speed: float,
        box_lower: float,
        box_upper: float,
        offset: Any,
        boundary: float,
        finite: bool,
        lower: Any,
        upper: Any,
        speed_rows: int,
        boundary_rows: int,
        infinity: float,
        diff: Any,
    ) -> None:
        """With ``make_reference``, r = ``decay`` * ``scale`` + ``shift`` into ``reference`` first
        (a product, then a sum); then ``diff`` = v_0 - r; the first-input box into row 0; -v_max - v_0 and v_max - v_0 into the
        N speed rows from ``speed_rows``; b - v_0 t (``offset`` * -v_0, plus b) into the boundary rows
        from ``boundary_rows``, or ``infinity`` when ``finite`` is False."""
        n = reference.shape[0]
        if make_reference:
            for j in range(n):
                r = decay[j] * scale
                r += shift
                reference[j] = r
        for j in range(n):
            diff[j] = speed - reference[j]
        lower[0] = box_lower
        upper[0] = box_upper
        low, high = -max_speed - speed, max_speed - speed
        for j in range(n):
            lower[speed_rows + j] = low
            upper[speed_rows + j] = high
        back = -speed
        for j in range(offset.shape[0]):
            if finite:
                value = offset[j] * back
                value += boundary
                upper[boundary_rows + j] = value
            else:
                upper[boundary_rows + j] = infinity

    vector = nb.types.Array(nb.float64, 1, "C")
    f8, i8 = nb.float64, nb.int64
    flag = nb.types.boolean
    signature = nb.types.void(
        vector, flag, vector, f8, f8, f8, f8, f8, f8, vector, f8, flag, vector, vector, i8, i8, f8, vector
    )
    return bounds, [signature]


refine_kernel = compiled_once(_build_refine, "MPC boundary refinement")
"""The refinement kernel (compiled, or loaded from numba's cache, on the first call), or None
without numba."""

margin_kernel = compiled_once(_build_margin, "MPC margin")
"""The boundary margin's minimum (compiled, or loaded from numba's cache, on the first call), or
None without numba."""

bounds_kernel = compiled_once(_build_bounds, "MPC bounds")
"""The bounds kernel (compiled, or loaded from numba's cache, on the first call), or None without
numba."""
