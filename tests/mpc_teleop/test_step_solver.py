"""The MPC step's solver path: daqp reading the law's own bound buffers in place, and the law's
warm-up at construction leaving no trace in what it decides."""

import numpy as np
import pytest

from mpc_teleop.laws.base import LawInput
from mpc_teleop.laws.mpc import MpcLaw
from mpc_teleop.laws.qp import QpLimits, QpWeights, build_qp, cycle_vectors, horizon_steps
from mpc_teleop.laws.solvers import DaqpSolver
from mpc_teleop.obstacles import PathScanner
from mpc_teleop.params import ControllerConfig, MpcParams
from tests.conftest import field_of, straight, wall_world

LIMITS = QpLimits(max_speed=1.0, max_acceleration=1.0, max_jerk=5.0, terminal_coefficient=0.6)


def test_daqp_sees_lower_bounds_written_in_place_as_a_fresh_model_does():
    """The solver passes daqp the lower bounds only when their buffer is not the one daqp reads
    already: bounds written in place into that buffer (as the law writes them) must still be
    seen, so each answer is a fresh model's."""
    qp = build_qp(horizon_steps(0.01, 0.1, 25), QpWeights.from_params(MpcParams()), LIMITS)
    vec = cycle_vectors(qp, 0.5, 0.0, np.full(qp.n, 1.0), 3.0)
    solver = DaqpSolver()
    solver.setup(qp, vec)
    rng = np.random.default_rng(5)
    speed_rows = qp.layout.rows["speed"]
    binding = 0
    for k in range(40):
        v0, a_prev, b = float(rng.uniform(-0.5, 1.0)), float(rng.uniform(-1.0, 1.0)), float(rng.uniform(0.2, 4.0))
        r = float(rng.uniform(-1.0, 1.0))
        if k % 3 == 0:  # the plan wants to stop but may not slow below 0.4 m/s (written in place)
            v0, r, b = 0.8, 0.0, 4.0
        cycle_vectors(qp, v0, a_prev, np.full(qp.n, r), b, out=vec)
        if k % 3 == 0:
            vec.lower[speed_rows] = 0.4 - v0
        got = solver.solve(vec)
        fresh = DaqpSolver()
        fresh.setup(qp, vec)
        want = fresh.solve(vec)
        assert got.found == want.found
        if want.found:
            assert got.x == pytest.approx(want.x, abs=1e-7)
            speeds = qp.plan(got.x, v0)[1]
            binding += k % 3 == 0 and bool(np.min(speeds) < 0.4 + 1e-6)
    assert binding >= 10  # the in-place bound did bind (and was seen)
    # another lower buffer than the one set up: passed, and read from then on
    other = cycle_vectors(qp, 0.8, 0.0, np.zeros(qp.n), 4.0)
    other.lower[speed_rows] = 0.5 - 0.8
    fresh = DaqpSolver()
    fresh.setup(qp, other)
    got, want = solver.solve(other), fresh.solve(other)
    assert got.found and want.found and got.x == pytest.approx(want.x, abs=1e-7)
    other.lower[speed_rows] = 0.3 - 0.8
    fresh = DaqpSolver()
    fresh.setup(qp, other)
    assert solver.solve(other).x == pytest.approx(fresh.solve(other).x, abs=1e-7)


def test_warm_up_leaves_the_law_as_a_fresh_one():
    """The law solves one problem at construction (the first calls of its compiled loops and of
    the solver); afterwards it has no last step, no fallback, and the first steps of an approach
    to a wall decide what a law without the warm-up decides."""
    tr = straight()
    field = field_of(wall_world())
    cfg = ControllerConfig(law="mpc", mpc={"time_budget": 1.0})
    scanner = PathScanner(tr, cfg.avoidance, cfg.speed.max_speed)
    warm = MpcLaw(cfg, tr)
    assert warm.last is None and not warm.fallbacks and warm._last_previous is None

    class Cold(MpcLaw):
        def _warm_up(self) -> None:
            pass

    cold = Cold(cfg, tr)
    speed = 0.9
    for k in range(60):
        index = 800.0 + 9.0 * k
        pos = tr.sample(index)[0]
        inp_args = (0.0, speed, 1, speed, speed, index, scanner.scan(index, 1, field, pos), speed, pos, 0.0)
        a, b = warm.step(LawInput(*inp_args)), cold.step(LawInput(*inp_args))
        assert (a.status, a.fallback, a.avoidance_active) == (b.status, b.fallback, b.avoidance_active)
        assert a.speed == pytest.approx(b.speed, abs=1e-7)
        speed = a.speed


@pytest.mark.parametrize("early", [False, True])
def test_step_vectors_in_one_compiled_call_are_the_python_paths(early):
    """v_0, a_prev, the first-input box, the reference and the vectors made from the step's raw
    inputs in the compiled call are the Python path's: both directions, speeds beyond v_max (the
    clamps), a previous speed far from the last (a_prev outside the jerk box), a first step."""
    from mpc_teleop.laws.mpc_kernel import bounds_kernel
    from mpc_teleop.obstacles import PathScan

    if bounds_kernel() is None:
        pytest.skip("no numba")
    tr = straight()
    cfg = ControllerConfig(law="mpc", mpc={"time_budget": 1.0, "early_braking": early})
    fast, plain = MpcLaw(cfg, tr), MpcLaw(cfg, tr, compiled=False)
    rng = np.random.default_rng(21)
    same = 0
    for k in range(400):
        s = 1 if k % 2 else -1
        previous, filtered = (float(x) for x in rng.uniform(-1.6, 1.6, 2))
        last = None if k % 7 == 0 else float(previous + rng.normal(0.0, 0.05 if k % 3 else 0.5))
        index = float(rng.uniform(0.0, tr.n))
        hit = index + s * float(rng.uniform(5.0, 400.0))
        point = np.asarray(tr.sample(min(max(hit, 0.0), tr.n))[0], dtype=float) + rng.normal(0.0, 0.3, 3)
        found = k % 5 != 0
        scan = PathScan(found, s, hit, 1.0, point, 2.0, 2.0, hit - s * 8.0) if found else PathScan.nothing_ahead(s, hit, 2.0)
        inp = LawInput(0.0, filtered, s, abs(previous), previous, index, scan, previous, tr.sample(index)[0], -0.02)
        fast._last_previous = plain._last_previous = last
        fast._lead = plain._lead = None
        (va, ba, v0a, aa, ra), (vb, bb, v0b, ab, rb) = fast.problem(inp), plain.problem(inp)
        assert (v0a, aa, fast._box) == (v0b, ab, plain._box)
        assert ba == pytest.approx(bb, rel=1e-12, abs=1e-12)
        if ba == bb:  # b enters the bounds and the envelope elementwise: then the same bits
            same += 1
            assert np.array_equal(ra, rb) and np.array_equal(va.lower, vb.lower)
            assert np.array_equal(va.upper, vb.upper) and np.allclose(va.q, vb.q, rtol=1e-12, atol=1e-12)
    assert same > 300
