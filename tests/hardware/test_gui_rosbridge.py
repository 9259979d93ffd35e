"""The rosbridge server over real loopback sockets: roslibpy (the reference client) and raw
websockets frames."""

from __future__ import annotations

import dataclasses
import functools
import json
import threading
import time

import pytest
import roslibpy
from websockets.sync.client import connect

from hardware.gui import GroundStation, GroundStationConfig, LiveOperator, RealtimePacer
from hardware.sim import scenarios
from hardware.sim.runner import Simulation, TruthField
from hardware.sim.scenarios import field_region
from hardware.telemetry import TELEMETRY_FIELDS, TELEMETRY_TOPIC
from mpc_teleop.params import ControllerConfig

RATE = 20.0


@functools.cache
def _wall():
    """The wall mission and a coarse ground-truth map of it (built once: the EDT is the slow part)."""
    sc = scenarios.get("wall")
    return sc, TruthField(sc.world, field_region(sc.trajectory, sc.world), resolution=0.25)


def _station(operator=None, **kw) -> tuple[GroundStation, object]:
    sc = dataclasses.replace(_wall()[0], duration=kw.pop("duration", 4.0))
    cfg = GroundStationConfig(ws_port=0, http_port=0, telemetry_rate_hz=kw.pop("rate", RATE), **kw)
    st = GroundStation(cfg, sc.trajectory, ControllerConfig(), name="wall", world=sc.world, operator=operator)
    return st.start(), sc


def _fly(scenario, station, speedup: float = 1.0, operator=None) -> threading.Thread:
    cfg = ControllerConfig()
    sim = Simulation(
        scenario,
        cfg,
        field_provider=_wall()[1],
        sinks=[station.sink, RealtimePacer(cfg.timestep, speedup)],
        operator=operator,
    )
    th = threading.Thread(target=sim.run, daemon=True)
    th.start()
    return th


def _publish(station: GroundStation, seconds: float, rate: float = RATE) -> threading.Thread:
    """Publish numbered telemetry-like messages at ``rate`` for ``seconds`` (no mission needed)."""

    def run() -> None:
        for k in range(int(seconds * rate)):
            station.server.publish(TELEMETRY_TOPIC, {"t": k / rate, "seq": k})
            time.sleep(1.0 / rate)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def _ros(port: int) -> roslibpy.Ros:
    ros = roslibpy.Ros("127.0.0.1", port, transport="asyncio")
    ros.run(timeout=10)
    return ros


def _ws(port: int, token: str = ""):
    url = f"ws://127.0.0.1:{port}/" + (f"?token={token}" if token else "")
    return connect(url, open_timeout=5, max_size=None)


def _recv_json(ws, timeout: float = 3.0) -> dict:
    return json.loads(ws.recv(timeout=timeout))


def _recv_op(ws, op: str, timeout: float = 3.0) -> dict:
    end = time.monotonic() + timeout
    while True:
        m = _recv_json(ws, max(end - time.monotonic(), 0.01))
        if m.get("op") == op:
            return m


def _recv_status(ws, text: str, timeout: float = 3.0) -> dict:
    """The next status message containing ``text`` (earlier ones are skipped)."""
    end = time.monotonic() + timeout
    while True:
        m = _recv_op(ws, "status", max(end - time.monotonic(), 0.01))
        if text in m["msg"]:
            return m


