"""The MPC law's compiled refinement, vectors and answer check give the numpy path's values: bit for
bit where both do the same elementwise operations, to rounding where the compiled loops sum products
in their own order (the tracking term of q, eq. 14's weights, the boundary rows)."""

import math

import numpy as np
import pytest

from mpc_teleop.laws.base import LawInput
from mpc_teleop.laws.mpc import MpcLaw
from mpc_teleop.laws.mpc_kernel import bounds_kernel, refine_kernel
from mpc_teleop.laws.qp import INFINITY, QpCycle, constant_vectors
from mpc_teleop.obstacles import PathScan
from mpc_teleop.params import ControllerConfig
from mpc_teleop.path import polyline
from mpc_teleop.trajectory import from_path

NO_NUMBA = refine_kernel() is None or bounds_kernel() is None


def _laws(tr, **mpc):
    cfg = ControllerConfig(law="mpc", mpc=mpc)
    fast, plain = MpcLaw(cfg, tr, compiled=True), MpcLaw(cfg, tr, compiled=False)
    assert fast._refine_kernel is not None and plain._refine_kernel is None
    return fast, plain


def _input(tr, index, s, hit, free, obstacle, previous=0.6, filtered=0.7):
    scan = PathScan(
        found=True,
        direction=s,
        index=hit,
        path_distance=1.0,
        obstacle=obstacle,
        mav_distance=2.0,
        clearance=2.0,
        free_index=free,
    )
    return LawInput(
        time=0.0,
        filtered_speed=filtered,
        direction=s,
        mav_speed=abs(previous),
        mav_path_speed=previous,
        index=index,
        scan=scan,
        previous_speed=previous,
        mav_position=tr.sample(index)[0],
        tracking_lag=-0.05,
        reaction_delay=0.03,
    )


def _same(a, b):
    return type(a) is type(b) and (a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b)))


