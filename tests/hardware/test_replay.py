"""``mpc-teleop replay``: re-flies the operator inputs of a log written by ``mpc-teleop sim``."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from hardware.cli import main
from hardware.commands.replay import replay
from hardware.logs import LogError, MissionLog
from hardware.sim import scenarios
from hardware.sim.runner import Simulation, TruthField
from hardware.sim.scenarios import field_region
from mpc_teleop.laws import available_laws
from mpc_teleop.operator import OperatorInput
from mpc_teleop.params import ControllerConfig


def test_replay_of_a_sim_log_reproduces_it_with_the_same_law(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    assert (
        main(
            [
                "sim",
                "wall",
                "--law",
                "analytic",
                "--out",
                str(out),
                "--no-plots",
                "--quiet",
                "--duration",
                "8",
            ]
        )
        == 0
    )
    log = out / "mission.mcap"
    assert log.is_file()
    laws = ["analytic"] + (["mpc"] if "mpc" in available_laws() else [])
    for law in laws:
        assert main(["replay", str(log), "--law", law, "--out", str(tmp_path / law), "--quiet"]) == 0
        both = json.loads((tmp_path / law / "replay.json").read_text())
        assert both["replayed"]["law"] == law and both["recorded"]["law"] == "analytic"
        assert (tmp_path / law / "replay.png").stat().st_size > 20000
        if law == "analytic":  # same inputs, law, world and seed: the same flight
            for key in ("min_obstacle_distance_m", "final_progress", "avoidance_active_s", "tracking_rmse_m"):
                assert both["replayed"][key] == pytest.approx(both["recorded"][key], rel=1e-9), key
        else:
            assert both["replayed"]["collisions"] == 0
    table = capsys.readouterr().out
    assert "| min obstacle distance, m |" in table
    # a user error is one line and status 2
    assert main(["replay", str(log), "--law", "nonsense", "--out", str(tmp_path / "x")]) == 2
    assert "unknown speed law" in capsys.readouterr().err


def test_replay_flies_the_recorded_inputs_not_the_script(tmp_path: Path) -> None:
    sc = dataclasses.replace(scenarios.get("wall"), duration=4.0)
    cfg = ControllerConfig(law="analytic")
    fld = TruthField(sc.world, field_region(sc.trajectory, sc.world), resolution=0.3)
    log = MissionLog(
        tmp_path / "m.mcap",
        mission={
            "name": "wall",
            "scenario": "wall",
            "law": "analytic",
            "seed": 1,
            "duration": 4.0,
            "config": cfg.to_dict(),
        },
        trajectory=sc.trajectory,
        world=sc.world,
    )
    # a person who pushes at half speed, then backs off (not the wall script)
    person = log.record_operator(lambda t: OperatorInput(0.5 if t < 2.0 else -0.2))
    first = Simulation(sc, cfg, field_provider=fld, sinks=[log.sink], operator=person).run()
    log.close(first.summary, t=4.0)
    data, again = replay(tmp_path / "m.mcap", "analytic", field_provider=fld)
    ops = again.series["operator_speed"]
    assert np.all(ops[again.series["t"] < 2.0] == 0.5) and np.all(ops[again.series["t"] >= 2.0] == -0.2)
    np.testing.assert_allclose(again.series["x"], first.series["x"])
    assert len(data.operator) == 400


def test_replay_refuses_logs_it_cannot_fly(tmp_path: Path) -> None:
    sc = scenarios.get("wall")
    log = MissionLog(tmp_path / "fly.mcap", mission={"name": "fly", "kind": "fly"}, trajectory=sc.trajectory)
    log.close()
    with pytest.raises(LogError, match="names no simulated world"):
        replay(tmp_path / "fly.mcap", "analytic")
