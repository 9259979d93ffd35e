"""The progress QP: hand-worked dynamics, incremental update, and the plan against IPOPT."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc_teleop.laws.base import FallbackKind, LawInput
from mpc_teleop.laws.mpc import MpcLaw
from mpc_teleop.laws.qp import (
    QpLimits,
    QpWeights,
    build_qp,
    constant_vectors,
    cycle_vectors,
    dynamics_maps,
    first_input_bounds,
    horizon_steps,
    violation,
)
from mpc_teleop.laws.reference_nlp import solve_reference
from mpc_teleop.laws.solvers import make_solver
from mpc_teleop.obstacles import PathScanner
from mpc_teleop.params import ControllerConfig, MpcParams
from tests.conftest import field_of, straight, wall_world

LIMITS = QpLimits(max_speed=1.0, max_acceleration=1.0, max_jerk=5.0, terminal_coefficient=0.6)


def test_dynamics_maps_by_hand():
    # dt = (0.01, 0.1): v_1 = v0 + 0.01 u0, v_2 = v_1 + 0.1 u1; p_1 = 0.01 v0 + 0.00005 u0,
    # p_2 = p_1 + 0.1 v_1 + 0.005 u1 = 0.11 v0 + (0.00005 + 0.001) u0 + 0.005 u1
    t, sv, spm = dynamics_maps(np.array([0.01, 0.1]))
    assert t == pytest.approx([0.01, 0.11])
    assert sv == pytest.approx(np.array([[0.01, 0.0], [0.01, 0.1]]))
    assert spm == pytest.approx(np.array([[0.00005, 0.0], [0.00105, 0.005]]))


def simulate(steps, v0, u):
    """The double integrator stepped by hand: node speeds and positions."""
    v, p, vs, ps = v0, 0.0, [], []
    for dt, uk in zip(steps, u, strict=True):
        p += dt * v + 0.5 * dt**2 * uk
        v += dt * uk
        vs.append(v)
        ps.append(p)
    return np.array(ps), np.array(vs)


def test_layout_rows_reproduce_the_dynamics_and_are_named():
    qp = build_qp(horizon_steps(0.01, 0.1, 8), QpWeights.from_params(MpcParams()), LIMITS)
    lay = qp.layout
    rng = np.random.default_rng(3)
    u = rng.uniform(-1, 1, qp.n)
    v0, e_p, e_v = 0.7, 0.01, 0.02
    p, v = simulate(qp.steps, v0, u)
    assert qp.plan(np.concatenate([u, [e_p, e_v]]), v0)[0] == pytest.approx(p, abs=1e-12)
    az = qp.A_dense @ np.concatenate([u, [e_p, e_v]])
    assert az[lay.rows["input"]] == pytest.approx(u)
    assert az[lay.rows["jerk"]] == pytest.approx(np.diff(u))
    assert az[lay.rows["speed"]] + v0 == pytest.approx(v - e_v, abs=1e-12)
    assert az[lay.rows["position"]] + v0 * qp.times == pytest.approx(p - e_p, abs=1e-12)
    term = lay.rows["terminal"].start
    assert az[term] + v0 * (qp.times[-1] + 0.6) == pytest.approx(p[-1] + 0.6 * v[-1] - e_p, abs=1e-12)
    # the bounds b - v_0 t turn those rows into p_k - e_p <= b
    vec = cycle_vectors(qp, v0, 0.0, np.zeros(qp.n), 2.0)
    assert vec.upper[lay.rows["position"]] - az[lay.rows["position"]] == pytest.approx(2.0 - p + e_p)
    assert [lay.name(r) for r in (0, qp.n, qp.n + 2, lay.m - 1)] == ["input[0]", "slack[0]", "jerk[0]", "terminal[0]"]
    assert lay.m == qp.A_dense.shape[0] == 4 * qp.n + 2 and qp.n_var == qp.n + 2
    assert np.all(np.linalg.eigvalsh(qp.H) > 0)  # strictly convex: every solver takes it as it is


def test_first_input_bounds_are_never_empty():
    assert first_input_bounds(0.0, 1.0, 5.0, 0.01) == pytest.approx((-0.05, 0.05))
    assert first_input_bounds(3.0, 1.0, 5.0, 0.01) == pytest.approx((1.0, 1.0))  # after a switch
    assert first_input_bounds(-0.98, 1.0, 5.0, 0.01) == pytest.approx((-1.0, -0.93))


@settings(derandomize=True, max_examples=30, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(-1, 1),
            st.floats(-1, 1),
            st.floats(-1, 1),
            st.one_of(st.just(math.inf), st.floats(0, 5)),
        ),
        min_size=2,
        max_size=5,
    )
)
def test_incremental_update_equals_a_full_rebuild(cycles):
    qp = build_qp(horizon_steps(0.01, 0.1, 10), QpWeights.from_params(MpcParams()), LIMITS)
    vec = constant_vectors(qp)
    for v0, a_prev, r, b in cycles:
        ref = np.full(qp.n, r)
        cycle_vectors(qp, v0, a_prev, ref, b, vec)  # in place, over the previous cycle
        fresh = cycle_vectors(qp, v0, a_prev, ref, b)
        assert np.array_equal(vec.q, fresh.q)
        assert np.array_equal(vec.lower, fresh.lower) and np.array_equal(vec.upper, fresh.upper)
    again = build_qp(horizon_steps(0.01, 0.1, 10), QpWeights.from_params(MpcParams()), LIMITS)
    assert (again.P != qp.P).nnz == 0 and (again.A != qp.A).nnz == 0
    assert np.array_equal(again.H, qp.H) and np.array_equal(again.A_dense, qp.A_dense)


# ---------------------------------------------------------------------------------- against IPOPT
@pytest.fixture(scope="module")
def setting():
    tr = straight()
    world = wall_world()
    field = field_of(world)
    cfg = ControllerConfig(law="mpc")
    scanner = PathScanner(tr, cfg.avoidance, cfg.speed.max_speed)
    return tr, field, cfg, scanner


def law_input(tr, scanner, field, x, speed, prev_speed, operator, lag=0.0):
    index = float(tr.index_at_arc_length(x))
    pos = tr.sample(index)[0] - np.array([lag, 0.0, 0.0])
    scan = scanner.scan(index, 1, field, pos)
    vf = 0.95 * prev_speed + 0.05 * operator
    return LawInput(0.0, vf, 1, speed, speed, index, scan, prev_speed, pos, lag)


@settings(derandomize=True, max_examples=20, deadline=None)
@given(
    x=st.floats(6.0, 10.7),
    speed=st.floats(0.0, 1.0),
    accel=st.floats(-0.8, 0.8),
    operator=st.floats(-1.0, 1.0),
    lag=st.floats(-0.05, 0.15),
)
def test_plan_respects_every_constraint_and_matches_ipopt(setting, x, speed, accel, operator, lag):
    tr, field, cfg, scanner = setting
    law = MpcLaw(cfg.replace(mpc={"time_budget": 1.0}), tr)
    prev = speed - accel * 0.01
    law.step(law_input(tr, scanner, field, x, prev, prev, operator, lag))  # primes a_prev
    inp = law_input(tr, scanner, field, x, speed, speed, operator, lag)
    ref = solve_reference(law, inp)  # before the step: it reads the law's state
    d = law.step(inp)
    qp, lim = law.qp, law.limits
    if d.fallback:  # this state cannot stop before the boundary: the QP must say so, not the law
        assert d.fallback_kind is FallbackKind.INFEASIBLE
        return
    z = law.last.x
    vec = law.last.vectors
    assert violation(qp, vec, z) < 1e-6
    p, v, u = qp.plan(z, law.last.speed0)
    assert np.all(np.abs(u) <= lim.max_acceleration + 1e-6) and np.all(np.abs(v) <= lim.max_speed + 1e-6)
    assert abs(d.acceleration - law.last.previous_acceleration) <= lim.max_jerk * 0.01 + 1e-9
    assert ref.found, ref.status
    # the QP's linearised boundary and chord terminal are within 2 cm of the exact constraint; on the
    # first input that is a few hundredths of m/s^2 at most
    assert d.acceleration == pytest.approx(ref.first_input, abs=0.05)
    # over the first second; the tail differs more (chord terminal vs the exact stop distance)
    assert v[:10] == pytest.approx(ref.v[:10], abs=0.05)


@pytest.mark.parametrize(("solver", "tolerance"), [("daqp", 1e-6), ("osqp", 0.03), ("clarabel", 1e-4)])
def test_first_input_matches_the_exact_solution(setting, solver, tolerance):
    """Every solver solves the same QP: its first input against quadprog's (Goldfarb-Idnani, exact
    at its active set), fed the same inputs along a braking approach to the wall."""
    tr, field, cfg, scanner = setting
    exact = MpcLaw(cfg.replace(mpc={"solver": "quadprog", "time_budget": 1.0}), tr)
    law = MpcLaw(cfg.replace(mpc={"solver": solver, "time_budget": 1.0}), tr)
    errors = []
    for k, x in enumerate(np.linspace(7.0, 10.6, 40)):
        inp = law_input(tr, scanner, field, x, 0.9 - 0.02 * k, 0.9 - 0.02 * k, 1.0)
        a, b = exact.step(inp), law.step(inp)
        assert not a.fallback and not b.fallback
        errors.append(abs(a.acceleration - b.acceleration))
    assert max(errors) < tolerance


def test_daqp_starts_from_the_previous_active_set():
    """The warm start: a step like the previous one takes no more active-set changes than a cold solve."""
    from mpc_teleop.laws.solvers import DaqpSolver

    qp = build_qp(horizon_steps(0.01, 0.1, 25), QpWeights.from_params(MpcParams()), LIMITS)
    warm = DaqpSolver()
    cycles = [(0.8 - 0.01 * k, -0.2, 1.0, 2.0 - 0.01 * k) for k in range(20)]
    warm.setup(qp, cycle_vectors(qp, *cycles[0][:2], np.full(qp.n, 1.0), cycles[0][3]))
    warm_iters, cold_iters = [], []
    for v0, a, r, b in cycles:
        vec = cycle_vectors(qp, v0, a, np.full(qp.n, r), b)
        cold = DaqpSolver()
        cold.setup(qp, vec)
        w, c = warm.solve(vec), cold.solve(vec)
        assert w.found and c.found and w.x == pytest.approx(c.x, abs=1e-8)
        warm_iters.append(w.iterations)
        cold_iters.append(c.iterations)
    assert sum(warm_iters[1:]) < sum(cold_iters[1:])


def test_unknown_solver_lists_the_installed_ones():
    from mpc_teleop.errors import SolverError

    with pytest.raises(SolverError, match="installed: daqp, osqp"):
        make_solver("no-such-solver")


def test_a_lead_jump_by_position_noise_moves_the_boundary_at_the_lag_rate_only(setting):
    """A lead over the reference that jumps by centimetres in one step (the position estimate's
    noise) moves b by at most (|v_MAV - v_0| + lag_rate) t_s, so the plan stays feasible; a lead
    that stays is followed in full within a few steps."""
    tr, field, cfg, scanner = setting
    laws = {rate: MpcLaw(cfg.replace(mpc={"time_budget": 1.0, "lag_rate": rate}), tr) for rate in (0.5, None)}
    bounds: dict[float | None, list[float]] = {rate: [] for rate in laws}
    falls: dict[float | None, int] = {rate: 0 for rate in laws}
    for k in range(40):
        lag = -0.01 if k < 10 else -0.07  # a 60 mm jump at step 10, then held
        inp = law_input(tr, scanner, field, 10.2 + 0.004 * k, 0.4, 0.4, 0.4, lag)
        for rate, law in laws.items():
            falls[rate] += law.step(inp).fallback
            bounds[rate].append(law.last.boundary)
    filtered, raw = np.array(bounds[0.5]), np.array(bounds[None])
    moved = 0.004  # progress flown per step
    assert filtered[9] - filtered[10] <= moved + 0.5 * 0.01 + 1e-6
    assert raw[9] - raw[10] > moved + 0.05  # the raw lead jumps the boundary by 6 cm
    assert np.all(np.diff(filtered) <= 1e-9)  # the approach only shortens it
    assert filtered[-1] == pytest.approx(raw[-1], abs=1e-9)  # the held lead in full
    assert falls[0.5] == 0


def test_osqp_warm_start_at_its_cap_is_solved_again_from_zero(setting):
    """An OSQP warm start that reaches its iteration cap is dropped and the QP solved from x = y = 0
    within the full cap: the answer is the exact one, not the stalled iterate."""
    from mpc_teleop.laws.solvers import OsqpSettings, OsqpSolver

    tr, field, cfg, scanner = setting
    law = MpcLaw(cfg.replace(mpc={"time_budget": 1.0}), tr)
    free = law.problem(law_input(tr, scanner, field, 2.0, 1.0, 1.0, 1.0))[0]
    free = type(free)(free.q.copy(), free.lower.copy(), free.upper.copy())
    near = law.problem(law_input(tr, scanner, field, 10.4, 0.6, 0.6, 1.0))[0]
    exact = make_solver("quadprog")
    exact.setup(law.qp, near)
    want = exact.solve(near)
    assert want.found
    results = {}
    for cap in (10, 4000):
        solver = OsqpSolver(OsqpSettings(eps_abs=1e-3, eps_rel=1e-3, warm_max_iter=cap, max_iter=4000))
        solver.setup(law.qp, free)
        assert solver.solve(free).found
        before = solver.cold_retries
        results[cap] = (solver.solve(near), solver.cold_retries - before)
    (retried, retries), (plain, none) = results[10], results[4000]
    assert retries == 1 and none == 0
    assert retried.status == "solved" and retried.iterations > 10
    assert retried.x[0] == pytest.approx(want.x[0], abs=0.03)  # as the first-input test above
    assert plain.status == "solved" and plain.x[0] == pytest.approx(want.x[0], abs=0.03)
