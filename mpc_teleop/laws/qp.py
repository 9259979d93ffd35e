"""The MPC's quadratic program on progress along the trajectory: matrices once, vectors per cycle.

Model. Progress p is the trajectory time scaled by v_ref (p = v_ref * i * t_s, m; it
equals arc length where the trajectory cruises at v_ref, and dp/dt = v_f, the speed of eq. 3). It
is written in the frame of the current direction s (p, v and a multiplied by s, so the obstacle is
always ahead, at p = b > 0) and relative to the current reference (p_0 = 0). The input is the path
acceleration u_k, held over interval k of the horizon grid dt_0..dt_{N-1}; a double integrator::

    v_{k+1} = v_k + dt_k u_k,    p_{k+1} = p_k + dt_k v_k + dt_k^2 u_k / 2

The grid is non-uniform: dt_0 is the control period (the first input is what the 100 Hz loop
flies, so its acceleration and jerk bounds hold exactly at the loop rate), the other N-1 intervals
are coarser (they only have to cover a full stop with margin).

The QP is condensed: node speeds and positions are linear in the inputs (:func:`dynamics_maps`),
``v = v_0 + S_v u`` and ``p = v_0 t + S_p u``, so the decision vector is z = (u_0..u_{N-1}, e_p, e_v):
the N inputs and two slacks (position, m; speed, m/s) that keep the QP solvable when the boundary
moves by map noise; the supervisor treats a slack above its tolerance as infeasibility. Cost
(0.5 z'Hz + q'z)::

    sum_k g(t_k) dt_{k-1} w_v (v_k - r_k)^2
      + sum_k h(t_k - dt_k) (dt_k w_a u_k^2 + w_j (u_k - u_{k-1})^2 / tau_k)
      + M_p e_p + M_v e_v + w_e (e_p^2 + e_v^2)

(g(t) = exp(-t / tau_d) on the tracking, h(t) = exp(-t / tau_e) on the effort from the start of
each interval: the discounts of :class:`QpWeights`) with r the operator's filtered speed (eq. 2)
predicted over the horizon, u_{-1} = a_prev the acceleration flown at the previous step, tau_0 =
dt_0, tau_k = (dt_{k-1} + dt_k) / 2 (h = 1 on the first interval, so the first input's terms weigh
the same whatever tau_e is). H is dense, (N + 2) square, and
positive definite (w_a > 0 on every input, w_e on the slacks): every solver, active-set ones that
need strict convexity included, solves this same problem. Constraints::

    |u_0| <= a_max, within a_prev +- j_max dt_0              (acceleration, jerk at the loop rate)
    |u_k| <= (1 - rho) a_max, k >= 1                         (the braking reserve rho)
    |u_k - u_{k-1}| <= j_max tau_k                           (jerk on the coarse grid)
    -v_max <= v_k - e_v <= v_max                             (speed)
    p_k - e_p <= b                                           (no progress into the eq. 14 region)
    p_N + c v_N - e_p <= b                                   (terminal: stoppable before b)
    e_p, e_v >= 0

The terminal coefficient c = D(v_max) / v_max bounds the jerk-limited stop distance D(v) by its
chord (D is convex), so a plan ending at (p_N, v_N) can still stop before b. The reserve rho keeps a
share of a_max for the input flown: a plan that brakes at its bounds leaves the MAV's lag nothing
to absorb (its lead over the reference shortens b while it brakes), so the plan after the first
input assumes (1 - rho) a_max and the first input, flown at the loop rate, can brake harder. Everything that
changes per cycle (v_0, a_prev, r, b) enters q, l and u only, and only a few entries of them.
:class:`QpLayout` is the one place that knows the rows: it builds the constraint matrix, writes the
constant and the per-cycle bounds, and names every row.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..errors import ConfigError
from ..params import MpcParams, check_range
from .mpc_kernel import bounds_kernel

FloatArray = NDArray[np.float64]

#: what stands for an absent bound (OSQP's own infinity; every solver treats it as none)
INFINITY = 1e30


@dataclass(frozen=True)
class QpWeights:
    """Cost weights of the progress QP (see the module docstring).

    Attributes:
        speed: w_v, on (v - r)^2, 1/s per (m/s)^2 ... i.e. cost per second of squared speed error.
        acceleration: w_a, on u^2 per second.
        jerk: w_j, on (Delta u)^2 / tau (the integral of squared jerk).
        slack_position: M_p, linear price of e_p, per m.
        slack_speed: M_v, linear price of e_v, per m/s.
        slack_quadratic: w_e, keeps P positive definite in the slacks.
        discount_time: tau_d; the tracking term at time t of the horizon is weighted by
            exp(-t / tau_d), s. Without it, tracking v - r over a horizon that must end stopped
            before b is cheapest at the uniform speed b / T (the plan creeps towards the boundary);
            discounting makes the near future count most, so the plan keeps the operator's speed.
            The speed deficit a stop needs is then spread as 1 / g: it grows like exp(t / tau_d)
            ahead of the braking, so the closed loop starts slowing about tau_d early.
        effort_discount_time: tau_e; the acceleration and jerk terms of interval k are weighted by
            exp(-(t_k - dt_k) / tau_e), s. Undiscounted, a braking planned late in the horizon costs
            as much effort as one now, and the effort (which, unlike the limits, does not scale with
            the speed) spreads the stop over a time of its own: at low speed the plan brakes more
            gently and earlier than its bounds require. Discounted, the plan keeps the speed and
            brakes at its bounds; near the present the effort still weighs fully.
    """

    speed: float
    acceleration: float
    jerk: float
    slack_position: float
    slack_speed: float
    discount_time: float
    effort_discount_time: float
    slack_quadratic: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            check_range(self, f.name, 0.0, math.inf, lo_open=True, convert=False)

    @classmethod
    def from_params(cls, p: MpcParams) -> QpWeights:
        """The weights the MPC law's options set (their defaults live in :class:`MpcParams` only)."""
        return cls(
            speed=p.speed_weight,
            acceleration=p.acceleration_weight,
            jerk=p.jerk_weight,
            slack_position=p.slack_price,
            slack_speed=p.slack_price,
            discount_time=p.discount_time,
            effort_discount_time=p.effort_discount_time,
        )


