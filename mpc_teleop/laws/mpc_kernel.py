"""The MPC law's per-step vector work, compiled (numba): the boundary refinement, the QP's vectors
and the check of the solver's answer, each in one loop.

In numpy the refinement between the scan's last free point and its first hit (path points at
fractional indices, their offsets from the obstacle point, eq. 14 on them, the first point inside
and the interpolation there) takes some twenty array calls on ~11 points; the per-cycle vectors
(the reference with its braking envelope, the tracking term G (v_0 - r), the first-input box, the
speed rows shifted by v_0, the boundary rows b - v_0 t) another dozen; the check of the answer
(finite, b - p_k with the slack given back) three more. Most of each call is overhead: here each
is one loop. The elementwise operations are the numpy path's in the same order, without fused
multiply-adds (``fastmath=False``). The sums of products are not numpy's: eq. 14's weights are
summed x, y, z in order, and the two products with an N x N matrix become sums along the horizon
(the tracking term G (v_0 - r), G = 2 S_v' diag(w), from the horizon's end; the plan's positions
S_p u and speeds S_v u by stepping the double integrator node by node), N operations instead of
N^2, where numpy's BLAS kernels use fused multiply-adds and blocks of their own: those agree to
rounding, not bit for bit. The numpy path stays the fallback where numba is missing (the two are compared in
the tests). The kernels have explicit signatures: they are compiled (or loaded from numba's
on-disk cache) when the first law is built, never in a step.
"""

from __future__ import annotations

import math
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
        weights: Any,
        inside: float,
        outside: float,
    ) -> float:
        """The fractional index where eq. (14) starts to hold between ``start`` (the last free
        index) and ``end`` (the first hit), both finite and within [0, top]: the path points at
        ``start + grid (end - start)`` (clamped to [0, top] as ``np.clip`` unless they all lie
        within it already), their ellipsoid norms (obstacle - xi)^2 . weights, and between the last
        point outside and the first inside the index where the norm's square root crosses 1,
        linearly; ``inside`` when the first point is inside already, ``outside`` when none is."""
        m = grid.shape[0]
        span = end - start
        first = grid[0] * span
        first += start
        final = grid[m - 1] * span
        final += start
        within = 0.0 <= min(first, final) and max(first, final) <= top
        w0, w1, w2 = weights[0], weights[1], weights[2]
        previous_norm = 0.0
        previous_index = 0.0
        for j in range(m):
            index = grid[j] * span
            index += start
            i = index
            if not within:
                i = i if i > 0.0 else 0.0  # np.clip: the maximum first, then the minimum
                i = i if i < top else top
            k = int(i)
            if k > last:
                k = last
            w = i - k
            dx = obstacle[0] - (position[k, 0] + w * steps[k, 0])
            dy = obstacle[1] - (position[k, 1] + w * steps[k, 1])
            dz = obstacle[2] - (position[k, 2] + w * steps[k, 2])
            norm = dx * dx * w0 + dy * dy * w1 + dz * dz * w2
            if norm <= 1.0:
                if j == 0:
                    return inside
                r0, r1 = math.sqrt(previous_norm), math.sqrt(norm)
                t = (r0 - 1.0) / (r0 - r1) if r0 > r1 else 1.0
                return previous_index + t * (index - previous_index)
            previous_norm, previous_index = norm, index
        return outside

    vector = nb.types.Array(nb.float64, 1, "C")
    matrix = nb.types.Array(nb.float64, 2, "C")
    readonly = nb.types.Array(nb.float64, 1, "C", readonly=True)
    f8 = nb.float64
    signatures = [
        f8(vector, f8, f8, f8, nb.int64, matrix, matrix, obstacle, vector, f8, f8)
        for obstacle in (vector, readonly)
    ]
    return refine, signatures


def _build_margin(nb: Any) -> tuple[Callable[..., Any], list[Any]]:
    def margin(x: Any, steps: Any, terminal: float, upper: Any, start: int, bounded: bool) -> float:
        """NaN when an entry of the solver's answer ``x`` = (u_0..u_{N-1}, e_p, e_v) is not finite
        (or it is not of length N + 2, N = len(steps)); otherwise, with ``bounded``, the least of
        ``upper[start + k]`` less the plan's p_k - e_p over the N position rows and the terminal's
        p_N + c v_N - e_p (``terminal`` = c) after them: how far the plan stays from the boundary.
        +inf without. p and v are the double integrator's from zero (:func:`~mpc_teleop.laws.qp.
        dynamics_maps`: the rows S_p u and S_v u), stepped node by node."""
        n = steps.shape[0]
        if x.shape[0] != n + 2 or start + n + 1 > upper.shape[0]:
            return math.nan  # not this QP's answer
        for j in range(n + 2):
            if not math.isfinite(x[j]):
                return math.nan
        if not bounded:
            return math.inf
        slack = x[n]
        low = math.inf
        p = 0.0
        v = 0.0
        for k in range(n):
            dt = steps[k]
            p += dt * v + 0.5 * dt * dt * x[k]
            v += dt * x[k]
            d = upper[start + k] - (p - slack)
            if d < low or d != d:
                low = d
        d = upper[start + n] - (p + terminal * v - slack)
        if d < low or d != d:
            low = d
        return low

    vector = nb.types.Array(nb.float64, 1, "C")
    return margin, [nb.float64(vector, vector, nb.float64, vector, nb.int64, nb.types.boolean)]


