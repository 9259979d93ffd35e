"""The three missions of section V in the simulator, with the analytic law."""

import json

import numpy as np
import pytest

from hardware.cli import main
from hardware.sim import scenarios
from hardware.sim.runner import Simulation
from mpc_teleop.params import ControllerConfig


@pytest.fixture(scope="module")
def results():
    out = {}
    for name in ("wall", "pillar", "aisles"):
        out[name] = Simulation(scenarios.get(name), ControllerConfig(law="analytic")).run()
    return out


@pytest.mark.parametrize("name", ["wall", "pillar", "aisles"])
def test_no_collision_no_breach(results, name):
    s = results[name].summary
    assert s["collisions"] == 0 and s["safety_breaches"] == 0
    assert s["min_obstacle_distance_m"] > s["d_safe_m"]
    assert s["fallbacks"] == 0
    assert np.isfinite(results[name].series["thrust"]).all()


def test_wall_stops_before_the_unforeseen_crates_every_time(results):
    r = results["wall"]
    s = r.summary
    # full speed, then twice more after backing off; a rest at d_des where the envelope opens and
    # closes by millimetres (hold, braking, hold) counts as two
    assert len(s["stop_distances_m"]) >= 3
    for d in s["stop_distances_m"]:
        assert s["d_safe_m"] <= d <= s["d_des_m"] + 0.15
    assert r.series["x"].max() < 16.0 - s["d_safe_m"]  # the crates' face is at x = 16
    # the last feasible point lies before the crates
    assert r.last_feasible_point[0] < 16.0 - 1.0


def test_pillar_faces_the_pillar(results):
    r = results["pillar"]
    s = r.series
    moving = s["speed"] > 0.5
    bearing = np.arctan2(32.0 - s["y"], 19.0 - s["x"])  # from the MAV to the pillar's axis
    err = np.angle(np.exp(1j * (s["yaw"] - bearing)))[moving]
    assert np.percentile(np.abs(err), 90) < np.radians(15)
    assert r.summary["final_progress"] == pytest.approx(1.0)


def test_aisles_keeps_heading_through_turnarounds(results):
    r = results["aisles"]
    s = r.series
    assert r.summary["final_progress"] == pytest.approx(1.0)
    assert s["yaw_flipped"].max() == 1.0  # the opposite-angle behaviour was used
    # no quick rotation: the yaw rate stays within its saturation everywhere
    rate = np.abs(np.diff(np.unwrap(s["yaw"]))) / 0.01
    assert rate.max() <= ControllerConfig().yaw.max_rate * 1.05


def test_aisles_turnarounds_fall_when_the_papers_did(results):
    """Section V: the planned trajectory's two turnarounds were reached at 96 s and 186 s."""
    r = results["aisles"]
    reached = scenarios.turnaround_times(r.scenario.trajectory, r.series)
    assert len(reached) == 2
    assert reached[0] == pytest.approx(96.0, abs=3.0) and reached[1] == pytest.approx(186.0, abs=3.0)
    # where the controller turns the heading reference around (the yaw split of Fig. 8)
    flips = r.series["t"][np.flatnonzero(np.diff(r.series["yaw_flipped"]) != 0) + 1]
    assert len(flips) == 2 and np.allclose(flips, reached, atol=0.5)


def test_cli_writes_summary_series_and_plots(tmp_path, capsys):
    assert main(["sim", "wall", "--out", str(tmp_path), "--quiet"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in (
        "scenario",
        "law",
        "duration_s",
        "d_act_m",
        "d_des_m",
        "d_safe_m",
        "min_obstacle_distance_m",
        "safety_breaches",
        "collisions",
        "stop_distances_m",
        "max_speed_mps",
        "tracking_rmse_m",
        "avoidance_active_s",
        "fallbacks",
        "step_time_p50_ms",
        "step_time_p99_ms",
    ):
        assert key in summary
    header = (tmp_path / "series.csv").read_text().splitlines()[0].split(",")
    assert {
        "t",
        "speed",
        "operator_speed",
        "commanded_speed",
        "clearance_true",
        "yaw",
        "yaw_reference",
    } <= set(header)
    for png in ("speed_distance.png", "yaw.png", "trajectory.png"):
        assert (tmp_path / png).stat().st_size > 10_000
    assert "min_obstacle_distance_m" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["sim", "nowhere"], "unknown scenario 'nowhere'"),
        (["sim", "wall", "--law", "fuzzy"], "unknown speed law 'fuzzy'"),
        (["sim", "wall", "--config", "/nonexistent.toml"], "--config: /nonexistent.toml: no such file"),
        (["sim", "wall", "--trajectory", "/nonexistent.csv"], "--trajectory: /nonexistent.csv: no such file"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(tmp_path, capsys, argv, message):
    assert main([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and "Traceback" not in err


def test_bad_config_value_is_one_line(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[avoidance]\nsafety_distance = -1\n")
    assert main(["sim", "wall", "--config", str(cfg), "--out", str(tmp_path)]) == 2
    assert "c.toml:2: avoidance.safety_distance = -1" in capsys.readouterr().err