@dataclass(frozen=True)
class QpLimits:
    """Bounds of the progress QP.

    Attributes:
        max_speed: v_max, m/s.
        max_acceleration: a_max (= a_stop of eq. 15 by default), m/s^2.
        max_jerk: j_max, m/s^3.
        terminal_coefficient: c, s (terminal condition p_N + c v_N <= b).
        reserve: rho, the share of a_max the inputs after the first keep in reserve (their bound is
            (1 - rho) a_max; the first input's is a_max), in [0, 1).
    """

    max_speed: float
    max_acceleration: float
    max_jerk: float
    terminal_coefficient: float
    reserve: float = 0.0

    @property
    def plan_acceleration(self) -> float:
        """(1 - rho) a_max: the bound of the inputs after the first, m/s^2."""
        return (1.0 - self.reserve) * self.max_acceleration


def horizon_steps(control_period: float, interval: float, count: int) -> FloatArray:
    """The grid dt_0..dt_{N-1}: the control period first, then ``count - 1`` coarse intervals, s."""
    if count < 2:
        raise ConfigError(f"horizon count = {count}: needs at least 2 intervals")
    if not (control_period > 0 and interval >= control_period):
        raise ConfigError(
            f"horizon interval {interval} s must be at least the control period {control_period} s"
        )
    return np.concatenate([[control_period], np.full(count - 1, interval)])


