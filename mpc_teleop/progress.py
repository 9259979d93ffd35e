"""Speed filtering and progress along the trajectory, eqs. (2)-(6).

Progress is a fractional trajectory index ``i`` in [0, n] (trajectory time ``i * t_s``). The time
multiplier mu = v_f / v_ref (eq. 3) advances it by ``mu`` samples per control step; its sign s picks
the active index set S+ = {i..n} or S- = {i..0}.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .records import fast_frozen
from .trajectory import Trajectory

FloatArray = NDArray[np.float64]


def filter_speed(previous: float, desired: float, alpha: float) -> float:
    """Eq. (2): v_f(k) = alpha v_f(k-1) + (1 - alpha) v_des(k)."""
    return alpha * previous + (1.0 - alpha) * desired


def time_multiplier(filtered_speed: float, reference_speed: float) -> float:
    """Eq. (3): mu = v_f / v_ref."""
    return filtered_speed / reference_speed


@fast_frozen
@dataclass(frozen=True)
class Reference:
    """Reference at the current step, eqs. (4)-(6), world ENU."""

    position: FloatArray  # xi_r(k), m
    velocity: FloatArray  # v_r(k), m/s
    acceleration: FloatArray  # a_r(k), m/s^2
    stabilizing: bool  # |v_f| under the threshold: v_r = a_r = 0


def reference(
    trajectory: Trajectory,
    index: float,
    mu: float,
    dmu: float,
    *,
    stabilizing: bool,
    sample: tuple[FloatArray, FloatArray, FloatArray] | None = None,
) -> Reference:
    """Eqs. (4)-(6) at a fractional index.

    v_r = mu v_i (eq. 5). For the acceleration the exact time-scaling derivative
    a_r = mu^2 a_i + dmu v_i is used: it equals eq. (6), a_r = mu a_i + dmu v_i, at |mu| = 1, and
    keeps the centripetal part pointing inward when travelling backwards (mu < 0) or slowly on a
    curve, which eq. (6) does not (the paper notes (6) assumes a locally straight path).
    ``sample`` is ``trajectory.sample(index)`` when the caller already has it.
    """
    p, v, a = sample if sample is not None else trajectory.sample(index)
    if stabilizing:
        return Reference(p, np.zeros(3), np.zeros(3), True)
    return Reference(p, mu * v, mu * mu * a + dmu * v, False)


def path_tangent(reference_velocity: FloatArray) -> FloatArray:
    """Unit direction of increasing progress at an index, from the trajectory's velocity there
    (``trajectory.sample(index)[1]``); zero where the trajectory is at rest (its two ends)."""
    v = np.asarray(reference_velocity, dtype=float)
    return v / max(math.sqrt(float(v @ v)), 1e-9)  # np.linalg.norm's own sqrt(v . v), without its checks


def advance(index: float, mu: float, n: int) -> float:
    """Next reference index: i(k+1) = i(k) + mu, kept within [0, n] (one sample per t_s at mu = 1)."""
    return min(max(float(index + mu), 0.0), float(n))


def direction(filtered_speed: float, previous: int) -> int:
    """s = sign(mu); at exactly zero speed the previous direction is kept."""
    if filtered_speed > 0:
        return 1
    if filtered_speed < 0:
        return -1
    return previous
