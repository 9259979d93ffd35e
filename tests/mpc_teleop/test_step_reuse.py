"""The control step's reuse of work whose inputs did not change: each shortcut gives what the full
computation gives, and is not taken when an input changed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hardware.sim.runner import SimOptions, Simulation
from mpc_teleop.laws.base import LawInput
from mpc_teleop.laws.mpc import MpcLaw
from mpc_teleop.obstacles import PathScan
from mpc_teleop.params import ControllerConfig
from mpc_teleop.supervisor import ObstacleMemory

needs_numba = pytest.mark.skipif(
    __import__("mpc_teleop.cells_kernel", fromlist=["x"]).cells_kernel() is None, reason="no numba"
)


@needs_numba
def test_obstacle_memory_skips_a_batch_of_known_cells_only():
    """Points moved within the same cells are not filed again; a new cell is, with its time; after a
    reset the same cells are filed anew. The memory matches one that takes no shortcut."""
    fast, plain = ObstacleMemory(compiled=True), ObstacleMemory(compiled=False)
    base = np.array([[1.01, 2.03, 0.55], [1.31, 2.07, 0.51], [1.05, 2.33, 0.58]])
    batches = [
        (base, 0.0),
        (base + 0.01, 1.0),  # the same cells (0.2 m grid)
        (np.vstack([base, [[3.0, 2.0, 0.5]]]), 2.0),  # one new cell, far from the others: its own time
        (base + 0.02, 3.0),  # fewer cells than the last batch: known
        (np.vstack([base, [[np.nan, 1.0, 1.0], [5.0, 5.0, 1.0]]]), 4.0),  # a NaN row (dropped), a new cell
        (np.zeros((0, 3)), 4.5),  # nothing
    ]
    for points, now in batches:
        fast.observe(points, now)
        plain.observe(points, now)
        assert list(fast.first_seen.items()) == list(plain.first_seen.items())
    assert fast.first_seen[(15, 10, 2)] == 2.0 and fast.first_seen[(25, 25, 5)] == 4.0
    assert all(t == 0.0 for c, t in fast.first_seen.items() if c not in ((15, 10, 2), (25, 25, 5)))
    for mem in (fast, plain):
        mem.reset()
        mem.observe(base + 0.01, 5.0)
    assert list(fast.first_seen.items()) == list(plain.first_seen.items())
    assert fast.first_seen and all(t == 5.0 for t in fast.first_seen.values())


def _law_input(scan: PathScan, index: float) -> LawInput:
    return LawInput(
        time=0.0,
        filtered_speed=0.5,
        direction=1,
        mav_speed=0.5,
        mav_path_speed=0.5,
        index=index,
        scan=scan,
        previous_speed=0.5,
        mav_position=np.array([8.0, 0.0, 2.0]),
        tracking_lag=0.0,
        reaction_delay=0.0,
    )


def test_boundary_refinement_follows_an_obstacle_point_changed_in_place(wall_ahead):
    """A scan whose (writeable) obstacle point is changed in place between two steps gets the
    boundary of the new point, as a fresh law computes it."""
    cfg = ControllerConfig(law="mpc")
    law, fresh = MpcLaw(cfg, wall_ahead.trajectory), MpcLaw(cfg, wall_ahead.trajectory)
    # d_des = 1.2 m: eq. (14) starts to hold between the free point (x = 8.946 m) and the hit (8.996 m)
    obstacle = np.array([10.18, 0.0, 2.0])
    scan = PathScan(True, 1, 1060.0, 2.6, obstacle, 3.8, 3.7, 1055.0)
    inp = _law_input(scan, 800.0)
    first = law.boundary(inp)
    assert first == fresh.boundary(inp)
    obstacle[0] = 10.17  # the same array object, another point
    fresh = MpcLaw(cfg, wall_ahead.trajectory)
    assert law.boundary(inp) == fresh.boundary(inp) != first


def test_hold_reuses_the_refinement_of_the_reused_scan_with_the_same_boundary(wall_ahead):
    """In the flight to the wall and the hold before it, every step's boundary equals the one
    computed without reuse, and the hold reuses the refinement (the scan is reused there)."""
    cfg = ControllerConfig(law="mpc", mpc={"time_budget": 1.0})
    sim = Simulation(wall_ahead, cfg, SimOptions())
    law = sim.controller.law
    assert isinstance(law, MpcLaw)
    reference = MpcLaw(cfg, wall_ahead.trajectory)
    computed = {"reused": 0, "steps": 0}
    refine, boundary = law._refined_index, law.boundary

    def counting(scan: PathScan) -> float:
        computed["reused"] -= 1
        return refine(scan)

    def checked(inp: LawInput) -> float:
        b = boundary(inp)
        if inp.scan.found:
            computed["steps"] += 1
            computed["reused"] += 1
            # the same inputs with a copy of the scan (a fresh point: nothing to reuse)
            copy = dataclasses.replace(
                inp, scan=dataclasses.replace(inp.scan, obstacle=inp.scan.obstacle.copy())
            )
            assert b == reference.boundary(copy)
        return b

    law._refined_index = counting  # type: ignore[method-assign]
    law.boundary = checked  # type: ignore[method-assign]
    sim.run()
    assert computed["steps"] > 100
    assert computed["reused"] > 50  # the hold's steps


def _retreat_point_numpy(idx, pos, nearest, obstacle, d_des, ratio):
    """The hold point's choice as numpy's array calls make it (the reference for the plain-float
    search): eq. (14)'s norms, the first point where the path turns back towards the obstacle,
    the first point out of d_des or the farthest out."""
    from mpc_teleop.obstacles import ellipsoid_norm_sq

    m = ellipsoid_norm_sq(nearest - pos, d_des, ratio)
    if np.all(np.isfinite(obstacle)):
        away = ellipsoid_norm_sq(obstacle[None, :] - pos, d_des, ratio)
        closer = np.flatnonzero(np.diff(away) < -1e-9)
        if closer.size:
            idx, m = idx[: closer[0] + 1], m[: closer[0] + 1]
    outside = np.flatnonzero(m > 1.0)
    return float(idx[outside[0]] if outside.size else idx[int(np.argmax(m))])


def test_hold_point_search_chooses_as_numpy_does(wall_ahead):
    """Random paths behind a hold, with nearest points inside and outside d_des, NaN answers, an
    obstacle point the path turns back towards, a non-finite obstacle point, ties of the farthest
    point: the same index, bit for bit."""
    from mpc_teleop.controller import Controller

    cfg = ControllerConfig()
    ctl = Controller(wall_ahead.trajectory, cfg)
    av = cfg.avoidance
    rng = np.random.default_rng(5)
    for k in range(400):
        n = int(rng.integers(1, 60))
        idx = np.sort(rng.uniform(0.0, 2000.0, n))[:: 1 if k % 2 else -1].copy()
        pos = np.cumsum(rng.normal(0.0, 0.1, (n, 3)), axis=0) + [5.0, 0.0, 2.0]
        nearest = pos + rng.normal(0.0, 1.2, (n, 3))
        if k % 5 == 0:
            nearest[rng.integers(0, n)] = np.nan
        if k % 7 == 0:  # every point inside: the farthest out, with ties
            nearest = pos + 0.1
        obstacle = pos[n // 2] + rng.normal(0.0, 0.5, 3)
        if k % 11 == 0:
            obstacle[1] = np.inf
        got = ctl._retreat_point(idx, pos, nearest, obstacle)
        want = _retreat_point_numpy(idx, pos, nearest, obstacle, av.desired_distance, av.vertical_ratio)
        assert got == want, k


def test_last_step_record_is_the_solve_it_was_built_from(wall_ahead):
    """The MPC's record of its last step, built when asked for: the step's own solve (its answer,
    iterations, time and status), the same object when asked again, None after a reset."""
    cfg = ControllerConfig(law="mpc", mpc={"time_budget": 1.0})
    sim = Simulation(wall_ahead, cfg, SimOptions())
    law = sim.controller.law
    assert isinstance(law, MpcLaw) and law.last is None
    solve, results, checked = law.solver.solve, [], [0]

    def recording(vectors):
        res = solve(vectors)
        results.append((vectors, res))
        return res

    law.solver.solve = recording  # type: ignore[method-assign]
    step = sim.controller.step

    def checking(*args, **kwargs):
        out = step(*args, **kwargs)
        if results and len(results) % 37 == 0:
            vectors, res = results[-1]
            last = law.last
            assert last is law.last and last.vectors is vectors and last.x is res.x
            assert (last.iterations, last.solve_time, last.status) == (
                res.iterations,
                res.solve_time,
                res.status,
            )
            checked[0] += 1
        return out

    sim.controller.step = checking  # type: ignore[method-assign]
    sim.run()
    assert checked[0] > 10
    law.reset()
    assert law.last is None
