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

The QP is sparse (not condensed): the node speeds and positions are variables tied by the
dynamics as equality rows, so the KKT matrix OSQP factors is banded and cheap to refactor when
OSQP adapts its step size; the condensed maps v = v_0 + S_v u, p = v_0 t + S_p u are kept for
checks.

Decision vector z = (u_0..u_{N-1}, v_1..v_N, p_1..p_N, e_p, e_v): inputs, states and two slacks (position, m; speed, m/s)
that keep the QP solvable when the boundary moves by map noise; the supervisor treats a slack above
its tolerance as infeasibility. Cost (0.5 z'Pz + q'z)::

    sum_k g(t_k) dt_{k-1} w_v (v_k - r_k)^2 + sum_k dt_k w_a u_k^2 + sum_k w_j (u_k - u_{k-1})^2 / tau_k
      + M_p e_p + M_v e_v + w_e (e_p^2 + e_v^2)

(g(t) = exp(-t / tau_d), the discount of :class:`QpWeights`, on the tracking term only: the
effort terms stay undiscounted, which keeps the Hessian well conditioned for OSQP)

with r the operator's filtered speed (eq. 2) predicted over the horizon, u_{-1} = a_prev the
acceleration flown at the previous step, tau_0 = dt_0, tau_k = (dt_{k-1} + dt_k) / 2. Constraints::

    |u_k| <= a_max; u_0 within a_prev +- j_max dt_0          (acceleration, jerk at the loop rate)
    |u_k - u_{k-1}| <= j_max tau_k                           (jerk on the coarse grid)
    -v_max <= v_k - e_v <= v_max                             (speed)
    p_k - e_p <= b                                           (no progress into the eq. 14 region)
    p_N + c v_N - e_p <= b                                   (terminal: stoppable before b)
    e_p, e_v >= 0

