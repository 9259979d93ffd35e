"""The MPC speed law: a receding-horizon QP on progress along the trajectory, the analytic law as fallback.

Each 100 Hz step (see :mod:`mpc_teleop.laws.qp` for the problem itself):

1. frame: everything is multiplied by the direction s, so the obstacle is ahead and reversing is a
   negative speed, never constrained;
2. reference: the operator's speed v_des is recovered from eq. (2) (v_des = (v_f - alpha v_f(k-1)) /
   (1 - alpha)) and the filter predicted over the horizon, r_j = v_des + (v_f - v_des) alpha^(j-1);
3. boundary b: progress from the current reference to where the test of eq. (14) with d_des starts
   to hold, refined between the scan's last free point and its first hit against the obstacle point
   found there, and shortened by how far the MAV runs ahead of its reference (tracking lag < 0);
4. vectors q, l, u updated, the solver (daqp by default, set up once, started from the previous
   active set) solves;
5. supervisor: the first input is flown unless the QP was not solved, returned non-finite values,
   needed a slack above tolerance (infeasible), or the whole step overran its time budget; then the
   analytic law decides in the same step (``fallback=True``), and the reason is counted and logged.

The first input's acceleration and jerk bounds are enforced exactly on the speed sent (clipped to
the first-input box), whatever the solver's tolerance. Progress is the trajectory time scaled by
v_ref, so the speed this law outputs is the v_f of eq. (3) and its acceleration the controller's
dmu * v_ref in eq. (6).

Options (``ControllerConfig.mpc``, TOML table ``[mpc]``) are those of :class:`MpcParams`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..obstacles import PathScan, ellipsoid_weights
from ..params import ControllerConfig, MpcParams
from ..records import fast_frozen
from ..stopping import stop_distance
from ..trajectory import Trajectory
from .analytic import AnalyticLaw, envelope_deceleration, stopping_distance
from .base import FallbackKind, LawInput, Reason, SpeedDecision, SpeedLaw, Status
from .mpc_kernel import margin_kernel, refine_kernel
from .qp import (
    ProgressQp,
    QpCycle,
    QpLimits,
    QpVectors,
    QpWeights,
    build_qp,
    constant_vectors,
    cycle_vectors,
    horizon_steps,
)
from .solvers import OsqpSettings, QpResult, QpSolver, make_solver

log = logging.getLogger(__name__)


@fast_frozen
@dataclass(frozen=True)
class MpcStep:
    """What the MPC computed at its last step (for tests, benchmarks and plots). ``vectors`` and
    ``reference`` are the law's own buffers, overwritten in place at the next step: copy to keep.

    Attributes:
        vectors: the QP vectors of the step.
        boundary: b, progress to the admissible region's end used, m (inf: none).
        speed0: v_0 in the direction frame, m/s.
        previous_acceleration: a_prev in the direction frame, m/s^2.
        reference: r at the nodes, direction frame, m/s.
        x: the solver's decision vector (nan if not solved).
        iterations: solver iterations.
        solve_time: s.
        status: the solver's status.
    """

    vectors: QpVectors
    boundary: float
    speed0: float
    previous_acceleration: float
    reference: np.ndarray
    x: np.ndarray
    iterations: int
    solve_time: float
    status: str


class MpcLaw(SpeedLaw):
    """Receding-horizon QP on progress, with the analytic law (eqs. 15-16) as fallback.

    Args:
        config: controller parameters; the MPC's options are ``config.mpc`` (:class:`MpcParams`).
        trajectory: the reference trajectory.
        solver: a solver object to use instead of ``MpcParams.solver`` (set up here).
        compiled: the boundary refinement and the QP's bounds by the compiled loops of
            :mod:`mpc_teleop.laws.mpc_kernel` (the same values, bit for bit); None: where numba is
            installed; False: numpy.
    """

    name = "mpc"

    def __init__(
        self,
        config: ControllerConfig,
        trajectory: Trajectory,
        solver: QpSolver | None = None,
        compiled: bool | None = None,
    ) -> None:
        super().__init__(config, trajectory)
        config.check_mpc_horizon()
        self.params: MpcParams = config.mpc
        p = self.params
        av, spd = config.avoidance, config.speed
        a_max = p.max_acceleration if p.max_acceleration is not None else av.braking_acceleration
        self.steps = horizon_steps(config.timestep, p.interval, p.horizon)
        self.limits = QpLimits(
            max_speed=spd.max_speed,
            max_acceleration=a_max,
            max_jerk=p.max_jerk,
            terminal_coefficient=p.terminal_margin
            * stop_distance(spd.max_speed, (1.0 - p.braking_reserve) * a_max, p.max_jerk)
            / spd.max_speed,
            reserve=p.braking_reserve,
        )
        self.weights = QpWeights.from_params(p)
        self.qp: ProgressQp = build_qp(self.steps, self.weights, self.limits)
        self.solver: QpSolver = solver or make_solver(
            p.solver,
            osqp=OsqpSettings(eps_abs=p.eps_abs, eps_rel=p.eps_rel, polish=p.polish),
        )
        alpha = spd.filter_alpha
        self._decay = alpha ** (np.round(self.qp.times / config.timestep) - 1.0)
        self._scale = trajectory.timestep * spd.reference_speed  # progress per index, m
        self._reference = np.zeros(self.qp.n)
        self._refine_grid = np.linspace(0.0, 1.0, p.refine_points)
        self._path_steps = np.diff(trajectory.position, axis=0)
        self._ellipsoid_weights = np.ascontiguousarray(
            ellipsoid_weights(config.avoidance.desired_distance, config.avoidance.vertical_ratio), dtype=float
        )
        self._vectors = cycle_vectors(
            self.qp, 0.0, 0.0, np.zeros(self.qp.n), math.inf, constant_vectors(self.qp)
        )
        self.solver.setup(self.qp, self._vectors)
        self._cycle = QpCycle(self.qp, compiled)
        layout = self.qp.layout
        rows = layout._boundary_rows
        self._boundary_matrix = self.qp.A_dense[rows]  # the rows of b - p_k (and the terminal's)
        self._boundary_rows = rows
        self._slack_columns = (layout.col_slack_position, layout.col_slack_speed)
        self._top = float(trajectory.n)
        self._last_index = trajectory.n - 1
        self._refine_index = np.empty(p.refine_points)
        # the refinement's compiled loop (None without numba: numpy) and what it reads and writes
        self._refine_kernel = refine_kernel() if compiled is not False else None
        if compiled and self._refine_kernel is None:
            raise ConfigError("MpcLaw(compiled=True) needs numba, which is not installed")
        self._margin_kernel = margin_kernel() if compiled is not False else None
        # what it steps the plan on: dt_k and the terminal row's c
        self._grid = np.ascontiguousarray(self.qp.steps, dtype=float)
        self._terminal = float(self.limits.terminal_coefficient)
        self._path_table = (
            np.ascontiguousarray(trajectory.position, dtype=float),
            np.ascontiguousarray(self._path_steps, dtype=float),
        )
        self._times = np.asarray(self.qp.times, dtype=float)
        self._a_env = envelope_deceleration(
            spd.max_speed, av.braking_acceleration, av.activation_distance, av.desired_distance
        )
        # the reference's cap (early braking): the node times and 2 a_env
        self._envelope = (self._times, 2.0 * self._a_env) if p.early_braking else None
        self.fallback = AnalyticLaw(config, trajectory)
        # the options a step reads, as plain attributes
        self._ts = config.timestep
        self._vmax = spd.max_speed
        self._alpha = spd.filter_alpha
        self._stabilize = spd.stabilize_below
        self._stop_terms = (av.braking_acceleration, av.activation_distance, av.desired_distance)
        self._unseen_free, self._d_des = av.unseen_counts_as_free, av.desired_distance
        self._lag_compensation, self._lag_rate = p.lag_compensation, p.lag_rate
        self._tolerances = (p.position_tolerance, p.speed_tolerance, p.time_budget)
        self.fallbacks: Counter[FallbackKind] = Counter()
        # the last step's MpcStep, or what it is built from until asked for (see last)
        self._last: MpcStep | tuple[QpVectors, float, float, float, np.ndarray, QpResult] | None = None
        self._last_previous: float | None = None
        self._cpu0 = 0.0
        self._progress = (math.inf, math.inf)  # obstacle and unseen progress of the last boundary, m
        self._lead: tuple[float, float] | None = None  # (direction, lead used for the boundary, m)
        # the last refinement: (obstacle point, hit index, free index, refined index)
        self._refined: tuple[object, object, object, float] | None = None
        self._warm_up()

    def _warm_up(self) -> None:
        """One step's problem built, solved and checked at construction, against an obstacle point
        on the path ahead (a scan's, read-only, and a writable one), then the per-step state reset.
        The first call of each compiled loop in a process costs 5 to 150 us (numba's dispatch
        fills its caches) and the solver's first solve starts from an empty active set: without
        this the first step, and the first braking step, would pay for them."""
        tr = self.trajectory
        hit = min(10.0, self._top)
        point = np.array(tr.position[int(hit)], dtype=float)
        for writable in (True, False):
            obstacle = point.copy()
            obstacle.flags.writeable = writable
            # found, direction, hit index, path distance, obstacle point, MAV distance, clearance,
            # free index; then time, v_f, s, v_c, path speed, index, scan, v_prev, xi, lag
            scan = PathScan(True, 1, hit, 1.0, obstacle, 2.0, 2.0, 0.0)
            start = np.array(tr.position[0], dtype=float)
            inp = LawInput(0.0, 0.0, 1, 0.0, 0.0, 0.0, scan, 0.0, start, 0.0)
            try:
                vectors, b, *_ = self.problem(inp)
                res = self.solver.solve(vectors)
                self._margin(res.x, vectors.upper, math.isfinite(b))
            except Exception:  # noqa: S110 - only a warm-up: the steps handle their own failures
                pass
            self.reset()

    def reset(self) -> None:
        """Forget the previous step (the acceleration estimate restarts from zero)."""
        self._last_previous = None
        self._refined = None
        self._lead = None
        self.fallback.reset()
        self._last = None

    @property
    def last(self) -> MpcStep | None:
        """What the MPC computed at its last step (None before the first); built when first asked
        for, from what the step kept (nothing in the loop reads it)."""
        parts = self._last
        if parts is None or isinstance(parts, MpcStep):
            return parts
        vectors, b, v0, a_prev, reference, res = parts
        step = MpcStep(vectors, b, v0, a_prev, reference, res.x, res.iterations, res.solve_time, res.status)
        self._last = step
        return step

    # ------------------------------------------------------------------------------------------
    def boundary(self, inp: LawInput) -> float:
        """b: progress from the current reference to the admissible region's end, m (inf if none).

        The scan's first hit is refined between it and the last free point before it, against the
        obstacle point h_obs found at the hit (eq. 14 evaluated exactly on the path there); the
        end of the observed path less d_des bounds it too (unknown space fails closed). It is then
        shortened by the MAV's lead over its reference when it runs ahead (tracking lag < 0) and
        by what the MAV covers during the reaction delay.
        """
        scan = inp.scan
        obstacle = self._obstacle_progress(inp) if scan.found else math.inf
        unseen = math.inf if self._unseen_free else self._unseen_progress(inp)
        self._progress = (obstacle, unseen)  # which of them bounds the plan, for the step's reason
        lead = self._lead_of(inp)
        b = min(obstacle, unseen)
        if not math.isfinite(b):
            return math.inf
        if self._lag_compensation:
            b -= lead
        # what the MAV covers before this step's braking acts (map age, estimate delay, latency)
        b -= max(inp.mav_path_speed, 0.0) * inp.reaction_delay
        return max(b, 0.0)

    def _lead_of(self, inp: LawInput) -> float:
        """The MAV's lead over its reference used for the boundary, m (>= 0): the measured lead
        (-tracking_lag when negative), followed at most (|v_MAV - v_0| + lag_rate) t_s per step
        (the lead moves at the MAV's speed relative to its reference; a faster jump is the
        position estimate's noise). Kept per direction; 0 when the lag is not finite."""
        lag = inp.tracking_lag
        if not math.isfinite(lag):
            self._lead = None
            return 0.0
        lead = max(-lag, 0.0)
        rate = self._lag_rate
        last = self._lead
        if rate is not None and last is not None and last[0] == inp.direction:
            s = inp.direction
            step = (abs(inp.mav_path_speed - s * inp.previous_speed) + rate) * self._ts
            lead = min(max(lead, last[1] - step), last[1] + step)
        self._lead = (inp.direction, lead)
        return lead

    def _unseen_progress(self, inp: LawInput) -> float:
        """Progress to d_des before the first point of the path ahead the map has not observed, m
        (inf when the path ahead is known, or unknown space counts as free): unknown space fails
        closed as if an obstacle stood there."""
        scan = inp.scan
        if self._unseen_free or not math.isfinite(scan.unseen_index):
            return math.inf
        return max(abs(scan.unseen_index - inp.index) * self._scale - self._d_des, 0.0)

    def _obstacle_progress(self, inp: LawInput) -> float:
        """Progress to where eq. (14) with d_des starts to hold on the obstacle found ahead, m."""
        scan = inp.scan
        if not scan.found:
            return math.inf
        # the refined index depends on the scan's hit, free index and obstacle point only: a scan
        # reused while the MAV holds (the same read-only point, the same index objects) gives the last
        last = self._refined
        obstacle = scan.obstacle
        if last is not None and last[0] is obstacle and last[1] is scan.index and last[2] is scan.free_index:
            i_b = last[3]
        else:
            i_b = self._refined_index(scan)
            shared = type(obstacle) is np.ndarray and not obstacle.flags.writeable
            self._refined = (obstacle, scan.index, scan.free_index, i_b) if shared else None
        return abs(i_b - inp.index) * self._scale

    def _refined_index(self, scan: PathScan) -> float:
        """The fractional index where eq. (14) with d_des starts to hold, between the scan's last
        free point and its first hit, against the obstacle point found there."""
        i_hit = float(scan.index)
        i_free = float(scan.free_index)
        i_b = i_hit
        if math.isfinite(i_free) and abs(i_hit - i_free) > 1e-9 and _finite_sum(scan.obstacle):
            top = self._top
            i_free_c, i_hit_c = min(max(i_free, 0.0), top), min(max(i_hit, 0.0), top)
            obstacle = scan.obstacle
            kernel = self._refine_kernel
            if kernel is not None and math.isfinite(i_hit) and _point3(obstacle):
                return float(
                    kernel(
                        self._refine_grid,
                        i_free_c,
                        i_hit_c,
                        top,
                        self._last_index,
                        *self._path_table,
                        obstacle,
                        self._ellipsoid_weights,
                        i_free,
                        i_hit,
                    )
                )
            idx = self._refine_index
            np.multiply(self._refine_grid, i_hit_c - i_free_c, out=idx)
            idx += i_free_c
            # idx runs monotonically from one end to the other: its ends say if it lies within [0, n]
            first, last = float(idx[0]), float(idx[-1])
            pts = self._positions(idx, 0.0 <= min(first, last) and max(first, last) <= top)
            np.subtract(obstacle, pts, out=pts)
            pts *= pts
            m = (pts @ self._ellipsoid_weights).tolist()  # eq. (14): ellipsoid_norm_sq
            k = 0  # the first point inside (0 when none is: checked below)
            for j, mj in enumerate(m):
                if mj <= 1.0:
                    k = j
                    break
            if k > 0:
                r0, r1 = math.sqrt(m[k - 1]), math.sqrt(m[k])
                w = (r0 - 1.0) / (r0 - r1) if r0 > r1 else 1.0
                i0, i1 = idx[k - 1 : k + 1].tolist()
                i_b = float(i0 + w * (i1 - i0))
            elif m[0] <= 1.0:
                i_b = i_free
        return i_b

    def _positions(self, idx: np.ndarray, within: bool = False) -> np.ndarray:
        """Path points at fractional trajectory indices ``idx`` (clamped to the trajectory), (len, 3);
        ``within``: every index lies in [0, n] already (the clamp would return them unchanged)."""
        tr = self.trajectory
        i = idx if within else np.clip(idx, 0.0, self._top)
        k = i.astype(int)
        np.minimum(k, self._last_index, out=k)
        w = i - k
        return tr.position.take(k, axis=0) + w[:, None] * self._path_steps.take(k, axis=0)

    def problem(self, inp: LawInput) -> tuple[QpVectors, float, float, float, np.ndarray]:
        """The QP vectors of this step and the values they came from (direction frame):
        (vectors, b, v_0, a_prev, r)."""
        s = inp.direction
        previous, filtered = inp.previous_speed, inp.filtered_speed
        last = self._last_previous
        reference = self._reference
        b = self.boundary(inp)
        # r = s v_op + alpha^(j-1) s (v_f - v_op), written with the vectors, and with early braking
        # capped by the envelope of the analytic law along the progress flown at v_0 (eq. 15's
        # d_act): r_j <= sqrt(2 a_env max(b - v_0 t_j, 0)); in one compiled call where it can
        made = self._cycle.write_step(
            self._vectors, s, previous, last, filtered, self._alpha, b, reference, self._decay, self._envelope
        )
        if made is not None:
            v0, a_prev, self._box = made
            return self._vectors, b, v0, a_prev, reference
        vmax = self._vmax
        v0 = min(max(s * previous, -vmax), vmax)
        a_prev = s * (previous - last) / self._ts if last is not None else 0.0
        alpha = self._alpha
        if alpha < 1.0:
            v_op = (filtered - alpha * previous) / (1.0 - alpha)
        else:
            v_op = filtered
        v_op = min(max(v_op, -vmax), vmax)
        tracking = (self._decay, s * (filtered - v_op), s * v_op)
        self._box = box = self._cycle.first_input_bounds(a_prev)
        vectors = self._cycle.write(self._vectors, v0, a_prev, reference, b, box, tracking, self._envelope)
        return vectors, b, v0, a_prev, reference

    def step(self, inp: LawInput) -> SpeedDecision:
        """The MPC's speed for this step, or the analytic law's when the MPC fails; never raises."""
        t0 = time.perf_counter()
        self._cpu0 = time.thread_time()
        try:
            decision = self._step(inp, t0)
        except Exception as exc:  # failure is data inside the step
            decision = self._fall_back(inp, FallbackKind.ERROR, repr(exc), t0)
        self._last_previous = float(inp.previous_speed)
        return decision

    def _step(self, inp: LawInput, t0: float) -> SpeedDecision:
        vectors, b, v0, a_prev, reference = self.problem(inp)
        res = self.solver.solve(vectors)
        self._last = (vectors, b, v0, a_prev, reference, res)
        if not res.found:
            return self._fall_back(inp, FallbackKind.NOT_SOLVED, res.status, t0)
        x = res.x
        bounded = math.isfinite(b)
        # the answer's entries all finite, and how far the plan stays from the boundary: b - p_k
        # (and the terminal's b - p_N - c v_N) with the slack given back (+inf without a boundary)
        low = self._margin(x, vectors.upper, bounded)
        if low != low:
            return self._fall_back(inp, FallbackKind.NON_FINITE, "", t0)
        col_p, col_v = self._slack_columns
        e_p, e_v = float(x[col_p]), float(x[col_v])
        position_tolerance, speed_tolerance, budget = self._tolerances
        if e_p > position_tolerance:
            return self._fall_back(
                inp, FallbackKind.INFEASIBLE, f"cannot stop before the boundary ({e_p:.3f} m short)", t0
            )
        if e_v > speed_tolerance:
            return self._fall_back(inp, FallbackKind.INFEASIBLE, f"speed bound exceeded by {e_v:.3f} m/s", t0)
        elapsed = time.thread_time() - self._cpu0
        if elapsed > budget:
            return self._fall_back(inp, FallbackKind.DEADLINE, f"step took {elapsed * 1e3:.2f} ms", t0)
        s = inp.direction
        ts = self._ts
        lo, hi = self._box  # of this step's a_prev (problem() above)
        u0 = min(max(float(x[0]), lo), hi)
        vmax = self._vmax
        v1 = min(max(v0 + u0 * ts, -vmax), vmax)
        u0 = (v1 - v0) / ts
        # at or past the boundary (a MAV pushed in) the plan is the obstacle's even if it backs off
        active = bounded and (low < 5e-3 or b < 5e-3)
        if active and abs(v1) < self._stabilize:
            status, reason = Status.HOLD, Reason.WITHIN_DESIRED
            detail = f"holding before the obstacle ({b:.2f} m of progress left)"
        elif active:
            status, reason = Status.BRAKING, Reason.PLAN_LIMITED
            detail = f"plan limited by the obstacle: {b:.2f} m of path left to the stop point"
        else:
            status, reason, detail = Status.FREE, Reason.NO_OBSTACLE, "no obstacle limits the plan"
        obstacle, unseen = self._progress  # of this step's boundary (problem() above)
        if active and unseen < obstacle:
            reason = Reason.PATH_NOT_SEEN
            detail = f"path ahead not seen: plan limited to {b:.2f} m of progress"
        d_stop = stopping_distance(inp.mav_speed, *self._stop_terms, inp.reaction_delay)
        # speed, acceleration, avoidance_active, stopping_distance, status, reason, detail, law,
        # fallback, solve_time
        return SpeedDecision(
            s * v1, s * u0, active, d_stop, status, reason, detail, self.name, False, res.solve_time
        )

    def _margin(self, x: np.ndarray, upper: np.ndarray, bounded: bool) -> float:
        """NaN when an entry of ``x`` is not finite; else, when ``bounded``, the least of b - p_k
        (and the terminal's b - p_N - c v_N) with the slack given back, m (+inf otherwise)."""
        kernel = self._margin_kernel
        if kernel is not None:
            try:
                start = self._boundary_rows.start
                return float(kernel(x, self._grid, self._terminal, upper, start, bounded))
            except TypeError:  # not a C-ordered float64 vector (a solver of the caller's): numpy's
                pass
        if not math.isfinite(float(np.sum(x))):
            return math.nan
        if not bounded:
            return math.inf
        return float((upper[self._boundary_rows] - self._boundary_matrix @ x).min())

    def _fall_back(self, inp: LawInput, kind: FallbackKind, detail: str, t0: float) -> SpeedDecision:
        why = f"{kind.value} ({detail})" if detail else kind.value
        self.fallbacks[kind] += 1
        if self.fallbacks[kind] == 1:
            log.warning("MPC fell back to the analytic law: %s", why)
        else:
            log.debug("MPC fell back to the analytic law: %s", why)
        d = self.fallback.step(inp)
        return dataclasses.replace(
            d,
            detail=f"MPC {why}; analytic law: {d.detail}",
            law=self.fallback.name,
            fallback=True,
            solve_time=time.perf_counter() - t0,
            fallback_kind=kind,
        )


def _point3(a: object) -> bool:
    """A C-ordered float64 3-vector (what the compiled refinement takes as the obstacle point)."""
    return type(a) is np.ndarray and a.shape == (3,) and a.dtype == np.float64 and a.flags.c_contiguous


def _finite_sum(point: np.ndarray) -> bool:
    """``math.isfinite(float(point.sum()))``: for a float64 3-vector numpy adds x, y, z in order,
    which plain floats do in one step (the same sum, so the same answer when it overflows)."""
    if type(point) is np.ndarray and point.shape == (3,) and point.dtype == np.float64:
        x, y, z = point.tolist()
        return math.isfinite(x + y + z)
    return math.isfinite(float(point.sum()))
