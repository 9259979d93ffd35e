"""The MPC's problem with the exact distance constraint, in CasADi, solved with IPOPT (a reference).

The QP of :mod:`mpc_teleop.laws.qp` replaces the test of eq. (14) by a bound on progress, p_k <= b,
and the terminal stop by its chord, p_N + c v_N <= b. Here both are exact:

* at every node, the path point reached, xi(p_k), must keep the obstacle point h_obs outside the
  avoidance ellipsoid: (h - xi)' M^-1 (h - xi) >= 1 with M = diag(d_des^2, d_des^2, (alpha_z d_des)^2)
  (eq. 14), the path xi(.) a smooth interpolant of the trajectory;
* the terminal state can still stop: the point reached after the quickest jerk-limited stop from
  v_N, p_N + D(v_N) (:func:`mpc_teleop.stopping.stop_distance`, D(v) = v^2 / (2 a) + v a / (2 j)),
  passes the same test.

Same model, cost, bounds and per-cycle values (v_0, a_prev, r, the MAV's lead over its reference) as
the QP, no slacks. It is slow (milliseconds to tens of milliseconds); tests and benchmarks use it to
measure how far the QP's first input and plan are from this optimum.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .base import LawInput
from .mpc import MpcLaw

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ReferenceSolution:
    """IPOPT's answer.

    Attributes:
        found: IPOPT reported success.
        status: IPOPT's return status.
        u: inputs u_0..u_{N-1} in the direction frame, m/s^2.
        v: node speeds, m/s.
        p: node progress, m.
        objective: cost, comparable with the QP's ``objective`` minus its slack terms.
        solve_time: s.
    """

    found: bool
    status: str
    u: FloatArray
    v: FloatArray
    p: FloatArray
    objective: float
    solve_time: float

    @property
    def first_input(self) -> float:
        """u_0, direction frame, m/s^2."""
        return float(self.u[0])


def solve_reference(law: MpcLaw, inp: LawInput, *, tol: float = 1e-9) -> ReferenceSolution:
    """Solve this step's problem exactly (IPOPT); does not change ``law``'s state.

    Args:
        law: the MPC law (its QP, limits, weights and trajectory).
        inp: the step's input, as the law would get it.
        tol: IPOPT's tolerance.
    """
    import casadi as ca

    saved, saved_reference = law._vectors, law._reference
    law._vectors = type(saved)(saved.q.copy(), saved.lower.copy(), saved.upper.copy())
    law._reference = saved_reference.copy()
    try:
        _, b, v0, a_prev, reference = law.problem(inp)
    finally:
        law._vectors, law._reference = saved, saved_reference
    qp, lim, w = law.qp, law.limits, law.weights
    n = qp.n
    dt = qp.steps
    tau = qp.jerk_tau()
    av = law.config.avoidance
    opti = ca.Opti()
    u = opti.variable(n)
    v = opti.variable(n)
    p = opti.variable(n)
    cost = 0
    v_prev: Any = v0  # a float, then the CasADi variable of the previous node
    p_prev: Any = 0.0
    u_prev: Any = a_prev
    for k in range(n):
        opti.subject_to(v[k] == v_prev + dt[k] * u[k])
        opti.subject_to(p[k] == p_prev + dt[k] * v_prev + 0.5 * dt[k] ** 2 * u[k])
        cost += qp.tracking[k] * (v[k] - reference[k]) ** 2
        cost += qp.effort[k] * (w.acceleration * dt[k] * u[k] ** 2 + w.jerk * (u[k] - u_prev) ** 2 / tau[k])
        a_k = lim.max_acceleration if k == 0 else lim.plan_acceleration
        opti.subject_to(opti.bounded(-a_k, u[k], a_k))
        opti.subject_to(opti.bounded(-lim.max_speed, v[k], lim.max_speed))
        if k > 0:
            opti.subject_to(opti.bounded(-lim.max_jerk * tau[k], u[k] - u[k - 1], lim.max_jerk * tau[k]))
        v_prev, p_prev, u_prev = v[k], p[k], u[k]
    lo0 = max(a_prev - lim.max_jerk * dt[0], -lim.max_acceleration)
    hi0 = min(a_prev + lim.max_jerk * dt[0], lim.max_acceleration)
    opti.subject_to(opti.bounded(min(lo0, hi0), u[0], max(lo0, hi0)))
    scan = inp.scan
    if scan.found and math.isfinite(b) and np.all(np.isfinite(scan.obstacle)):
        lead = -min(inp.tracking_lag, 0.0) if law.params.lag_compensation else 0.0
        xi = _path_interpolant(law, inp, lead + lim.max_speed * float(np.sum(dt)) + 5.0)
        scale = np.array([1.0, 1.0, 1.0 / av.vertical_ratio]) / av.desired_distance

        def outside(progress):
            e = (ca.DM(scan.obstacle) - xi(progress + lead)) * ca.DM(scale)
            return ca.sumsqr(e)

        for k in range(n):
            opti.subject_to(outside(p[k]) >= 1.0)
        a_m, j_m = lim.plan_acceleration, lim.max_jerk
        vn = ca.fmax(v[n - 1], 0)
        opti.subject_to(outside(p[n - 1] + vn**2 / (2 * a_m) + vn * a_m / (2 * j_m)) >= 1.0)
    opti.minimize(cost)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "tol": tol, "sb": "yes"})
    # start from the QP's own plan when there is one
    if law.last is not None and np.all(np.isfinite(law.last.x)):
        p_plan, v_plan, u_plan = qp.plan(law.last.x, law.last.speed0)
        opti.set_initial(u, u_plan)
        opti.set_initial(v, v_plan)
        opti.set_initial(p, p_plan)
    t0 = time.perf_counter()
    try:
        sol = opti.solve()
        stats = sol.stats()
        found = bool(stats.get("success", False))
        status = str(stats.get("return_status", ""))
        get = sol.value
    except RuntimeError as exc:
        found, status, get = False, f"error: {exc}", opti.debug.value
    elapsed = time.perf_counter() - t0
    return ReferenceSolution(
        found=found,
        status=status,
        u=np.atleast_1d(np.asarray(get(u), dtype=float)).ravel(),
        v=np.atleast_1d(np.asarray(get(v), dtype=float)).ravel(),
        p=np.atleast_1d(np.asarray(get(p), dtype=float)).ravel(),
        objective=float(get(cost)),
        solve_time=elapsed,
    )


def _path_interpolant(law: MpcLaw, inp: LawInput, length: float):
    """xi(progress): path point reached ``progress`` m ahead of the current reference, in direction s,
    a cubic B-spline through the trajectory samples (progress = v_ref * trajectory time)."""
    import casadi as ca

    tr = law.trajectory
    scale = law._scale
    grid = np.arange(-1.0, length + 0.05, 0.05)
    idx = np.clip(inp.index + inp.direction * grid / scale, 0.0, float(tr.n))
    pts = law._positions(idx)
    return ca.interpolant("xi", "bspline", [grid.tolist()], pts.ravel(order="C").tolist())