The terminal coefficient c = D(v_max) / v_max bounds the jerk-limited stop distance D(v) by its
chord (D is convex), so a plan ending at (p_N, v_N) can still stop before b. Everything that
changes per cycle (v_0, a_prev, r, b) enters q, l and u only, and only a few entries of them
(:func:`cycle_vectors` updates them in place).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..errors import ConfigError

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
        discount_time: tau_d; every term at time t of the horizon is weighted by exp(-t / tau_d), s.
            Without it, tracking v - r over a horizon that must end stopped before b is cheapest at
            the uniform speed b / T (the plan creeps towards the boundary); discounting makes the
            near future count most, so the plan keeps the operator's speed and brakes as late as
            its bounds allow.
    """

    speed: float = 10.0
    acceleration: float = 0.1
    jerk: float = 0.02
    slack_position: float = 1e4
    slack_speed: float = 1e4
    slack_quadratic: float = 1.0
    discount_time: float = 0.3

    def __post_init__(self) -> None:
        for name in (
            "speed",
            "acceleration",
            "jerk",
            "slack_position",
            "slack_speed",
            "slack_quadratic",
            "discount_time",
        ):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not math.isfinite(value)
                or value <= 0
            ):
                raise ConfigError(f"QpWeights.{name} = {value!r}: must be a positive finite number")


@dataclass(frozen=True)
class QpLimits:
    """Bounds of the progress QP.

    Attributes:
        max_speed: v_max, m/s.
        max_acceleration: a_max (= a_stop of eq. 15 by default), m/s^2.
        max_jerk: j_max, m/s^3.
        terminal_coefficient: c, s (terminal condition p_N + c v_N <= b).
    """

    max_speed: float
    max_acceleration: float
    max_jerk: float
    terminal_coefficient: float


def horizon_steps(control_period: float, interval: float, count: int) -> FloatArray:
    """The grid dt_0..dt_{N-1}: the control period first, then ``count - 1`` coarse intervals, s."""
    if count < 2:
        raise ConfigError(f"horizon count = {count}: needs at least 2 intervals")
    if not (control_period > 0 and interval >= control_period):
        raise ConfigError(
            f"horizon interval {interval} s must be at least the control period {control_period} s"
        )
    return np.concatenate([[control_period], np.full(count - 1, interval)])


@dataclass(frozen=True)
class ProgressQp:
    """The constant part of the QP, built once (see :func:`build_qp`).

    Attributes:
        steps: dt_k, (N,), s.
        times: node times t_1..t_N, (N,), s.
        speed_map: S_v, (N, N): v = v_0 + S_v u (the condensed dynamics, for checks).
        position_map: S_p, (N, N): p = v_0 t + S_p u.
        P: cost Hessian, CSC, upper triangle (OSQP's convention).
        P_full: the same Hessian, both triangles (for the other solvers).
        A: constraint matrix, CSC.
        weights: the cost weights.
        limits: the bounds.
        tracking: the tracking weights g(t_k) dt_{k-1} w_v at the nodes, (N,).
    """

    steps: FloatArray
    times: FloatArray
    speed_map: FloatArray
    position_map: FloatArray
    P: sp.csc_matrix
    P_full: sp.csc_matrix
    A: sp.csc_matrix
    weights: QpWeights
    limits: QpLimits
    tracking: FloatArray

    @property
    def n(self) -> int:
        """Horizon length N (number of inputs)."""
        return len(self.steps)

    @property
    def n_var(self) -> int:
        """Length of z = (u_0..u_{N-1}, v_1..v_N, p_1..p_N, e_p, e_v)."""
        return 3 * self.n + 2

    # columns of z
    @property
    def cols_input(self) -> slice:
        return slice(0, self.n)

    @property
    def cols_speed(self) -> slice:
        return slice(self.n, 2 * self.n)

    @property
    def cols_position(self) -> slice:
        return slice(2 * self.n, 3 * self.n)

    @property
    def col_slack_position(self) -> int:
        return 3 * self.n

    @property
    def col_slack_speed(self) -> int:
        return 3 * self.n + 1

    # row blocks of A
    @property
    def rows_dynamics(self) -> slice:
        """v then p recursions (equalities), 2N rows."""
        return slice(0, 2 * self.n)

    @property
    def rows_acceleration(self) -> slice:
        return slice(2 * self.n, 3 * self.n)

    @property
    def rows_jerk(self) -> slice:
        return slice(3 * self.n, 4 * self.n - 1)

    @property
    def rows_speed(self) -> slice:
        return slice(4 * self.n - 1, 5 * self.n - 1)

    @property
    def rows_position(self) -> slice:
        return slice(5 * self.n - 1, 6 * self.n - 1)

    @property
    def row_terminal(self) -> int:
        return 6 * self.n - 1

    @property
    def rows_slack(self) -> slice:
        return slice(6 * self.n, 6 * self.n + 2)

    @property
    def m(self) -> int:
        return 6 * self.n + 2

    def jerk_tau(self) -> FloatArray:
        """tau_k, (N,), s: tau_0 = dt_0, tau_k = (dt_{k-1} + dt_k) / 2."""
        dt = self.steps
        return np.concatenate([[dt[0]], 0.5 * (dt[:-1] + dt[1:])])

    def plan(self, z: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(p, v, u) of a solution, p and v at the nodes t_1..t_N."""
        z = np.asarray(z, dtype=float)
        return z[self.cols_position], z[self.cols_speed], z[self.cols_input]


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


def build_qp(steps: FloatArray, weights: QpWeights, limits: QpLimits) -> ProgressQp:
    """Build the constant matrices of the progress QP (pure: no solver involved).

    Sparse (non-condensed) form: the states are variables tied by the dynamics as equality rows,
    so P is diagonal but for the jerk band and A has a few entries per row.
    """
    dt = np.asarray(steps, dtype=float)
    n = len(dt)
    t, sv, spm = dynamics_maps(dt)
    tau = np.concatenate([[dt[0]], 0.5 * (dt[:-1] + dt[1:])])
    w_track = weights.speed * dt * np.exp(-t / weights.discount_time)
    iu, iv, ip = 0, n, 2 * n
    ep, ev = 3 * n, 3 * n + 1
    nz = 3 * n + 2
    # Hessian
    d = sp.eye(n, format="csr") - sp.eye(n, k=-1, format="csr")  # (Delta u)_k = u_k - u_{k-1}
    h_u = sp.diags(2.0 * weights.acceleration * dt) + 2.0 * weights.jerk * (d.T @ sp.diags(1.0 / tau) @ d)
    p_full = sp.block_diag(
        [
            h_u,
            sp.diags(2.0 * w_track),
            sp.csr_matrix((n, n)),
            sp.diags([2.0 * weights.slack_quadratic] * 2),
        ],
        format="csc",
    )
    # constraints
    rows: list[int] = []
    cols: list[int] = []
    vals: list[float] = []

    def put(r: int, c: int, v: float) -> None:
        rows.append(r)
        cols.append(c)
        vals.append(v)

    for k in range(n):
        # speed: v_{k+1} - v_k - dt_k u_k = 0 (v_0 in the bounds)
        put(k, iv + k, 1.0)
        if k > 0:
            put(k, iv + k - 1, -1.0)
        put(k, iu + k, -dt[k])
        # position: p_{k+1} - p_k - dt_k v_k - dt_k^2/2 u_k = 0 (p_0 = 0, v_0 in the bounds)
        r = n + k
        put(r, ip + k, 1.0)
        if k > 0:
            put(r, ip + k - 1, -1.0)
            put(r, iv + k - 1, -dt[k])
        put(r, iu + k, -0.5 * dt[k] ** 2)
        put(2 * n + k, iu + k, 1.0)  # acceleration
        if k > 0:  # jerk on the coarse grid
            put(3 * n + k - 1, iu + k, 1.0)
            put(3 * n + k - 1, iu + k - 1, -1.0)
        put(4 * n - 1 + k, iv + k, 1.0)  # speed bound with slack
        put(4 * n - 1 + k, ev, -1.0)
        put(5 * n - 1 + k, ip + k, 1.0)  # boundary with slack
        put(5 * n - 1 + k, ep, -1.0)
    put(6 * n - 1, ip + n - 1, 1.0)  # terminal
    put(6 * n - 1, iv + n - 1, limits.terminal_coefficient)
    put(6 * n - 1, ep, -1.0)
    put(6 * n, ep, 1.0)
    put(6 * n + 1, ev, 1.0)
    a = sp.csc_matrix((vals, (rows, cols)), shape=(6 * n + 2, nz))
    return ProgressQp(
        steps=dt,
        times=t,
        speed_map=sv,
        position_map=spm,
        P=sp.triu(p_full, format="csc"),
        P_full=p_full,
        A=a,
        weights=weights,
        limits=limits,
        tracking=w_track,
    )


@dataclass(frozen=True)
class QpVectors:
    """The per-cycle part of the QP: linear cost and constraint bounds."""

    q: FloatArray
    lower: FloatArray
    upper: FloatArray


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
    n = qp.n
    lim = qp.limits
    q = np.zeros(qp.n_var)
    q[qp.col_slack_position] = qp.weights.slack_position
    q[qp.col_slack_speed] = qp.weights.slack_speed
    lower = np.zeros(qp.m)
    upper = np.zeros(qp.m)
    lower[qp.rows_acceleration] = -lim.max_acceleration
    upper[qp.rows_acceleration] = lim.max_acceleration
    jerk = lim.max_jerk * qp.jerk_tau()[1:]
    lower[qp.rows_jerk] = -jerk
    upper[qp.rows_jerk] = jerk
    lower[qp.rows_speed] = -lim.max_speed
    upper[qp.rows_speed] = lim.max_speed
    lower[5 * n - 1 : 6 * n] = -INFINITY
    upper[5 * n - 1 : 6 * n] = INFINITY
    lower[qp.rows_slack] = 0.0
    upper[qp.rows_slack] = INFINITY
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
    n = qp.n
    lim = qp.limits
    vec = out if out is not None else constant_vectors(qp)
    q, lower, upper = vec.q, vec.lower, vec.upper
    dt0 = qp.steps[0]
    q[qp.cols_speed] = -2.0 * qp.tracking * np.asarray(reference, dtype=float)
    q[0] = -2.0 * qp.weights.jerk * previous_acceleration / dt0
    lower[0] = upper[0] = speed  # v_1 - dt_0 u_0 = v_0
    lower[n] = upper[n] = dt0 * speed  # p_1 - dt_0^2/2 u_0 = dt_0 v_0
    lower[2 * n], upper[2 * n] = first_input_bounds(
        previous_acceleration, lim.max_acceleration, lim.max_jerk, dt0
    )
    b = boundary if math.isfinite(boundary) and boundary < INFINITY else INFINITY
    upper[5 * n - 1 : 6 * n] = b
    return vec


def objective(qp: ProgressQp, vectors: QpVectors, z: FloatArray) -> float:
    """0.5 z'Pz + q'z (without the constant term)."""
    z = np.asarray(z, dtype=float)
    return float(0.5 * z @ (qp.P_full @ z) + vectors.q @ z)


def violation(qp: ProgressQp, vectors: QpVectors, z: FloatArray) -> float:
    """Largest constraint violation of ``z``, in the rows' units (0 when feasible)."""
    az = qp.A @ np.asarray(z, dtype=float)
    return float(max(np.max(vectors.lower - az), np.max(az - vectors.upper), 0.0))
