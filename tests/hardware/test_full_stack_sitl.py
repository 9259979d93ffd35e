"""The paper's full stack over MAVLink: ``mpc-teleop sitl`` (plant, IMU, telemeter, stereo camera) and
``mpc-teleop fly --map perceived --state estimated --camera sim://...`` as separate processes on
127.0.0.1, in lockstep; compared with the in-process simulation of the same mission and seed.

The mission is the wall mission's first approach (take-off, full speed into the crates, the stop,
landing), with the default 640x480 rig and one pair every 0.1 s for both the map and the odometry;
the in-process reference runs while the two processes fly.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess

import numpy as np
import pytest

from hardware.sim import scenarios
from hardware.sim.camera import StereoRig
from hardware.sim.runner import SimOptions, Simulation
from mpc_teleop.params import AvoidanceParams, ControllerConfig
from perception.estimator import EstimatorParams
from tests.hardware.net import cli
from tests.hardware.sitl_helpers import free_port_pair, read_csv, with_truth

TELEOP = 16.5  # s: the MAV comes to rest at the crates about 14 s into tele-operation
SCALE = 1.0  # the default 640x480 rig
RATE = 10.0  # Hz: one pair per 0.1 s serves the map and the odometry (half the renders)


#: the single inspection pair faces the wall, so the path ahead is unknown space, which fails closed
#: by default (the MAV waits): counted as free here, what is tested is the stack over MAVLink
UNSEEN_FREE = ControllerConfig(avoidance=AvoidanceParams(unseen_counts_as_free=True))


def start_full_stack(tmp_path, teleop: float, *sitl_extra: str) -> tuple[subprocess.Popen, subprocess.Popen]:
    port = free_port_pair()
    config = tmp_path / "controller.toml"
    config.write_text("[avoidance]\nunseen_counts_as_free = true\n")
    sitl = subprocess.Popen(
        cli("sitl", "--world", "wall", "--onboard", f"udpin:127.0.0.1:{port}", "--gcs", "none", "--lockstep",
            "--lockstep-timeout", "3", "--position-hz", "100", "--exit-after-landing",
            "--camera-port", str(port + 1), "--image-scale", str(SCALE), "--camera-rates", str(RATE), *sitl_extra,
            "--out", str(tmp_path / "sitl")),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    fly = subprocess.Popen(
        cli("fly", "--connect", f"udpout:127.0.0.1:{port}", "--trajectory", "scenario:wall",
            "--operator", "script:wall", "--duration", str(teleop), "--request-mode", "--lockstep",
            "--connect-timeout", "60", "--mode-timeout", "60", "--vo-rate", str(RATE),
            "--map", "perceived", "--state", "estimated", "--camera", f"sim://127.0.0.1:{port + 1}",
            "--config", str(config), "--out", str(tmp_path / "fly")),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    return sitl, fly


def finish(sitl: subprocess.Popen, fly: subprocess.Popen, timeout: float) -> tuple[str, str]:
    try:
        _, fly_err = fly.communicate(timeout=timeout)
        _, sitl_err = sitl.communicate(timeout=60)
    finally:
        for p in (fly, sitl):
            if p.poll() is None:
                p.terminate()
                p.wait(timeout=10)
    return fly_err, sitl_err


@pytest.mark.slow
def test_full_stack_wall_first_approach_matches_in_process(tmp_path):
    sc = scenarios.get("wall")
    cfg = UNSEEN_FREE
    sitl, fly = start_full_stack(tmp_path, TELEOP)
    # the in-process reference, same seed and cameras, while the two processes fly
    opts = SimOptions(
        seed=0, start_on_ground=True, land=True, map="perceived", state="estimated",
        rig=StereoRig().scaled(SCALE), estimator=EstimatorParams(camera_rate_hz=RATE),
    )  # fmt: skip
    ref = Simulation(dataclasses.replace(sc, duration=TELEOP), cfg, opts).run()
    fly_err, sitl_err = finish(sitl, fly, timeout=900)
    assert fly.returncode == 0, fly_err[-3000:]
    summary = json.loads((tmp_path / "fly" / "fly_summary.json").read_text())
    states = [e["to"] for e in summary["events"] if e["accepted"]]
    assert states == ["waiting", "takeoff", "teleop", "landing", "landed"], states
    truth_summary = json.loads((tmp_path / "sitl" / "sitl_summary.json").read_text())
    assert truth_summary["collisions"] == 0
    # no step under d_safe, all flight long (the autopilot's truth at every plant step)
    assert truth_summary["min_obstacle_distance_m"] > cfg.avoidance.safety_distance
    assert truth_summary["counts"]["odometry_in"] > 100  # the estimate reached the autopilot
    assert summary["link"]["malformed"] == 0
    assert summary["estimator"]["vo_frames"] > 100 and summary["perception"]["frames"] > 100

    truth = read_csv(tmp_path / "sitl" / "sitl_series.csv")
    s = with_truth(read_csv(tmp_path / "fly" / "fly_series.csv"), truth, sc.world)
    teleop = np.isfinite(s["teleop_time"])
    ref_teleop = np.isfinite(ref.series["teleop_time"])
    # the stop: where the MAV first comes to rest before the crates, the operator still pushing at
    # full speed; its distance is the median true clearance over the next 0.2 s
    stop, ref_stop = _stop(s, teleop, cfg.timestep), _stop(ref.series, ref_teleop, cfg.timestep)
    assert cfg.avoidance.safety_distance < stop < cfg.avoidance.desired_distance + 0.1, stop
    assert abs(stop - ref_stop) < 0.1, (stop, ref_stop)
    closest = float(np.min(s["clearance_true"][teleop]))
    ref_closest = float(np.min(ref.series["clearance_true"][ref_teleop]))
    assert abs(closest - ref_closest) < 0.1, (closest, ref_closest)


def _stop(s: dict[str, np.ndarray], teleop: np.ndarray, ts: float) -> float:
    """True clearance where the MAV, having flown towards the crates, first comes to rest
    (|speed| < 0.1 m/s) while the operator pushes on (the supervisor may then still move it, e.g.
    back out to d_des, so the end of tele-operation is not the stop)."""
    pushed = np.flatnonzero(teleop & (s["operator_speed"] > 0.5))
    fast = pushed[s["speed"][pushed] > 0.5]
    assert fast.size, "the MAV never flew towards the crates"
    after = pushed[pushed > fast[0]]
    rest = after[np.abs(s["speed"][after]) < 0.1]
    assert rest.size, "the MAV never came to rest before the crates"
    k = int(rest[0])
    return float(np.median(s["clearance_true"][k : k + int(round(0.2 / ts))]))


@pytest.mark.slow
def test_full_stack_camera_loss_stops_and_lands(tmp_path):
    """The camera goes dark during tele-operation (at 16 s of the autopilot's clock, which free-runs
    until fly connects: its start-up took 1-8 s of that clock on a busy machine, so the outage is
    set late enough to fall after the take-off whatever it took): the visual odometry loses track,
    the estimate turns unhealthy, the controller brakes to a stop on it, and after --pose-hold-time
    the MAV lands on the estimate (its dead reckoning and the telemeter)."""
    sitl, fly = start_full_stack(tmp_path, 20.0, "--camera-outage", "16,1000")
    fly_err, sitl_err = finish(sitl, fly, timeout=900)
    summary = json.loads((tmp_path / "fly" / "fly_summary.json").read_text())
    assert fly.returncode == 0, fly_err[-3000:]
    states = [e["to"] for e in summary["events"] if e["accepted"]]
    assert states[-3:] == ["pose_hold", "landing", "landed"], states  # held, then landed on the estimate
    truth_summary = json.loads((tmp_path / "sitl" / "sitl_summary.json").read_text())
    assert truth_summary["collisions"] == 0 and truth_summary["landed"] and not truth_summary["armed"]
    sc = scenarios.get("wall")
    truth = read_csv(tmp_path / "sitl" / "sitl_series.csv")
    s = with_truth(read_csv(tmp_path / "fly" / "fly_series.csv"), truth, sc.world)
    dark = s["t"] >= 16.0
    assert np.any(s["healthy"][~dark] > 0.5) and np.any(s["healthy"][dark] < 0.5)
    assert float(np.max(s["speed"][~dark])) > 0.5  # it flew at speed before the camera went dark
    lost = dark & (s["healthy"] < 0.5)
    hold = s["t"] >= float(s["t"][np.argmax(lost)]) + 1.5
    assert float(np.min(s["speed"][lost & hold])) < 0.1  # braked to a stop before the landing
