"""``mpc-teleop sitl`` and ``mpc-teleop fly`` as separate processes on 127.0.0.1: the wall mission over
MAVLink, compared with the in-process simulation; and the runner refusing to start in the wrong mode.

The mission is shortened to its first approach (22 s of tele-operation: full speed into the crates,
the stop, the start of the reversal) and flown in lockstep so it runs faster than real time.
Tolerance against :class:`hardware.sim.runner.Simulation`: 0.05 m on the stop distance and the
closest approach, 0.01 on the final progress.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import time

import numpy as np
import pytest

from hardware.logs import read_log
from hardware.sim import scenarios
from hardware.sim.runner import SimOptions, Simulation, stop_distances
from mpc_teleop.params import ControllerConfig
from tests.hardware.net import cli, free_port
from tests.hardware.sitl_helpers import read_csv, with_truth

TELEOP = 22.0


@pytest.mark.slow
def test_wall_mission_over_mavlink(tmp_path):
    port = free_port()
    sitl = subprocess.Popen(
        cli("sitl", "--world", "wall", "--onboard", f"udpin:127.0.0.1:{port}", "--gcs", "none", "--lockstep",
            "--position-hz", "100", "--exit-after-landing", "--out", str(tmp_path / "sitl")),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        fly = subprocess.run(
            cli("fly", "--connect", f"udpout:127.0.0.1:{port}", "--autopilot", "px4", "--trajectory",
                "scenario:wall", "--map", "scenario:wall", "--operator", "script:wall", "--duration", str(TELEOP),
                "--request-mode", "--lockstep", "--out", str(tmp_path / "fly")),
            capture_output=True, text=True, timeout=150,
        )  # fmt: skip
        sitl.wait(timeout=30)
    finally:
        if sitl.poll() is None:
            sitl.terminate()
            sitl.wait(timeout=10)
    assert fly.returncode == 0, fly.stderr
    summary = json.loads((tmp_path / "fly" / "fly_summary.json").read_text())
    assert summary["final_state"] == "landed"
    states = [e["to"] for e in summary["events"] if e["accepted"]]
    assert states == ["waiting", "takeoff", "teleop", "landing", "landed"]
    log = read_log(tmp_path / "fly" / "mission.mcap")  # the same MCAP layout as sim's
    assert log.mission["kind"] == "fly" and [e["to"] for e in log.events if e["accepted"]] == states
    assert log.channels["/telemetry"] == summary["teleop_steps"] and {p["state"] for p in log.phases} >= {
        "takeoff",
        "landing",
    }
    truth = json.loads((tmp_path / "sitl" / "sitl_summary.json").read_text())
    cfg = ControllerConfig()
    assert truth["collisions"] == 0
    assert truth["min_obstacle_distance_m"] > cfg.avoidance.safety_distance  # no breach, all flight long
    assert summary["link"]["malformed"] == 0 and summary["link"]["rejected_signature"] == 0

    sc = scenarios.get("wall")
    s = with_truth(
        read_csv(tmp_path / "fly" / "fly_series.csv"),
        read_csv(tmp_path / "sitl" / "sitl_series.csv"),
        sc.world,
    )
    teleop = np.isfinite(s["teleop_time"])
    s = {k: v[teleop] for k, v in s.items()}
    stops = stop_distances(s, cfg.timestep)

    ref = Simulation(dataclasses.replace(sc, duration=TELEOP), cfg, SimOptions()).run()
    ref_stops = ref.summary["stop_distances_m"]
    assert len(stops) == len(ref_stops) >= 1
    # the MAV stops before the obstacle, between d_safe and about d_des, as in-process
    for got, want in zip(stops, ref_stops, strict=True):
        assert cfg.avoidance.safety_distance < got < cfg.avoidance.desired_distance + 0.1
        assert abs(got - want) < 0.05
    assert abs(float(np.min(s["clearance_true"])) - ref.summary["min_obstacle_distance_m"]) < 0.05
    assert abs(s["progress"][-1] - ref.summary["final_progress"]) < 0.01
    assert np.any(s["avoidance_active"] > 0)


def fly_against_sitl(*fly_args: str) -> subprocess.CompletedProcess:
    """Start a simulated autopilot (wall world, no ground station), run `fly` against it, stop it."""
    port = free_port()
    sitl = subprocess.Popen(
        cli("sitl", "--world", "wall", "--onboard", f"udpin:127.0.0.1:{port}", "--gcs", "none"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        time.sleep(0.5)
        return subprocess.run(
            cli("fly", "--connect", f"udpout:127.0.0.1:{port}", "--trajectory", "scenario:wall", *fly_args),
            capture_output=True, text=True, timeout=90,
        )  # fmt: skip
    finally:
        sitl.terminate()
        sitl.wait(timeout=10)


def test_runner_refuses_to_start_outside_offboard(tmp_path):
    fly = fly_against_sitl("--operator", "manual", "--mode-timeout", "1.5", "--out", str(tmp_path))
    assert fly.returncode == 2
    assert "refused to start" in fly.stderr
    assert "disarmed in mode POSCTL" in fly.stderr and "OFFBOARD" in fly.stderr
    assert "Traceback" not in fly.stderr
    summary = json.loads((tmp_path / "fly_summary.json").read_text())
    assert summary["final_state"] == "aborted" and summary["link_counts"]["setpoints"] > 0


def test_runner_refuses_the_wrong_autopilot():
    fly = fly_against_sitl("--autopilot", "ardupilot", "--mode-timeout", "1")
    assert fly.returncode == 2
    assert "reports PX4, but --autopilot ardupilot" in fly.stderr