def test_roslibpy_receives_telemetry_at_the_configured_rate_with_the_documented_fields() -> None:
    station, sc = _station(duration=3.0)
    got: list[tuple[float, dict]] = []
    ros = _ros(station.ws_port)
    try:
        topic = roslibpy.Topic(ros, TELEMETRY_TOPIC, "mpc_teleop/Telemetry")
        topic.subscribe(lambda m: got.append((time.monotonic(), m)))
        time.sleep(0.3)
        th = _fly(sc, station)
        th.join(30)
        time.sleep(0.3)
    finally:
        ros.terminate()
        station.stop()
    assert len(got) > 10
    msgs = [m for _, m in got]
    assert set(msgs[0]) == set(TELEMETRY_FIELDS)
    # mission time between messages: exactly the period (100 Hz steps, 20 Hz telemetry)
    dt = [b["t"] - a["t"] for a, b in zip(msgs, msgs[1:], strict=False)]
    assert dt == pytest.approx([1.0 / RATE] * len(dt), abs=1e-6)
    assert [m["seq"] for m in msgs] == list(range(msgs[0]["seq"], msgs[0]["seq"] + len(msgs)))
    # nothing lost: the whole 3 s mission at 20 Hz reached the client
    assert len(msgs) == pytest.approx(3.0 * RATE, abs=2)
    # wall-clock rate, loosely (a shared machine): between half and twice the configured rate
    span = got[-1][0] - got[0][0]
    assert 0.5 * RATE < (len(got) - 1) / span < 2.0 * RATE
    m = msgs[-1]
    assert (
        len(m["position"]) == 3
        and m["law"] in ("analytic", "mpc")
        and m["status"]
        in (
            "free",
            "braking",
            "hold",
        )
    )
    assert m["length"] == pytest.approx(sc.trajectory.length)
    assert 0.0 <= m["progress"] <= 1.0


def test_roslibpy_services_topics_and_latched_mission() -> None:
    station, sc = _station()
    ros = _ros(station.ws_port)
    try:
        topics = ros.get_topics()
        assert TELEMETRY_TOPIC in topics and "/mpc_teleop/mission" in topics
        mission = roslibpy.Service(ros, "/mpc_teleop/get_mission", "mpc_teleop/Mission").call(
            roslibpy.ServiceRequest({}), timeout=5
        )
        assert mission["name"] == "wall" and mission["d_des"] == 1.2
        assert len(mission["path"]) <= 801
        assert mission["path"][0] == pytest.approx(list(sc.trajectory.position[0]), abs=1e-3)
        names = {o["name"] for o in mission["obstacles"]}
        assert "crates" in names and "floor" not in names
        latched: list[dict] = []
        roslibpy.Topic(ros, "/mpc_teleop/mission", "mpc_teleop/Mission").subscribe(latched.append)
        end = time.monotonic() + 5
        while not latched and time.monotonic() < end:
            time.sleep(0.05)
        assert latched and latched[0]["name"] == "wall"
        bad = roslibpy.Service(ros, "/no/such/service", "x")
        with pytest.raises(Exception):  # noqa: B017 - roslibpy raises its own error types
            bad.call(roslibpy.ServiceRequest({}), timeout=5)
    finally:
        ros.terminate()
        station.stop()


def test_throttle_rate_spaces_messages_and_unsubscribe_stops_them() -> None:
    station, _ = _station()
    with _ws(station.ws_port) as ws:
        ws.send(json.dumps({"op": "subscribe", "topic": TELEMETRY_TOPIC, "id": "a", "throttle_rate": 200}))
        th = _publish(station, 2.5)
        stamps = []
        for _ in range(6):
            m = _recv_op(ws, "publish", 5)
            stamps.append((time.monotonic(), m["msg"]["t"]))
        # throttle_rate is a minimum spacing of wall time; mission time follows it
        gaps = [b[1] - a[1] for a, b in zip(stamps, stamps[1:], strict=False)]
        assert min(gaps) >= 0.2 - 1e-6
        ws.send(json.dumps({"op": "unsubscribe", "topic": TELEMETRY_TOPIC, "id": "a"}))
        time.sleep(0.3)
        while True:  # drain what was in flight
            try:
                ws.recv(timeout=0.3)
            except TimeoutError:
                break
        with pytest.raises(TimeoutError):
            ws.recv(timeout=0.6)
        th.join(30)
    station.stop()


def test_queue_length_keeps_messages_while_throttled() -> None:
    """throttle 300 ms with a queue of 2: the queue is flushed one message per 300 ms, so the
    client still gets messages spaced by the throttle, and several of them."""
    station, _ = _station()
    with _ws(station.ws_port) as ws:
        ws.send(
            json.dumps(
                {
                    "op": "subscribe",
                    "topic": TELEMETRY_TOPIC,
                    "id": "q",
                    "throttle_rate": 300,
                    "queue_length": 2,
                }
            )
        )
        th = _publish(station, 2.0)
        wall = []
        for _ in range(5):
            _recv_op(ws, "publish", 5)
            wall.append(time.monotonic())
        assert min(b - a for a, b in zip(wall, wall[1:], strict=False)) >= 0.3 - 0.03
        th.join(30)
    station.stop()


