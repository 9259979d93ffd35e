"""Malformed and hostile client traffic during a mission never stops the server or the mission."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import socket
import threading
import time

import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from hardware.gui import GroundStation, GroundStationConfig, LiveOperator, RealtimePacer
from hardware.sim import scenarios
from hardware.sim.runner import Simulation, TruthField
from hardware.sim.scenarios import field_region
from hardware.telemetry import TELEMETRY_TOPIC
from mpc_teleop.params import ControllerConfig


def _attack(port: int, token: str, errors: list[str]) -> None:
    """Everything a broken or hostile client might send, one connection per kind."""
    url = f"ws://127.0.0.1:{port}/"
    junk = [
        "not json",
        "{",
        "[1, 2, 3]",
        "42",
        '{"no_op": 1}',
        '{"op": 17}',
        '{"op": "frobnicate"}',
        '{"op": "subscribe"}',
        '{"op": "subscribe", "topic": 5}',
        '{"op": "subscribe", "topic": "/mpc_teleop/telemetry", "throttle_rate": -1}',
        '{"op": "subscribe", "topic": "/mpc_teleop/telemetry", "queue_length": "x"}',
        '{"op": "subscribe", "topic": "/mpc_teleop/telemetry", "throttle_rate": 1e400}',
        '{"op": "unsubscribe", "topic": "/never"}',
        '{"op": "publish", "topic": "/mpc_teleop/operator_input", "msg": {"speed": 5}}',
        '{"op": "publish", "topic": "/mpc_teleop/operator_input", "msg": 3}',
        '{"op": "call_service", "service": ["x"]}',
        '{"op": "call_service", "service": "/mpc_teleop/get_mission", "args": 3}',
        '{"op": "auth"}',
        '{"op": "set_level", "level": "loud"}',
        "[" * 5000 + "]" * 5000,  # deep nesting
        '{"op": "advertise", "topic": "' + "x" * 1000 + '"}',
    ]
    try:
        with connect(url, open_timeout=5) as ws:
            ws.send(json.dumps({"op": "set_level", "level": "info"}))
            for j in junk:
                ws.send(j)
            ws.send(b"\x00\x01binary")
            ws.send(json.dumps({"op": "call_service", "service": "/rosapi/topics", "id": "alive"}))
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:  # the same connection still answers
                m = json.loads(ws.recv(timeout=5))
                if m.get("id") == "alive" and m["op"] == "service_response":
                    break
            else:
                errors.append("junk connection stopped answering")
        # a frame over max_frame_bytes closes that connection only
        with connect(url, open_timeout=5, max_size=None) as ws:
            try:
                ws.send("x" * 200_000)
                ws.recv(timeout=3)
                errors.append("huge frame did not close the connection")
            except ConnectionClosed:
                pass
        # a flood: many thousand messages as fast as possible
        with connect(url, open_timeout=5) as ws:
            frame = json.dumps({"op": "subscribe", "topic": "/flood", "id": "f"})
            for _ in range(5000):
                ws.send(frame)
        # a raw TCP client that speaks no WebSocket at all, and one that hangs up mid-handshake
        with socket.create_connection(("127.0.0.1", port), timeout=3) as s:
            s.sendall(b"GARBAGE / HTTP/1.0\r\n\r\n")
            s.recv(100)
        with socket.create_connection(("127.0.0.1", port), timeout=3) as s:
            s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n")
    except Exception as exc:  # noqa: BLE001 - any surprise is a failure of the test
        errors.append(f"attack client: {exc!r}")


def test_hostile_traffic_never_stops_the_server_or_the_mission() -> None:
    sc = dataclasses.replace(scenarios.get("wall"), duration=16.0)
    fld = TruthField(sc.world, field_region(sc.trajectory, sc.world), resolution=0.25)
    cfg = ControllerConfig()
    op = LiveOperator()
    gs_cfg = GroundStationConfig(ws_port=0, http_port=0, max_clients=8, client_queue=8, telemetry_rate_hz=20)
    station = GroundStation(gs_cfg, sc.trajectory, cfg, world=sc.world, operator=op).start()
    port = station.ws_port
    steps: list[float] = []
    sim = Simulation(
        sc,
        cfg,
        field_provider=fld,
        sinks=[station.sink, lambda t, *a: steps.append(t), RealtimePacer(cfg.timestep, speedup=4.0)],
    )
    errors: list[str] = []
    stack = contextlib.ExitStack()

    def client():
        return stack.enter_context(connect(f"ws://127.0.0.1:{port}/", open_timeout=5, close_timeout=0.5))

    try:
        # slow clients: subscribe, then never read (their queues overflow, nobody else waits)
        sleepers = [client() for _ in range(3)]
        for ws in sleepers:
            ws.send(json.dumps({"op": "subscribe", "topic": TELEMETRY_TOPIC}))
        outcome: dict[str, object] = {}
        flying = threading.Thread(target=lambda: outcome.update(result=sim.run()), daemon=True)
        flying.start()  # the mission flies (4x real time) while all of this goes on
        attackers = [
            threading.Thread(target=_attack, args=(port, station.config.token, errors)) for _ in range(2)
        ]
        for a in attackers:
            a.start()
        for a in attackers:
            a.join(30)
        assert not errors, errors
        # too many clients: over max_clients are refused with 503, the others work
        assert flying.is_alive(), "the mission ended before the crowd came: make it longer"
        refused = 0
        for _ in range(12):
            try:
                client()
            except InvalidStatus as exc:
                assert exc.response.status_code == 503
                refused += 1
        assert refused == 12 + len(sleepers) - gs_cfg.max_clients
        flying.join(60)
        stack.close()
        result = outcome["result"]
        assert len(steps) == 1600 and steps[-1] == pytest.approx(15.99)
        assert result.summary["collisions"] == 0
        assert station.server.running
        # a well-behaved client still gets telemetry afterwards
        with connect(f"ws://127.0.0.1:{port}/", open_timeout=5) as ws:
            ws.send(json.dumps({"op": "subscribe", "topic": TELEMETRY_TOPIC}))
            time.sleep(0.1)
            station.server.publish(TELEMETRY_TOPIC, {"t": 99.0})
            m = json.loads(ws.recv(timeout=5))
            assert m["op"] == "publish" and m["msg"]["t"] == 99.0
        s = station.server.stats
        assert s.refused_connections >= refused > 0
        assert s.refused_messages > 100  # junk and flood counted
        # nobody waited for the sleepers: the mission kept its 1600 steps above (whether their queues
        # overflowed as well depends on how much the kernel's socket buffers absorbed)
        assert op.received == 0  # no operator input without the token
    finally:
        stack.close()
        station.stop()


def test_publish_never_blocks_when_the_server_is_gone_or_behind() -> None:
    sc = scenarios.get("wall")
    station = GroundStation(
        GroundStationConfig(ws_port=0, http_port=0, inbox_size=4), sc.trajectory, ControllerConfig()
    )
    # not started: publish drops, returns at once
    assert station.server.publish(TELEMETRY_TOPIC, {"t": 0}) is False
    station.start()
    try:
        # a burst far over the inbox: some are dropped and counted, the caller never waits
        before = station.server.stats.published + station.server.stats.inbox_dropped
        t0 = time.perf_counter()
        results = [station.server.publish(TELEMETRY_TOPIC, {"t": k}) for k in range(20000)]
        elapsed = time.perf_counter() - t0
        assert any(results)
        after = station.server.stats.published + station.server.stats.inbox_dropped
        assert after - before == 20000 and station.server.stats.inbox_dropped > 0
        assert elapsed / 20000 < 1e-3  # loose: far under one control step per call
    finally:
        station.stop()
    assert station.server.publish(TELEMETRY_TOPIC, {"t": 0}) is False
