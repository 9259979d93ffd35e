"""Ground-station pieces without sockets: configuration, telemetry content, live operator, pacing."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware.gui import GroundStationConfig, GroundStationError, LiveOperator, RealtimePacer, is_loopback
from hardware.gui.rosbridge import encode
from hardware.sim import scenarios
from hardware.telemetry import TELEMETRY_FIELDS, footprints, mission_message, telemetry_message
from mpc_teleop.controller import Controller
from mpc_teleop.field import EmptyField
from mpc_teleop.operator import OperatorInput, YawMode
from mpc_teleop.params import ControllerConfig
from mpc_teleop.state import VehicleState


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_config_validation_and_lan_rules() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.10")
    cfg = GroundStationConfig()
    assert not cfg.on_lan and not cfg.read_needs_token
    assert GroundStationConfig(host="0.0.0.0").read_needs_token
    assert GroundStationConfig(token_for_read=True).read_needs_token
    assert len(cfg.with_token().token) >= 12 and cfg.with_token().token != cfg.with_token().token
    assert GroundStationConfig(token="abcdefgh").with_token().token == "abcdefgh"
    with pytest.raises(GroundStationError, match="telemetry_rate_hz"):
        GroundStationConfig(telemetry_rate_hz=0.0)
    with pytest.raises(GroundStationError, match="ws_port"):
        GroundStationConfig(ws_port=70000)
    with pytest.raises(GroundStationError, match="token"):
        GroundStationConfig(token="short")


def test_live_operator_deadman_and_validation() -> None:
    clock = Clock()
    op = LiveOperator(deadman_timeout=0.5, clock=clock)
    assert op(0.0) == OperatorInput(0.0, 0.0, YawMode.ABSOLUTE)  # nothing received: stop
    op.receive({"speed": 0.8, "yaw_rate": -0.2, "yaw_mode": "relative"})
    assert op(1.0) == OperatorInput(0.8, -0.2, YawMode.RELATIVE)
    clock.now += 0.49
    assert op(1.0).speed == 0.8
    clock.now += 0.02  # 0.51 s without input: link lost, stop, mode kept
    assert op(1.0) == OperatorInput(0.0, 0.0, YawMode.RELATIVE)
    for bad in (
        {"speed": "x"},
        {"speed": float("nan")},
        {"yaw_rate": float("inf")},
        {"yaw_mode": "sideways"},
    ):
        with pytest.raises(ValueError, match="bad operator input"):
            op.receive(bad)
    assert op.rejected == 4 and op.received == 1


def test_realtime_pacer_paces_the_loop() -> None:
    pacer = RealtimePacer(0.01, speedup=1.0)
    t0 = time.perf_counter()
    for k in range(20):
        pacer(k * 0.01, None, None, None)
    # 20 steps of 10 ms end no earlier than 200 ms after the first began (a lower bound only)
    assert time.perf_counter() - t0 >= 0.19


def _step(speed: float = 1.0, steps: int = 150):
    sc = scenarios.get("wall")
    cfg = ControllerConfig()
    ctl = Controller(sc.trajectory, cfg)
    p0 = sc.trajectory.position[0]
    out = None
    state = None
    for k in range(steps):
        # the MAV flies the reference exactly, at 0.5 m/s east
        state = VehicleState(k * 0.01, p0 + np.array([0.005 * k, 0, 0]), np.array([0.5, 0.0, 0.0]), yaw=0.3)
        out = ctl.step(state, OperatorInput(speed), EmptyField(), now=k * 0.01)
    return sc, state, out


def test_telemetry_message_fields_and_values() -> None:
    sc, state, out = _step()
    d = out.diagnostics
    m = telemetry_message(1.49, state, d, out.command, sc.trajectory, seq=7, fallbacks=2, operator_link=0.1)
    assert list(m) == list(TELEMETRY_FIELDS)
    # the wall path starts straight east: the speed along the path is v_x
    assert m["speed_real"] == pytest.approx(0.5, abs=1e-6)
    assert m["speed_operator"] == 1.0 and m["speed_filtered"] == pytest.approx(d.speed)
    assert m["progress"] == pytest.approx(d.index / sc.trajectory.n)
    assert m["yaw"] == 0.3 and m["seq"] == 7 and m["fallbacks"] == 2 and m["operator_link"] == 0.1
    # no obstacle in an empty field: nothing ahead, the last feasible point is the trajectory's end
    assert m["obstacle_ahead"] is False and m["obstacle_distance"] is None and m["obstacle_point"] is None
    assert m["last_feasible"] == pytest.approx(list(sc.trajectory.position[-1]))
    assert m["clearance"] is None or math.isfinite(m["clearance"])
    text = encode({"op": "publish", "msg": m})
    assert "NaN" not in text and "Infinity" not in text


@settings(derandomize=True, max_examples=60, deadline=None)
@given(
    st.dictionaries(
        st.text(max_size=5),
        st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.lists(st.floats(), max_size=4)),
        max_size=6,
    )
)
def test_encode_is_strict_json_for_any_floats(obj) -> None:
    import json

    text = encode(obj)
    back = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    for k, v in obj.items():
        if isinstance(v, float):
            assert back[k] == (v if math.isfinite(v) else None)


def test_mission_message_decimates_and_draws_footprints() -> None:
    sc = scenarios.get("wall")
    m = mission_message(
        "wall", sc.trajectory, ControllerConfig(), world=sc.world, interactive=True, max_points=100
    )
    assert len(m["path"]) <= 102
    assert m["path"][0] == pytest.approx(list(sc.trajectory.position[0]), abs=1e-3)
    assert m["path"][-1] == pytest.approx(list(sc.trajectory.position[-1]), abs=1e-3)
    assert (m["d_safe"], m["d_des"], m["d_act"]) == (0.6, 1.2, 3.0) and m["interactive"]
    fp = {f["name"]: f for f in footprints(sc.world)}
    assert "floor" not in fp and "ceiling" not in fp
    assert fp["crates"] == {
        "kind": "box",
        "name": "crates",
        "min": [16.0, 5.2],
        "max": [17.0, 7.6],
        "z": [0.0, 3.0],
    }
    assert fp["pillar"]["kind"] == "cylinder" and fp["pillar"]["center"] == [19.0, 32.0]
    assert fp["pillar"]["radius"] == 0.4