def test_operator_input_needs_the_token() -> None:
    op = LiveOperator()
    station, _ = _station(operator=op)
    token = station.config.token
    msg = {"op": "publish", "topic": "/mpc_teleop/operator_input", "msg": {"speed": 0.7, "yaw_rate": 0.1}}
    try:
        with _ws(station.ws_port) as ws:
            ws.send(json.dumps({"op": "set_level", "level": "error"}))
            ws.send(json.dumps(msg))
            status = _recv_op(ws, "status")
            assert status["level"] == "error" and "token" in status["msg"]
            assert op.received == 0 and op(0.0).speed == 0.0
            ws.send(json.dumps({"op": "auth", "mac": "wrong-token-123"}))
            ws.send(json.dumps(msg))
            time.sleep(0.2)
            assert op.received == 0
            ws.send(json.dumps({"op": "auth", "mac": token}))
            ws.send(json.dumps(msg))
            end = time.monotonic() + 3
            while op.received == 0 and time.monotonic() < end:
                time.sleep(0.02)
            assert op(0.0).speed == pytest.approx(0.7)
            # a bad value is refused and the last good input stays
            ws.send(json.dumps({**msg, "msg": {"speed": "fast"}}))
            assert _recv_status(ws, "bad operator input")["level"] == "error"
            assert op(0.0).speed == pytest.approx(0.7)
        with _ws(station.ws_port, token=token) as ws:  # the token in the URL works too
            ws.send(json.dumps({**msg, "msg": {"speed": -0.3}}))
            end = time.monotonic() + 3
            while op.received < 2 and time.monotonic() < end:
                time.sleep(0.02)
            assert op(0.0).speed == pytest.approx(-0.3)
        # the ground station's own topics cannot be published by a client, even with the token
        with _ws(station.ws_port, token=token) as ws:
            ws.send(json.dumps({"op": "set_level", "level": "error"}))
            ws.send(json.dumps({"op": "publish", "topic": TELEMETRY_TOPIC, "msg": {"t": 0}}))
            assert _recv_status(ws, "published by the ground station")["level"] == "error"
    finally:
        station.stop()


def test_reading_needs_the_token_when_configured_for_the_lan() -> None:
    station, sc = _station(token_for_read=True)
    try:
        with _ws(station.ws_port) as ws:
            ws.send(json.dumps({"op": "call_service", "service": "/mpc_teleop/get_mission", "id": "1"}))
            r = _recv_op(ws, "service_response")
            assert r["result"] is False and "token" in r["values"]
            ws.send(json.dumps({"op": "subscribe", "topic": "/mpc_teleop/mission"}))
            with pytest.raises(TimeoutError):
                _recv_op(ws, "publish", 0.5)
        with _ws(station.ws_port, token=station.config.token) as ws:
            ws.send(json.dumps({"op": "subscribe", "topic": "/mpc_teleop/mission"}))
            assert _recv_op(ws, "publish")["msg"]["name"] == "wall"
    finally:
        station.stop()


def test_client_to_client_publish_and_advertise() -> None:
    station, _ = _station()
    token = station.config.token
    try:
        with _ws(station.ws_port, token) as pub, _ws(station.ws_port) as sub:
            sub.send(json.dumps({"op": "subscribe", "topic": "/chatter"}))
            time.sleep(0.2)
            pub.send(json.dumps({"op": "advertise", "topic": "/chatter", "type": "std_msgs/String"}))
            pub.send(json.dumps({"op": "publish", "topic": "/chatter", "msg": {"data": "hi"}}))
            m = _recv_op(sub, "publish")
            assert m["topic"] == "/chatter" and m["msg"] == {"data": "hi"}
            pub.send(json.dumps({"op": "unadvertise", "topic": "/chatter"}))
            pub.send(json.dumps({"op": "call_service", "service": "/rosapi/topics", "id": 7}))
            r = _recv_op(pub, "service_response")
            assert r["id"] == 7 and r["result"] is True and "/chatter" in r["values"]["topics"]
    finally:
        station.stop()