def _build_bounds(nb: Any) -> tuple[Callable[..., Any], list[Any]]:
    def bounds(
        reference: Any,
        make_reference: bool,
        decay: Any,
        scale: float,
        shift: float,
        envelope: bool,
        times: Any,
        envelope_gain: float,
        speed: float,
        max_speed: float,
        box_lower: float,
        box_upper: float,
        offset: Any,
        boundary: float,
        steps: Any,
        tracking: Any,
        jerk: float,
        previous_acceleration: float,
        period: float,
        q: Any,
        lower: Any,
        upper: Any,
        speed_rows: int,
        boundary_rows: int,
        infinity: float,
        diff: Any,
        raw: bool,
        direction: float,
        previous: float,
        has_last: bool,
        last: float,
        filtered: float,
        alpha: float,
        max_acceleration: float,
        max_jerk: float,
    ) -> tuple[float, float, float, float]:
        """The QP vectors of a cycle, in place; returns (v_0, a_prev, box lower, box upper).

        With ``raw``, ``speed``, ``previous_acceleration``, the box, ``scale`` and ``shift`` are
        first made from the step's inputs as the law makes them (Python's min and max, the same
        operations in the same order): v_0 = s v_prev within +-v_max; a_prev = s (v_prev -
        ``last``) / dt_0 (0 without ``has_last``); v_op = (v_f - alpha v_prev) / (1 - alpha)
        (v_f when alpha >= 1) within +-v_max; scale = s (v_f - v_op), shift = s v_op; the box
        a_prev +- j_max dt_0 within +-a_max; and the reference is made.

        Then: with ``make_reference``, r = ``decay`` * ``scale`` + ``shift`` into ``reference``
        (a product, then a sum); with ``envelope`` and a finite b, r capped at
        sqrt(``envelope_gain`` max(b - v_0 t, 0)) (NaN propagating, as numpy's minimum); then
        ``diff`` = v_0 - r and q_u = G diff with G = 2 S_v' diag(``tracking``) on the grid ``steps``
        (the tracking gain of :func:`~mpc_teleop.laws.qp.build_qp`, summed from the end), q_0 less
        ``jerk`` a_prev / dt_0; the first-input box into row 0; -v_max - v_0 and v_max - v_0 into
        the N speed rows from ``speed_rows``; b - v_0 t (``offset`` * -v_0, plus b) into the
        boundary rows from ``boundary_rows``, or ``infinity`` unless b is finite and under it."""
        if raw:
            v = direction * previous
            v = -max_speed if -max_speed > v else v  # Python's max(v, -v_max), then min(., v_max)
            speed = max_speed if max_speed < v else v
            previous_acceleration = direction * (previous - last) / period if has_last else 0.0
            if alpha < 1.0:
                v_op = (filtered - alpha * previous) / (1.0 - alpha)
            else:
                v_op = filtered
            v_op = -max_speed if -max_speed > v_op else v_op
            v_op = max_speed if max_speed < v_op else v_op
            scale = direction * (filtered - v_op)
            shift = direction * v_op
            reach = max_jerk * period
            lo = previous_acceleration - reach
            lo = -max_acceleration if -max_acceleration > lo else lo
            box_lower = max_acceleration if max_acceleration < lo else lo
            hi = previous_acceleration + reach
            hi = max_acceleration if max_acceleration < hi else hi
            box_upper = -max_acceleration if -max_acceleration > hi else hi
            make_reference = True
        finite = math.isfinite(boundary) and boundary < infinity
        n = reference.shape[0]
        if make_reference:
            for j in range(n):
                r = decay[j] * scale
                r += shift
                reference[j] = r
        if envelope and math.isfinite(boundary):
            for j in range(n):
                room = boundary - speed * times[j]
                if room < 0.0:
                    room = 0.0
                cap = math.sqrt(envelope_gain * room)
                r = reference[j]
                if cap < r or cap != cap:
                    reference[j] = cap
        for j in range(n):
            diff[j] = speed - reference[j]
        # q_j = 2 dt_j sum_{k >= j} w_k (v_0 - r_k): G = 2 S_v' diag(w) with S_v[k, j] = dt_j for
        # j <= k, summed from the horizon's end
        total = 0.0
        for j in range(n - 1, -1, -1):
            total += tracking[j] * diff[j]
            q[j] = 2.0 * steps[j] * total
        q[0] -= jerk * previous_acceleration / period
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
        return speed, previous_acceleration, box_lower, box_upper

    vector = nb.types.Array(nb.float64, 1, "C")
    f8, i8 = nb.float64, nb.int64
    flag = nb.types.boolean
    arguments: list[Any] = [vector, flag, vector, f8, f8, flag, vector, f8, f8, f8, f8, f8, vector, f8, vector, vector]
    arguments += [f8, f8, f8, vector, vector, vector, i8, i8, f8, vector, flag, f8, f8, flag, f8, f8, f8, f8, f8]
    return bounds, [nb.types.UniTuple(f8, 4)(*arguments)]


refine_kernel = compiled_once(_build_refine, "MPC boundary refinement")
"""The refinement kernel (compiled, or loaded from numba's cache, on the first call), or None
without numba."""

margin_kernel = compiled_once(_build_margin, "MPC margin")
"""The answer's check and boundary margin (compiled, or loaded from numba's cache, on the first
call), or None without numba."""

bounds_kernel = compiled_once(_build_bounds, "MPC bounds")
"""The QP vectors kernel (compiled, or loaded from numba's cache, on the first call), or None
without numba."""
