"""Mission logs: written during a simulated mission, read back with the mcap library."""

from __future__ import annotations

import dataclasses
import json
import math
import socket
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from hardware.logs import CHANNELS, LogError, MissionLog, read_log
from hardware.sim import scenarios
from hardware.sim.runner import SimOptions, Simulation, TruthField
from hardware.sim.scenarios import field_region
from mpc_teleop.operator import OperatorInput, YawMode
from mpc_teleop.params import ControllerConfig


def _fly_logged(path: Path, duration: float = 3.0, options: SimOptions | None = None, **log_kw):
    sc = dataclasses.replace(scenarios.get("wall"), duration=duration)
    cfg = ControllerConfig()
    log = MissionLog(
        path,
        mission={
            "name": "wall",
            "kind": "sim",
            "scenario": "wall",
            "law": cfg.law,
            "seed": 3,
            "duration": duration,
            "config": cfg.to_dict(),
        },
        trajectory=sc.trajectory,
        world=sc.world,
        **log_kw,
    )
    script = sc.operator.at
    sim = Simulation(
        sc,
        cfg,
        options,
        field_provider=TruthField(sc.world, field_region(sc.trajectory, sc.world), resolution=0.3),
        sinks=[log.sink],
        operator=log.record_operator(script),
        listeners=[log.event],
        observers=[log.observe],
    )
    result = sim.run()
    log.close(result.summary, t=duration)
    return sc, result


def test_log_has_the_documented_channels_and_opens_with_mcap(tmp_path: Path) -> None:
    path = tmp_path / "mission.mcap"
    sc, result = _fly_logged(path)
    steps = len(result.series["t"])
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == set(CHANNELS) - {"/phase"}  # an airborne start: nothing outside tele-operation
        counts = summary.statistics.channel_message_counts
        by_topic = {summary.channels[cid].topic: n for cid, n in counts.items()}
        for topic in ("/telemetry", "/operator", "/command", "/mav/pose"):
            assert by_topic[topic] == steps == 300
        for topic in ("/mission", "/trajectory", "/map", "/scene", "/summary"):
            assert by_topic[topic] == 1
        assert by_topic["/events"] == 3  # waiting, takeoff, teleop
        # Foxglove reads JSON with a JSON schema, and its own protobuf types
        assert topics["/telemetry"].message_encoding == "json"
        assert summary.schemas[topics["/telemetry"].schema_id].encoding == "jsonschema"
        assert summary.schemas[topics["/mav/pose"].schema_id].name == "foxglove.PoseInFrame"
        assert summary.schemas[topics["/scene"].schema_id].name == "foxglove.SceneUpdate"
        first = next(reader.iter_messages(topics=["/telemetry"]))[2]
        assert json.loads(first.data)["t"] == 0.0


def test_log_reads_back_what_was_flown(tmp_path: Path) -> None:
    path = tmp_path / "mission.mcap"
    sc, result = _fly_logged(path)
    data = read_log(path)
    assert data.mission["scenario"] == "wall" and data.mission["seed"] == 3
    assert data.summary["dropped"] == 0 and data.summary["errors"] == []
    assert data.summary["summary"]["final_progress"] == pytest.approx(result.summary["final_progress"])
    # telemetry matches the runner's own series (the state estimate, so compare the reference)
    np.testing.assert_allclose(data.series("t"), result.series["t"])
    np.testing.assert_allclose(data.series("speed_filtered"), result.series["commanded_speed"])
    ref = np.array([r["reference_position"] for r in data.telemetry])
    np.testing.assert_allclose(ref[:, 0], result.series["ref_x"])
    # the recorded operator reproduces the script at every step
    op = data.operator_source()
    for t in (0.0, 0.5, 1.0, 1.005, 2.99):
        assert op(t) == sc.operator.at(t)
    assert op(-1.0) == OperatorInput()
    tr = data.rebuild_trajectory()
    np.testing.assert_array_equal(tr.position, sc.trajectory.position)
    assert {o["name"] for o in data.maps[0]["obstacles"]} >= {"crates", "inspection_wall"}
    assert data.channels["/mav/pose"] == 300


def test_operator_source_keeps_non_finite_inputs(tmp_path: Path) -> None:
    """A NaN the operator sent is logged as null and replayed as NaN (the controller rejects it
    the same way both times)."""
    sc = scenarios.get("wall")
    log = MissionLog(tmp_path / "x.mcap", mission={"name": "x"}, trajectory=sc.trajectory)
    src = log.record_operator(
        lambda t: OperatorInput(float("nan") if t < 0.5 else 0.4, 0.0, YawMode.RELATIVE)
    )
    src(0.0)
    src(1.0)
    log.close()
    op = read_log(tmp_path / "x.mcap").operator_source()
    assert math.isnan(op(0.2).speed) and op(0.2).yaw_mode == YawMode.RELATIVE
    assert op(1.5).speed == 0.4


def test_bad_logs_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="no mission log"):
        read_log(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(LogError, match="not a readable MCAP"):
        read_log(junk)


def test_live_foxglove_server(tmp_path: Path) -> None:
    from websockets.sync.client import connect

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sc = scenarios.get("wall")
    log = MissionLog(
        tmp_path / "live.mcap", mission={"name": "live"}, trajectory=sc.trajectory, foxglove_port=port
    )
    try:
        with connect(f"ws://127.0.0.1:{port}/", subprotocols=["foxglove.sdk.v1"], open_timeout=5) as ws:
            seen = set()
            for _ in range(20):
                m = ws.recv(timeout=5)
                if isinstance(m, str):
                    msg = json.loads(m)
                    seen.add(msg["op"])
                    if msg["op"] == "advertise":
                        topics = {c["topic"] for c in msg["channels"]}
                        assert {"/telemetry", "/operator", "/mav/pose"} <= topics
                        break
            assert "serverInfo" in seen and "advertise" in seen
    finally:
        log.close()


def test_log_records_take_off_landing_and_every_event(tmp_path: Path) -> None:
    path = tmp_path / "mission.mcap"
    _, result = _fly_logged(path, 1.0, SimOptions(start_on_ground=True, land=True))
    data = read_log(path)
    assert [e["to"] for e in data.events] == ["waiting", "takeoff", "teleop", "landing", "landed"]
    assert data.events[2]["t"] == pytest.approx(result.summary["takeoff_s"])
    phases = {p["state"] for p in data.phases}
    assert phases == {"takeoff", "landing", "landed"}
    teleop = int(np.sum(np.isfinite(result.series["teleop_time"])))
    assert len(data.phases) + teleop == len(result.series["t"])
    assert data.channels["/mav/pose"] == data.channels["/command"] == len(result.series["t"])
    assert data.phases[0]["height"] == pytest.approx(0.1, abs=0.03)  # on its gear, on the telemeter
