"""The ground station's servers against hostile or careless clients, over real loopback sockets:
the WebSocket's Origin allow-list, ids that are not JSON, strict operator-input types, one
controlling page at a time, rosapi's topic_type, and the page server's timeout and backlog."""

from __future__ import annotations

import json
import socket
import time

import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from hardware.gui import LiveOperator
from hardware.gui.rosbridge import origin_allowed
from hardware.gui.station import CONTROL_TOPIC, TAKE_CONTROL_SERVICE
from hardware.telemetry import OPERATOR_TOPIC
from tests.hardware.test_gui_rosbridge import _recv_json, _station


def _ws(port: int, token: str = "", origin: str | None = None):
    url = f"ws://127.0.0.1:{port}/" + (f"?token={token}" if token else "")
    return connect(url, open_timeout=5, origin=origin)  # type: ignore[arg-type]


def _until(ws, pred, timeout: float = 3.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = _recv_json(ws, max(end - time.monotonic(), 0.01))
        if pred(msg):
            return msg
    raise AssertionError("no matching message")


def _call(ws, service: str, args: dict | None = None, call_id: str = "c1") -> dict:
    ws.send(json.dumps({"op": "call_service", "service": service, "args": args or {}, "id": call_id}))
    return _until(ws, lambda m: m.get("op") == "service_response" and m.get("id") == call_id)


def test_origin_rule_by_hand() -> None:
    assert origin_allowed(None, "127.0.0.1:9090", 8080, ())  # not a browser
    assert origin_allowed("http://127.0.0.1:8080", "127.0.0.1:9090", 8080, ())  # the page itself
    assert origin_allowed("http://192.168.1.5:8080", "192.168.1.5:9090", 8080, ())
    assert not origin_allowed("http://127.0.0.1:8081", "127.0.0.1:9090", 8080, ())  # another local port
    assert not origin_allowed("http://evil.example:8080", "127.0.0.1:9090", 8080, ())
    assert not origin_allowed("null", "127.0.0.1:9090", 8080, ())
    assert origin_allowed("http://127.0.0.1:8081", "127.0.0.1:9090", 8080, ("http://127.0.0.1:8081",))
    assert origin_allowed("http://anything:1", "127.0.0.1:9090", 8080, ("*",))


def test_a_page_from_another_origin_cannot_open_the_websocket() -> None:
    station, _ = _station()
    try:
        page = f"http://127.0.0.1:{station.http_port}"
        with _ws(station.ws_port, origin=page) as ws:  # the operator's page
            ws.send(json.dumps({"op": "call_service", "service": "/rosapi/topics", "id": "t"}))
            assert _recv_json(ws)["result"] is True
        for other in (f"http://127.0.0.1:{station.http_port + 1}", "http://localhost.evil:80", "null"):
            with pytest.raises(InvalidStatus) as err:
                _ws(station.ws_port, origin=other)
            assert err.value.response.status_code == 403
        # refused connections take no slot: the operator's page still gets in after many tries
        for _ in range(station.config.max_clients + 4):
            with pytest.raises(InvalidStatus):
                _ws(station.ws_port, origin="http://127.0.0.1:1")
        with _ws(station.ws_port, origin=page) as ws:
            ws.send(json.dumps({"op": "call_service", "service": "/rosapi/topics", "id": "t"}))
            assert _recv_json(ws)["result"] is True
    finally:
        station.stop()
    station, _ = _station(allowed_origins=("http://127.0.0.1:5173",))  # configured: one more origin
    try:
        with _ws(station.ws_port, origin="http://127.0.0.1:5173") as ws:
            ws.send(json.dumps({"op": "call_service", "service": "/rosapi/services", "id": "s"}))
            assert _recv_json(ws)["result"] is True
    finally:
        station.stop()


def test_ids_that_are_not_json_numbers_are_not_echoed() -> None:
    station, _ = _station()
    try:
        with _ws(station.ws_port) as ws:
            ws.send(json.dumps({"op": "set_level", "level": "info"}))
            for raw in (
                '{"op": "nope", "id": NaN}',
                '{"op": "nope", "id": Infinity}',
                '{"op": "nope", "id": {"a": 1}}',
            ):
                ws.send(raw)
                frame = ws.recv(timeout=3)
                msg = json.loads(frame, parse_constant=lambda c: pytest.fail(f"invalid JSON constant {c}"))
                assert msg["op"] == "status" and "id" not in msg
            ws.send('{"op": "call_service", "service": "/nope", "id": NaN}')
            frames = [ws.recv(timeout=3) for _ in range(2)]  # the status and the service_response
            for frame in frames:
                msg = json.loads(frame, parse_constant=lambda c: pytest.fail(f"invalid JSON constant {c}"))
                assert "id" not in msg
            ws.send(json.dumps({"op": "nope", "id": 7.5}))
            assert json.loads(ws.recv(timeout=3))["id"] == 7.5  # a finite number is echoed
    finally:
        station.stop()


def test_operator_input_types_are_strict() -> None:
    op = LiveOperator()
    station, _ = _station(operator=op)
    try:
        with _ws(station.ws_port, token=station.config.token) as ws:
            ws.send(json.dumps({"op": "set_level", "level": "error"}))
            pub = {"op": "publish", "topic": OPERATOR_TOPIC}
            for bad in (
                {"speed": True},
                {"speed": "1"},
                {"speed": [1]},
                {"yaw_rate": False},
                {"speed": 0.5, "yaw_mode": 1},
            ):
                ws.send(json.dumps({**pub, "msg": bad}))
                status = _until(ws, lambda m: m.get("op") == "status")
                assert "bad operator input" in status["msg"], bad
            assert op.received == 0 and op.rejected == 5
            ws.send(json.dumps({**pub, "msg": {"speed": 1, "yaw_rate": 0.0}}))  # a JSON integer is a number
            end = time.monotonic() + 3
            while op.received == 0 and time.monotonic() < end:
                time.sleep(0.02)
            assert op(0.0).speed == 1.0
    finally:
        station.stop()


def test_one_controlling_page_at_a_time_handed_over_explicitly() -> None:
    op = LiveOperator()
    station, _ = _station(operator=op)
    token = station.config.token
    try:
        with (
            _ws(station.ws_port, token=token) as a,
            _ws(station.ws_port, token=token) as b,
            _ws(station.ws_port) as viewer,
        ):
            for ws in (a, b, viewer):
                ws.send(json.dumps({"op": "set_level", "level": "error"}))
                ws.send(json.dumps({"op": "subscribe", "topic": CONTROL_TOPIC}))
                assert _until(ws, lambda m: m.get("topic") == CONTROL_TOPIC)["msg"]["holder"] is None
            got = _call(a, TAKE_CONTROL_SERVICE)
            assert got["result"] is True
            a_id = got["values"]["you"]
            assert got["values"]["holder"] == a_id
            for ws in (b, viewer):  # every page is told who has control
                assert _until(ws, lambda m: m.get("topic") == CONTROL_TOPIC)["msg"]["holder"] == a_id
            # b cannot fly, and cannot take control without saying so
            b.send(json.dumps({"op": "publish", "topic": OPERATOR_TOPIC, "msg": {"speed": 0.9}}))
            assert f"page {a_id} has control" in _until(b, lambda m: m.get("op") == "status")["msg"]
            refused = _call(b, TAKE_CONTROL_SERVICE)
            assert refused["result"] is False and "explicitly" in refused["values"]
            viewer_try = _call(viewer, TAKE_CONTROL_SERVICE)  # no token: no control
            assert viewer_try["result"] is False
            a.send(json.dumps({"op": "publish", "topic": OPERATOR_TOPIC, "msg": {"speed": 0.4}}))
            end = time.monotonic() + 3
            while op.received == 0 and time.monotonic() < end:
                time.sleep(0.02)
            assert op(0.0).speed == pytest.approx(0.4)
            # the explicit take-over
            took = _call(b, TAKE_CONTROL_SERVICE, {"takeover": True}, "c2")
            b_id = took["values"]["you"]
            assert took["result"] is True and took["values"]["holder"] == b_id != a_id
            assert took["values"]["handovers"] == 1
            assert _until(a, lambda m: m.get("topic") == CONTROL_TOPIC and m["msg"]["holder"] == b_id)
            a.send(json.dumps({"op": "publish", "topic": OPERATOR_TOPIC, "msg": {"speed": 0.9}}))
            assert "has control" in _until(a, lambda m: m.get("op") == "status")["msg"]
            assert op(0.0).speed == pytest.approx(0.4)
        # the holder's page closed: control is free again
        with _ws(station.ws_port) as viewer:
            viewer.send(json.dumps({"op": "subscribe", "topic": CONTROL_TOPIC}))
            assert _until(viewer, lambda m: m.get("topic") == CONTROL_TOPIC)["msg"]["holder"] is None
    finally:
        station.stop()


def test_rosapi_topic_type() -> None:
    station, _ = _station()
    try:
        with _ws(station.ws_port) as ws:
            got = _call(ws, "/rosapi/topic_type", {"topic": "/mpc_teleop/telemetry"})
            assert got["result"] is True and got["values"]["type"] == "mpc_teleop/Telemetry"
            assert _call(ws, "/rosapi/topic_type", {"topic": "/nope"}, "c2")["values"]["type"] == ""
    finally:
        station.stop()


def test_page_server_times_out_idle_connections_and_has_a_backlog() -> None:
    station, _ = _station(http_timeout=0.5)
    try:
        assert station.page is not None
        assert station.page.httpd.request_queue_size >= 64
        idle = socket.create_connection(("127.0.0.1", station.http_port), timeout=5)
        idle.sendall(b"GET / HTTP/1.1\r\n")  # never finished
        t0 = time.monotonic()
        assert idle.recv(1024) == b""  # the server closed it
        assert time.monotonic() - t0 < 4.0
        idle.close()
        many = [socket.create_connection(("127.0.0.1", station.http_port), timeout=5) for _ in range(40)]
        for s in many:
            s.sendall(b"GET /config.json HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        replies = [s.recv(64) for s in many]
        assert all(r.startswith(b"HTTP/1.1 200") for r in replies)
        for s in many:
            s.close()
    finally:
        station.stop()