def _near(a, b):
    """Equal to rounding (sums of products in another order), or both NaN, or the same infinity."""
    return type(a) is type(b) and (
        a == b or (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-12 * max(abs(a), abs(b), 1.0)
    )


def _same_vectors(va, vb):
    """The bounds bit for bit, q to rounding."""
    return (
        np.array_equal(va.lower, vb.lower)
        and np.array_equal(va.upper, vb.upper)
        and np.allclose(va.q, vb.q, rtol=1e-12, atol=1e-12)
    )


@pytest.mark.skipif(NO_NUMBA, reason="no numba")
def test_refinement_and_problem_are_numpys(straight_trajectory):
    """Anywhere on a straight and a bent path, the hit and the free point inside, at or off the
    path's ends (the clamp), both directions, the obstacle point on, beside or far from the path,
    read-only as a reused scan's: the same boundary and the same QP vectors."""
    bent = from_path(polyline([[0, 0, 1.5], [6, 0, 1.5], [6, 5, 2.5], [1, 5, 2.5]], corner_radius=1.0))
    rng = np.random.default_rng(7)
    for tr in (straight_trajectory, bent):
        fast, plain = _laws(tr)
        n = float(tr.n)
        pairs = [(n - 1.0, n + 3.0), (2.0, -1.5), (0.0, 5.0), (n, n - 4.0), (-0.0, 3.0), (n - 2.0, n)]
        pairs += [tuple(rng.uniform(-5.0, n + 5.0, 2)) for _ in range(150)]
        for free, hit in pairs:
            s = 1 if hit >= free else -1
            anchor = tr.sample(min(max(hit, 0.0), n))[0]
            for offset in ([0.0, 0.0, 0.0], rng.normal(0.0, 0.6, 3), [30.0, -20.0, 5.0]):
                obstacle = np.asarray(anchor, dtype=float) + np.asarray(offset, dtype=float)
                for readonly in (False, True):
                    obstacle = obstacle.copy()
                    obstacle.flags.writeable = not readonly
                    index = min(max(free - s * 3.0, 0.0), n)
                    inp = _input(tr, index, s, float(hit), float(free), obstacle)
                    a, b = fast._obstacle_progress(inp), plain._obstacle_progress(inp)
                    assert _near(a, b), (free, hit, offset)
                    va, ba, *_ = fast.problem(inp)
                    vb, bb, *_ = plain.problem(inp)
                    assert _near(ba, bb)
                    if ba == bb:  # the same bounds then (b enters them elementwise)
                        assert _same_vectors(va, vb)


@pytest.mark.skipif(NO_NUMBA, reason="no numba")
def test_bounds_are_numpys_finite_infinite_or_nan_boundary(straight_trajectory):
    law = MpcLaw(ControllerConfig(law="mpc"), straight_trajectory)
    qp = law.qp
    fast, plain = QpCycle(qp, compiled=True), QpCycle(qp, compiled=False)
    va, vb = constant_vectors(qp), constant_vectors(qp)
    rng = np.random.default_rng(3)
    boundaries = [0.0, 1e-9, 3.5, math.inf, -math.inf, math.nan, INFINITY, 2 * INFINITY, 1e29]
    for k in range(300):
        b = boundaries[k % len(boundaries)] if k < 90 else float(rng.uniform(-1.0, 20.0))
        v0, a_prev = float(rng.uniform(-2.5, 2.5)), float(rng.uniform(-4.0, 4.0))
        r = rng.uniform(-2.0, 2.0, qp.n)
        for w in (fast.write(va, v0, a_prev, r, b), plain.write(vb, v0, a_prev, r, b)):
            assert w is (va if w is va else vb)
        assert _same_vectors(va, vb)


def test_compiled_needs_numba_only_when_asked(straight_trajectory, monkeypatch):
    import mpc_teleop.laws.mpc as mpc_module
    import mpc_teleop.laws.qp as qp_module
    from mpc_teleop.errors import ConfigError

    monkeypatch.setattr(mpc_module, "refine_kernel", lambda: None)
    monkeypatch.setattr(qp_module, "bounds_kernel", lambda: None)
    cfg = ControllerConfig(law="mpc")
    assert MpcLaw(cfg, straight_trajectory)._refine_kernel is None  # numpy, silently
    with pytest.raises(ConfigError, match="numba"):
        MpcLaw(cfg, straight_trajectory, compiled=True)


def test_finite_sum_is_numpys_also_where_the_sum_overflows():
    import itertools
    import warnings

    from mpc_teleop.laws.mpc import _finite_sum

    values = [1e308, -1e308, 1.7e308, -1.7e308, np.inf, -np.inf, np.nan, 0.0, -0.0, 1.0, 5e307]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # numpy's overflow in the sum
        for point in itertools.product(values, repeat=3):
            a = np.array(point)
            assert _finite_sum(a) == math.isfinite(float(a.sum())), point


@pytest.mark.skipif(NO_NUMBA, reason="no numba")
def test_margin_and_tracking_are_numpys(straight_trajectory):
    from mpc_teleop.laws.mpc_kernel import margin_kernel
    from mpc_teleop.laws.qp import QpLimits, QpWeights, build_qp, horizon_steps
    from mpc_teleop.params import MpcParams

    margin = margin_kernel()
    rng = np.random.default_rng(9)
    weights = QpWeights.from_params(MpcParams())
    for k in range(600):
        n = int(rng.integers(2, 30))
        limits = QpLimits(1.0, 1.0, 5.0, float(rng.uniform(0.0, 1.0)))
        qp = build_qp(horizon_steps(0.01, float(rng.uniform(0.01, 0.2)), n), weights, limits)
        rows = qp.layout._boundary_rows
        x = rng.normal(0.0, 3.0, qp.n_var)
        upper = rng.normal(0.0, 3.0, qp.m)
        if k % 4 == 0:
            x[int(rng.integers(0, qp.n_var))] = (np.nan, np.inf, -np.inf)[k % 3]
        if k % 7 == 0:
            upper[int(rng.integers(rows.start, rows.stop))] = np.inf
        bounded = k % 5 != 0
        steps = np.ascontiguousarray(qp.steps)
        got = margin(x, steps, limits.terminal_coefficient, upper, rows.start, bounded)
        if not np.all(np.isfinite(x)):
            assert math.isnan(got)
        elif not bounded:
            assert got == math.inf
        else:  # the plan's rows of the constraint matrix, as numpy's product
            want = float((upper[rows] - qp.A_dense[rows] @ x).min())
            assert got == pytest.approx(want, rel=1e-12, abs=1e-12), (got, want)
    # an answer of another length than the grid's, or rows past the bounds' end: refused
    assert math.isnan(margin(np.zeros(3), np.full(2, 0.1), 0.5, np.zeros(9), 0, True))
    assert math.isnan(margin(np.zeros(4), np.full(2, 0.1), 0.5, np.zeros(5), 3, True))
    # the reference written with the bounds: decay * scale + shift, as numpy writes it
    law = MpcLaw(ControllerConfig(law="mpc"), straight_trajectory)
    fast, plain = QpCycle(law.qp, compiled=True), QpCycle(law.qp, compiled=False)
    va, vb = constant_vectors(law.qp), constant_vectors(law.qp)
    ra, rb = np.empty(law.qp.n), np.empty(law.qp.n)
    for _ in range(200):
        scale, shift, v0 = (float(x) for x in rng.uniform(-2.0, 2.0, 3))
        fast.write(va, v0, 0.3, ra, 4.0, None, (law._decay, scale, shift))
        plain.write(vb, v0, 0.3, rb, 4.0, None, (law._decay, scale, shift))
        assert np.array_equal(ra, rb) and np.array_equal(ra, law._decay * scale + shift)
        assert _same_vectors(va, vb)


@pytest.mark.skipif(NO_NUMBA, reason="no numba")
def test_early_braking_problem_is_the_same_compiled_or_not(straight_trajectory):
    fast, plain = _laws(straight_trajectory, early_braking=True)
    tr = straight_trajectory
    for hit in np.linspace(5.0, tr.n - 1.0, 40):
        obstacle = np.asarray(tr.sample(float(hit))[0], dtype=float) + np.array([0.3, 0.0, 0.0])
        inp = _input(tr, max(float(hit) - 300.0, 0.0), 1, float(hit), float(hit) - 10.0, obstacle)
        (va, ba, *_, ra), (vb, bb, *_, rb) = fast.problem(inp), plain.problem(inp)
        assert _near(ba, bb)
        if ba == bb:
            assert _same_vectors(va, vb) and np.array_equal(ra, rb)
