"""The braking benchmark: the ruckig limit against hand-worked stops, and a short run's outputs."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from benchmarks import braking_profiles as bp


def test_hardest_stop_matches_hand_values() -> None:
    # v0 = 1 m/s, a = j = 1: jerk ramps 1 s up and 1 s down, each removing 0.5 m/s;
    # distance 5/6 + 1/6 = 1 m, duration 2 s.
    lim = bp.time_optimal_stop(1.0, budget=0.5, max_acceleration=1.0, max_jerk=1.0)
    assert not lim.feasible
    assert lim.duration == pytest.approx(2.0, abs=1e-6)
    assert lim.distance == pytest.approx(1.0, abs=1e-3)


def test_stop_within_budget_cruises_then_brakes() -> None:
    # budget 1.8 m: 0.8 m at 1 m/s (0.8 s), then the 1 m stop (2 s)
    lim = bp.time_optimal_stop(1.0, budget=1.8, max_acceleration=1.0, max_jerk=1.0)
    assert lim.feasible
    assert lim.duration == pytest.approx(2.8, abs=1e-3)
    assert lim.distance == pytest.approx(1.8, abs=1e-3)
    assert np.max(lim.velocity) <= 1.0 + 1e-9
    assert np.min(lim.acceleration) >= -1.0 - 1e-9
    # the rest threshold is crossed before the exact end
    assert lim.time_to_rest_speed < lim.duration


def test_acceleration_limit_binds_at_high_jerk() -> None:
    # j large: almost a constant 1 m/s^2 stop from 2 m/s, 2 s and 2 m; with 10 m of budget
    # the first 8 m are flown at 2 m/s (4 s)
    lim = bp.time_optimal_stop(2.0, budget=10.0, max_acceleration=1.0, max_jerk=1000.0)
    assert lim.duration == pytest.approx(6.0, abs=0.01)
    hardest = bp.time_optimal_stop(2.0, budget=0.1, max_acceleration=1.0, max_jerk=1000.0)
    assert hardest.distance == pytest.approx(2.0, abs=0.01)
    assert hardest.duration == pytest.approx(2.0, abs=0.01)


@pytest.mark.parametrize("speed,budget", [(1.0, 1.8), (1.0, 0.5), (0.25, 2.0), (0.8, 1.0)])
def test_shared_stop_and_direct_ruckig_agree(speed: float, budget: float) -> None:
    lim = bp.time_optimal_stop(speed, budget, max_acceleration=1.0, max_jerk=1.0)
    feasible, duration, t, pos, vel, acc = bp._ruckig_stop(speed, budget, 1.0, 1.0, 0.0, 0.01)
    assert lim.feasible == feasible
    assert lim.duration == pytest.approx(duration, abs=1e-6)
    assert lim.distance == pytest.approx(pos[-1], abs=1e-3)


def test_quick_run_writes_outputs_and_brakes_before_the_wall(tmp_path) -> None:
    rc = bp.main(["--quick", "--out", str(tmp_path), "--laws", "analytic", "--no-progress"])
    assert rc == 0
    data = json.loads((tmp_path / "braking_profiles.json").read_text())
    assert (tmp_path / "braking_profiles.md").exists()
    assert (tmp_path / "braking_profiles_dact3.0.png").stat().st_size > 10_000
    rows = data["cases"]
    laws = {r["law"] for r in rows}
    assert laws == {"limit (ruckig)", "analytic", "analytic/literal"}
    d_safe = 0.6
    for r in rows:
        if r["law"] == "limit (ruckig)":
            assert r["ratio_opt"] == 1.0
            continue
        assert r["released"], r
        assert r["min_dist_m"] > d_safe
        assert math.isfinite(r["t_rest_s"]) and r["t_rest_s"] > 0
        # nothing stops faster than the time-optimal stop unless it eats into d_des
        if r["standoff_err_m"] > -0.05:
            assert r["ratio_opt"] > 0.95
        # after release the MAV backs off at about the operator's speed
        assert r["overshoot_mps"] < 0.3
    ours = [r for r in rows if r["law"] == "analytic"]
    assert all(abs(r["standoff_err_m"]) < 0.08 for r in ours)
    # the printed eq. (16) arrives faster and stops closer than the reading with the distance left
    literal = {r["v0_mps"]: r for r in rows if r["law"] == "analytic/literal"}
    for r in ours:
        assert literal[r["v0_mps"]]["min_dist_m"] < r["min_dist_m"]
    assert data["settings"]["limit_max_jerk_mps3"] > 0


@pytest.mark.parametrize("speed", [0.25, 0.5])
def test_mpc_low_speed_stop_is_within_10_percent_of_the_time_optimal_stop(speed: float) -> None:
    """The default MPC at a low operator speed keeps it until its bounds require braking: from the
    activation point (d_act = 2 m) to rest in at most 1.1x the time-optimal jerk-limited stop from
    the operator's speed over the same distance (simulated time), at d_des, without fallbacks."""
    from mpc_teleop.params import ControllerConfig

    d_act = 2.0
    base = ControllerConfig(law="mpc")
    cfg = base.replace(
        avoidance=dataclasses.replace(
            base.avoidance, activation_distance=d_act, late_stop_speed=bp.NO_LATE_STOP
        )
    )
    setup = bp.wall_setup(d_act)
    wall_x = setup[1].obstacles[0].lo[0]
    hold = 0.5
    duration = 1.0 + 1.5 * (wall_x - cfg.avoidance.desired_distance + 0.5) / speed + hold + 3.0
    result = bp.fly(bp.WallCase(speed, d_act, wall_x, duration), "mpc", cfg, setup, hold)
    row, profile = result["row"], result["profile"]
    budget = profile["dist_at_activation"] - cfg.avoidance.desired_distance
    limit = bp.time_optimal_stop(speed, budget, cfg.avoidance.braking_acceleration, cfg.mpc.max_jerk)
    assert row["fallbacks"] == 0
    assert abs(row["standoff_err_m"]) < 0.01
    assert row["min_dist_m"] > cfg.avoidance.desired_distance - 0.02
    assert row["t_rest_s"] <= 1.1 * limit.time_to_rest_speed, (row["t_rest_s"], limit.time_to_rest_speed)
