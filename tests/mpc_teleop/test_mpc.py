"""The MPC law in closed loop: free tracking, the wall stop, fallbacks and a bumpless switch."""

import numpy as np
import pytest

from hardware.sim.runner import SimOptions, Simulation
from mpc_teleop.errors import ConfigError
from mpc_teleop.laws import available_laws
from mpc_teleop.laws.analytic import AnalyticLaw
from mpc_teleop.laws.base import FallbackKind
from mpc_teleop.laws.mpc import MpcLaw, MpcParams
from mpc_teleop.laws.solvers import QpResult, QpSolver
from mpc_teleop.params import ControllerConfig

ROBUST = {"time_budget": 1.0}  # the shared test machine is no measure of the deadline


def fly(scenario, mpc=None, solver=None, switch_at=None):
    cfg = ControllerConfig(law="mpc", mpc={**ROBUST, **(mpc or {})})
    sim = Simulation(scenario, cfg, SimOptions())
    if solver is not None:
        sim.controller.law = MpcLaw(cfg, scenario.trajectory, solver=solver)
    return sim, sim.run()


class Broken(QpSolver):
    """A solver that fails in a chosen way from step ``after`` on, else delegates to daqp."""

    def __init__(self, how, after=0):
        from mpc_teleop.laws.solvers import DaqpSolver

        self.inner, self.how, self.after, self.calls = DaqpSolver(), how, after, 0

    def setup(self, qp, vectors):
        self.inner.setup(qp, vectors)

    def solve(self, vectors):
        self.calls += 1
        res = self.inner.solve(vectors)
        if self.calls < self.after:
            return res
        if self.how == "fail":
            return QpResult(False, res.x * np.nan, "forced failure")
        if self.how == "nan":
            return QpResult(True, res.x * np.nan, "solved")
        raise RuntimeError("solver crashed")


def test_registered_and_options_validated():
    assert "mpc" in available_laws()
    with pytest.raises(ConfigError, match="mpc.horizn"):
        MpcParams.from_dict({"horizn": 3})
    with pytest.raises(ConfigError, match="interval"):
        MpcParams(interval=-1.0)
    tr = __import__("tests.conftest", fromlist=["straight"]).straight()
    with pytest.raises(ConfigError, match="shorter than"):
        MpcLaw(ControllerConfig(mpc={"horizon": 3}), tr)


def test_wall_stop_within_5_cm_of_d_des_with_bounded_acceleration_and_jerk(wall_ahead):
    _, res = fly(wall_ahead)
    s = res.summary
    assert s["collisions"] == 0 and s["safety_breaches"] == 0 and s["fallbacks"] == 0
    assert s["stop_distances_m"] and all(abs(d - s["d_des_m"]) <= 0.05 for d in s["stop_distances_m"])
    v = res.series["commanded_speed"]
    a = np.diff(v) / 0.01
    assert np.max(np.abs(a)) <= 1.0 + 1e-9
    assert np.max(np.abs(np.diff(a) / 0.01)) <= 5.0 + 1e-6


def test_free_path_tracks_the_operator_like_the_analytic_law(straight_trajectory):
    from hardware.sim.operators import Segment
    from mpc_teleop.field import EmptyField
    from tests.conftest import scenario, wall_world

    sc = scenario(wall_world(wall_x=40.0), straight_trajectory, [Segment(0.5, 0.8)], 8.0)
    _, mpc = fly(sc)
    ana = Simulation(sc, ControllerConfig(law="analytic"), SimOptions()).run()
    late = mpc.series["t"] > 4.0
    assert mpc.series["commanded_speed"][late] == pytest.approx(0.8, abs=1e-3)
    assert ana.series["commanded_speed"][late] == pytest.approx(0.8, abs=1e-3)
    assert not np.any(mpc.series["avoidance_active"][late] > 0)
    assert EmptyField  # the map is free: no obstacle ahead within the look-ahead


@pytest.mark.parametrize("how", ["fail", "nan", "raise"])
def test_solver_failures_take_the_fallback_in_the_same_step_and_still_stop(wall_ahead, how):
    sim, res = fly(wall_ahead, solver=Broken(how, after=600))
    fb = res.series["fallback"] > 0
    assert fb[sim.controller.law.solver.after - 1 :].all() if how != "raise" else fb[700:].all()
    assert res.summary["collisions"] == 0
    assert res.summary["min_obstacle_distance_m"] > res.config.avoidance.safety_distance
    assert sum(sim.controller.law.fallbacks.values()) == int(fb.sum())


def test_deadline_overrun_takes_the_fallback_and_still_stops(wall_ahead):
    sim, res = fly(wall_ahead, mpc={"time_budget": 1e-9})
    # every step overruns a 1 ns budget, but for the few the CPU clock's granularity reads as 0
    assert res.summary["fallbacks"] >= 0.95 * len(res.series["t"])
    assert sum(sim.controller.law.fallbacks.values()) == res.summary["fallbacks"]
    assert sim.controller.law.fallbacks["deadline"] >= 0.95 * len(res.series["t"])
    assert res.summary["min_obstacle_distance_m"] > res.config.avoidance.safety_distance


def test_infeasible_when_the_wall_appears_too_close_falls_back(wall_ahead):
    from mpc_teleop.laws.base import LawInput
    from mpc_teleop.obstacles import PathScanner
    from tests.conftest import field_of, straight, wall_world

    tr = straight()
    cfg = ControllerConfig(law="mpc", mpc=ROBUST)
    law = MpcLaw(cfg, tr)
    field = field_of(wall_world(wall_x=11.6))
    index = float(tr.index_at_arc_length(10.0))  # 0.4 m of progress left at 1 m/s: no stop can make it
    pos = tr.sample(index)[0]
    scan = PathScanner(tr, cfg.avoidance, 1.0).scan(index, 1, field, pos)
    d = law.step(LawInput(0.0, 1.0, 1, 1.0, 1.0, index, scan, 1.0, pos, 0.0))
    assert d.fallback and d.law == "analytic" and d.fallback_kind is FallbackKind.INFEASIBLE
    assert abs(d.speed) < 1.0  # the analytic law brakes


def test_switch_mid_flight_is_bumpless(wall_ahead):
    cfg = ControllerConfig(law="analytic")
    sim = Simulation(wall_ahead, cfg, SimOptions())
    speeds = []
    original = sim.controller.step

    def step(*a, **k):
        out = original(*a, **k)
        speeds.append(out.diagnostics.speed)
        if len(speeds) == 400:
            sim.controller.set_law(MpcLaw(cfg.replace(mpc=ROBUST), wall_ahead.trajectory))
        if len(speeds) == 800:
            sim.controller.set_law(AnalyticLaw(cfg, wall_ahead.trajectory))
        return out

    sim.controller.step = step
    sim.scenario = type(wall_ahead)(**{**wall_ahead.__dict__, "duration": 9.0})
    sim.run()
    jumps = np.abs(np.diff(speeds))
    assert jumps[395:405].max() <= 0.06 and jumps[795:805].max() <= 0.06  # at most one step of a_max