def dynamics_maps(steps: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Node times t (N,), S_v and S_p (N, N) of the double integrator on the grid ``steps``."""
    dt = np.asarray(steps, dtype=float)
    n = len(dt)
    t = np.cumsum(dt)
    sv = np.zeros((n, n))
    spm = np.zeros((n, n))
    for k in range(n):  # node k+1 (time t[k])
        for j in range(k + 1):
            sv[k, j] = dt[j]
            # u_j acts over [t[j] - dt_j, t[j]]: dt_j^2 / 2 at its end, then dt_j per second after
            spm[k, j] = 0.5 * dt[j] ** 2 + dt[j] * (t[k] - t[j])
    return t, sv, spm


def jerk_tau(steps: FloatArray) -> FloatArray:
    """tau_k, (N,), s: tau_0 = dt_0, tau_k = (dt_{k-1} + dt_k) / 2."""
    dt = np.asarray(steps, dtype=float)
    return np.concatenate([[dt[0]], 0.5 * (dt[:-1] + dt[1:])])


@dataclass(frozen=True)
class QpVectors:
    """The per-cycle part of the QP: linear cost and constraint bounds (rows of :class:`QpLayout`)."""

    q: FloatArray
    lower: FloatArray
    upper: FloatArray


class QpLayout:
    """The columns and rows of the condensed QP: built, updated and named here only.

    Columns: u_0..u_{N-1} (m/s^2), e_p (m), e_v (m/s). Rows, in this order, each ``lower <= A z <= upper``:

    ========  =====  ===============================  ======================================
    block     rows   A z                              bounds
    ========  =====  ===============================  ======================================
    input     N      u_k                              +-(1 - rho) a_max; u_0 in the first-input box
    slack     2      e_p, e_v                         [0, inf)
    jerk      N-1    u_k - u_{k-1}                    +-j_max tau_k
    speed     N      (S_v u)_k - e_v                  [-v_max - v_0, v_max - v_0]
    position  N      (S_p u)_k - e_p                  (-inf, b - v_0 t_k]
    terminal  1      (S_p u + c S_v u)_N - e_p        (-inf, b - v_0 (t_N + c)]
    ========  =====  ===============================  ======================================

    The first :attr:`bounds` rows bound one variable each (active-set solvers take them as simple
    bounds; OSQP gets them as identity rows of A).

    Args:
        steps: dt_k, (N,), s.
        limits: the bounds.
    """

    BLOCKS = ("input", "slack", "jerk", "speed", "position", "terminal")

    def __init__(self, steps: FloatArray, limits: QpLimits) -> None:
        self.steps = np.asarray(steps, dtype=float)
        self.limits = limits
        n = self.n = len(self.steps)
        self.times, self.speed_map, self.position_map = dynamics_maps(self.steps)
        self.n_var = n + 2
        self.col_slack_position = n
        self.col_slack_speed = n + 1
        sizes = {"input": n, "slack": 2, "jerk": n - 1, "speed": n, "position": n, "terminal": 1}
        self.rows: dict[str, slice] = {}
        r = 0
        for name in self.BLOCKS:
            self.rows[name] = slice(r, r + sizes[name])
            r += sizes[name]
        self.m = r
        self.bounds = n + 2
        c = limits.terminal_coefficient
        # the constant offsets v_0 multiplies in the speed, position and terminal bounds
        self._position_offset = np.append(self.times, self.times[-1] + c)
        self._boundary_rows = slice(self.rows["position"].start, self.rows["terminal"].stop)

    def name(self, row: int) -> str:
        """``block[k]`` of a row index (for messages and tests)."""
        for block, rows in self.rows.items():
            if rows.start <= row < rows.stop:
                return f"{block}[{row - rows.start}]"
        raise IndexError(f"row {row} outside the {self.m} rows of the QP")

    def matrix(self) -> FloatArray:
        """A, dense (m, n_var)."""
        n, c = self.n, self.limits.terminal_coefficient
        a = np.zeros((self.m, self.n_var))
        u = slice(0, n)
        a[self.rows["input"], u] = np.eye(n)
        a[self.rows["slack"], n:] = np.eye(2)
        jerk = self.rows["jerk"]
        a[jerk, 1:n] = np.eye(n - 1)
        a[jerk, 0 : n - 1] -= np.eye(n - 1)
        a[self.rows["speed"], u] = self.speed_map
        a[self.rows["speed"], self.col_slack_speed] = -1.0
        a[self.rows["position"], u] = self.position_map
        a[self.rows["position"], self.col_slack_position] = -1.0
        term = self.rows["terminal"].start
        a[term, u] = self.position_map[-1] + c * self.speed_map[-1]
        a[term, self.col_slack_position] = -1.0
        return a

    def constant_bounds(self) -> tuple[FloatArray, FloatArray]:
        """(lower, upper) with every entry that never changes written (the others at zero)."""
        lim = self.limits
        lower = np.zeros(self.m)
        upper = np.zeros(self.m)
        lower[self.rows["input"]] = -lim.plan_acceleration  # u_0's box is written every cycle
        upper[self.rows["input"]] = lim.plan_acceleration
        upper[self.rows["slack"]] = INFINITY
        jerk = lim.max_jerk * jerk_tau(self.steps)[1:]
        lower[self.rows["jerk"]] = -jerk
        upper[self.rows["jerk"]] = jerk
        lower[self._boundary_rows] = -INFINITY
        upper[self._boundary_rows] = INFINITY
        return lower, upper

    def boundary_margin(self, upper: FloatArray, a: FloatArray, z: FloatArray) -> FloatArray:
        """How far each position row and the terminal row are from their bound, m (b - p_k + e_p)."""
        rows = self._boundary_rows
        return upper[rows] - a[rows] @ z

    def plan(self, z: FloatArray, speed: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(p, v, u) of a solution from v_0 = ``speed``, p and v at the nodes t_1..t_N."""
        u = np.asarray(z, dtype=float)[: self.n]
        return speed * self.times + self.position_map @ u, speed + self.speed_map @ u, u


@dataclass(frozen=True)
class ProgressQp:
    """The constant part of the QP, built once (see :func:`build_qp`).

    Attributes:
        layout: the rows and columns (and the dynamics maps S_v, S_p, the node times).
        H: cost Hessian, dense, (n_var, n_var), positive definite.
        P: the same Hessian's upper triangle, CSC (OSQP's convention).
        A_dense: constraint matrix, dense, (m, n_var).
        A: the same, CSC.
        weights: the cost weights.
        limits: the bounds.
        tracking: the tracking weights g(t_k) dt_{k-1} w_v at the nodes, (N,).
        effort: the effort discount h(t_k - dt_k) of each interval, (N,) (1 on the first).
        tracking_gain: G = 2 S_v' diag(tracking), (N, N): the inputs' linear cost is G (v_0 - r).
    """

    layout: QpLayout
    H: FloatArray
    P: sp.csc_matrix
    A_dense: FloatArray
    A: sp.csc_matrix
    weights: QpWeights
    limits: QpLimits
    tracking: FloatArray
    tracking_gain: FloatArray
    effort: FloatArray

    @property
    def n(self) -> int:
        """Horizon length N (number of inputs)."""
        return self.layout.n

    @property
    def n_var(self) -> int:
        """Length of z = (u_0..u_{N-1}, e_p, e_v)."""
        return self.layout.n_var

    @property
    def m(self) -> int:
        """Number of rows (variable bounds first)."""
        return self.layout.m

    @property
    def steps(self) -> FloatArray:
        """dt_k, (N,), s."""
        return self.layout.steps

    @property
    def times(self) -> FloatArray:
        """Node times t_1..t_N, (N,), s."""
        return self.layout.times

    def jerk_tau(self) -> FloatArray:
        """tau_k, (N,), s (see :func:`jerk_tau`)."""
        return jerk_tau(self.steps)

    def plan(self, z: FloatArray, speed: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(p, v, u) of a solution from v_0 = ``speed`` (see :meth:`QpLayout.plan`)."""
        return self.layout.plan(z, speed)


def build_qp(steps: FloatArray, weights: QpWeights, limits: QpLimits) -> ProgressQp:
    """Build the constant matrices of the condensed progress QP (pure: no solver involved)."""
    layout = QpLayout(steps, limits)
    dt, t, sv = layout.steps, layout.times, layout.speed_map
    n = layout.n
    tau = jerk_tau(dt)
    w_track = weights.speed * dt * np.exp(-t / weights.discount_time)
    effort = np.exp(-(t - dt) / weights.effort_discount_time)  # from each interval's start: 1 first
    d = np.eye(n) - np.eye(n, k=-1)  # (Delta u)_k = u_k - u_{k-1}, u_{-1} in q
    h = np.zeros((layout.n_var, layout.n_var))
    h[:n, :n] = (
        np.diag(2.0 * weights.acceleration * dt * effort)
        + 2.0 * weights.jerk * d.T @ np.diag(effort / tau) @ d
        + 2.0 * sv.T @ np.diag(w_track) @ sv
    )
    h[n:, n:] = np.diag([2.0 * weights.slack_quadratic] * 2)
    h = 0.5 * (h + h.T)
    a = layout.matrix()
    return ProgressQp(
        layout=layout,
        H=h,
        P=sp.triu(sp.csc_matrix(h), format="csc"),
        A_dense=a,
        A=sp.csc_matrix(a),
        weights=weights,
        limits=limits,
        tracking=w_track,
        tracking_gain=2.0 * sv.T * w_track[None, :],
        effort=effort,
    )


def first_input_bounds(
    previous_acceleration: float, max_acceleration: float, max_jerk: float, period: float
) -> tuple[float, float]:
    """Bounds of u_0: a_prev +- j_max dt_0, within |u| <= a_max (never empty: an a_prev outside the
    box, after a law switch, is brought back at the jerk limit or pinned to the box edge)."""
    lo = min(max(previous_acceleration - max_jerk * period, -max_acceleration), max_acceleration)
    hi = max(min(previous_acceleration + max_jerk * period, max_acceleration), -max_acceleration)
    return lo, hi


def constant_vectors(qp: ProgressQp) -> QpVectors:
    """The parts of q, l and u that never change (the start of every :func:`cycle_vectors`)."""
    q = np.zeros(qp.n_var)
    q[qp.layout.col_slack_position] = qp.weights.slack_position
    q[qp.layout.col_slack_speed] = qp.weights.slack_speed
    lower, upper = qp.layout.constant_bounds()
    return QpVectors(q, lower, upper)


def cycle_vectors(
    qp: ProgressQp,
    speed: float,
    previous_acceleration: float,
    reference: FloatArray,
    boundary: float,
    out: QpVectors | None = None,
) -> QpVectors:
    """q, l and u for one cycle, all in the frame of the current direction.

    Args:
        qp: the constant part.
        speed: v_0, the speed flown at the previous step, m/s.
        previous_acceleration: a_prev, the acceleration flown at the previous step, m/s^2.
        reference: r_1..r_N, the predicted filtered operator speed at the nodes, m/s.
        boundary: b, progress to the admissible region's end, m (inf: no obstacle ahead).
        out: vectors from :func:`constant_vectors` (or a previous cycle) to update in place; only
            the entries that depend on this cycle's values are written.
    """
    vec = out if out is not None else constant_vectors(qp)
    return QpCycle(qp).write(vec, speed, previous_acceleration, reference, boundary)


class QpCycle:
    """Writes :func:`cycle_vectors` in place, with the views of the vectors and the constants it
    needs prepared once (a law keeps one and calls :meth:`write` every step).

    Args:
        qp: the constant part.
        compiled: write the vectors with the compiled loop of :mod:`mpc_teleop.laws.mpc_kernel`
            (the bounds and the reference bit for bit, q to rounding: its products are summed in
            another order than BLAS's); None: where numba is installed; False: numpy.
    """

    def __init__(self, qp: ProgressQp, compiled: bool | None = None) -> None:
        layout = qp.layout
        lim = qp.limits
        self.qp = qp
        self._n = n = qp.n
        self._gain = np.ascontiguousarray(qp.tracking_gain, dtype=float)
        self._jerk = 2.0 * qp.weights.jerk
        self._dt0 = float(qp.steps[0])
        self._limits = (lim.max_acceleration, lim.max_jerk)
        self._vmax = lim.max_speed
        self._offset = layout._position_offset
        self._speed_rows = layout.rows["speed"]
        self._boundary_rows = layout._boundary_rows
        self._diff = np.empty(n)
        self._for: QpVectors | None = None  # the vectors the views below are of
        self._views: tuple[FloatArray, ...] = ()
        self._kernel = bounds_kernel() if compiled is not False else None
        if compiled and self._kernel is None:
            raise ConfigError("QpCycle(compiled=True) needs numba, which is not installed")
        self._offset_c = np.ascontiguousarray(self._offset, dtype=float)
        # what the compiled loop makes G (v_0 - r) from: G = 2 S_v' diag(w) (build_qp's), summed
        # along the horizon; a QP whose gain is not that one is written by numpy
        self._steps_c = np.ascontiguousarray(qp.steps, dtype=float)
        self._tracking_c = np.ascontiguousarray(qp.tracking, dtype=float)
        structured = 2.0 * layout.speed_map.T * qp.tracking[None, :]
        if not np.allclose(self._gain, structured, rtol=1e-12, atol=0.0):
            self._kernel = None
        # the kernel's inputs of the raw mode, unused by write(): off
        self._not_raw = (False, 0.0, 0.0, False, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._plain: tuple[QpVectors, FloatArray, FloatArray, FloatArray] | None = (
            None  # the arrays last found fit for the kernel
        )

    def _views_of(self, vec: QpVectors) -> tuple[FloatArray, ...]:
        if vec is not self._for:
            rows, bound = self._speed_rows, self._boundary_rows
            self._views = (vec.q[: self._n], vec.lower[rows], vec.upper[rows], vec.upper[bound])
            self._for = vec
        return self._views

    def first_input_bounds(self, previous_acceleration: float) -> tuple[float, float]:
        """:func:`first_input_bounds` of this QP's limits and first interval."""
        a_max, j_max = self._limits
        return first_input_bounds(previous_acceleration, a_max, j_max, self._dt0)

    def _kernel_for(
        self, vec: QpVectors, reference: FloatArray, decay: FloatArray, times: FloatArray
    ) -> Callable[..., Any] | None:
        """The compiled loop when these arrays fit it (writeable C-ordered float64 vectors: checked
        once per set of objects, the law passes its own), else None."""
        kernel = self._kernel
        plain = self._plain
        if kernel is None:
            return None
        if plain is not None and plain[0] is vec and plain[1] is reference and plain[2] is decay:
            if plain[3] is times:
                return kernel
        if all(_plain_vector(a) for a in (reference, vec.lower, vec.upper, decay, vec.q, times)):
            self._plain = (vec, reference, decay, times)
            return kernel
        return None

    def write_step(
        self,
        vec: QpVectors,
        direction: int,
        previous_speed: float,
        last_speed: float | None,
        filtered_speed: float,
        alpha: float,
        boundary: float,
        reference: FloatArray,
        decay: FloatArray,
        envelope: tuple[FloatArray, float] | None = None,
    ) -> tuple[float, float, tuple[float, float]] | None:
        """The MPC law's cycle from its step's inputs in one compiled call, where numba is
        installed and the arrays fit (None otherwise: the caller computes the values and calls
        :meth:`write`). From the direction s, the speed flown at the previous step v_prev, the one
        before it (``last_speed``, None at a first step), the filtered speed v_f and the filter's
        alpha: v_0 = s v_prev and a_prev = s (v_prev - last) / dt_0 as the law defines them, the
        reference r = s v_op + decay s (v_f - v_op) (v_op the operator's speed recovered from eq.
        2) with ``envelope``'s cap, and the vectors as :meth:`write` writes them. Returns (v_0,
        a_prev, first-input box)."""
        times, gain = envelope if envelope is not None else (decay, 0.0)
        kernel = self._kernel_for(vec, reference, decay, times)
        if kernel is None:
            return None
        a_max, j_max = self._limits
        v0, a_prev, lo, hi = kernel(
            reference,
            True,
            decay,
            0.0,
            0.0,
            envelope is not None,
            times,
            gain,
            0.0,
            self._vmax,
            0.0,
            0.0,
            self._offset_c,
            boundary,
            self._steps_c,
            self._tracking_c,
            self._jerk,
            0.0,
            self._dt0,
            vec.q,
            vec.lower,
            vec.upper,
            self._speed_rows.start,
            self._boundary_rows.start,
            INFINITY,
            self._diff,
            True,
            float(direction),
            previous_speed,
            last_speed is not None,
            last_speed if last_speed is not None else 0.0,
            filtered_speed,
            alpha,
            a_max,
            j_max,
        )
        return v0, a_prev, (lo, hi)

    def write(
        self,
        vec: QpVectors,
        speed: float,
        previous_acceleration: float,
        reference: FloatArray,
        boundary: float,
        box: tuple[float, float] | None = None,
        tracking: tuple[FloatArray, float, float] | None = None,
        envelope: tuple[FloatArray, float] | None = None,
    ) -> QpVectors:
        """This cycle's entries of ``vec`` (see :func:`cycle_vectors`), in place; ``box`` is
        :meth:`first_input_bounds` of ``previous_acceleration`` when the caller has it already;
        ``tracking`` = (decay, scale, shift): ``reference`` is first filled with decay * scale +
        shift (the caller's buffer, written in place); ``envelope`` = (t, g): ``reference`` is then
        capped at sqrt(g max(b - v_0 t, 0)) (the caller's times t and gain g; used only when the
        boundary is finite)."""
        q_u, lower_speed, upper_speed, upper_boundary = self._views_of(vec)
        lo, hi = box if box is not None else self.first_input_bounds(previous_acceleration)
        finite = math.isfinite(boundary) and boundary < INFINITY
        diff = self._diff
        lower, upper = vec.lower, vec.upper
        kernel = self._kernel
        decay, scale, shift = tracking if tracking is not None else (reference, 0.0, 0.0)
        capped = envelope is not None and math.isfinite(boundary)
        times, gain = envelope if envelope is not None else (decay, 0.0)
        kernel = self._kernel_for(vec, reference, decay, times)
        if kernel is not None:
            kernel(
                reference,
                tracking is not None,
                decay,
                scale,
                shift,
                envelope is not None,
                times,
                gain,
                speed,
                self._vmax,
                lo,
                hi,
                self._offset_c,
                boundary,
                self._steps_c,
                self._tracking_c,
                self._jerk,
                previous_acceleration,
                self._dt0,
                vec.q,
                lower,
                upper,
                self._speed_rows.start,
                self._boundary_rows.start,
                INFINITY,
                diff,
                *self._not_raw,
            )
            return vec
        if tracking is not None:
            np.multiply(decay, scale, out=reference)
            reference += shift
        if capped:
            reach = np.maximum(boundary - speed * times, 0.0)
            np.minimum(reference, np.sqrt(gain * reach), out=reference)
        # tracking: sum w_k (v_0 + (S_v u)_k - r_k)^2 -> q_u = G (v_0 - r); jerk from u_{-1} = a_prev
        np.subtract(speed, reference, out=diff)
        np.matmul(self._gain, diff, out=q_u)
        vec.q[0] -= self._jerk * previous_acceleration / self._dt0
        lower[0], upper[0] = lo, hi
        # the speed rows, shifted by v_0
        vmax = self._vmax
        lower_speed.fill(-vmax - speed)
        upper_speed.fill(vmax - speed)
        # the boundary rows: b - v_0 t (none when b is infinite)
        if finite:
            np.multiply(self._offset, -speed, out=upper_boundary)
            upper_boundary += boundary
        else:
            upper_boundary.fill(INFINITY)
        return vec


def _plain_vector(a: object) -> bool:
    """A writeable C-ordered float64 vector (what the compiled loops take)."""
    return (
        type(a) is np.ndarray
        and a.ndim == 1
        and a.dtype == np.float64
        and a.flags.c_contiguous
        and a.flags.writeable
    )


def objective(qp: ProgressQp, vectors: QpVectors, z: FloatArray) -> float:
    """0.5 z'Hz + q'z (without the constant term)."""
    z = np.asarray(z, dtype=float)
    return float(0.5 * z @ (qp.H @ z) + vectors.q @ z)


def violation(qp: ProgressQp, vectors: QpVectors, z: FloatArray) -> float:
    """Largest constraint violation of ``z``, in the rows' units (0 when feasible)."""
    az = qp.A_dense @ np.asarray(z, dtype=float)
    return float(max(np.max(vectors.lower - az), np.max(az - vectors.upper), 0.0))
