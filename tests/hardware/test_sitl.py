"""The simulated autopilot as a MAVLink client sees it, over loopback with pymavlink: PX4's roles
(it sends, clients listen), rates per link, modes that do what they say, arming rules, a falling
disarmed vehicle, offboard setpoints of every kind, the standard telemetry, the parameter protocol,
collisions, and signing that a forged frame cannot lock out."""

from __future__ import annotations

import math
import socket
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest

from hardware.mavlink import messages as m
from hardware.mavlink.autopilot_params import ParamType, decode_value
from hardware.mavlink.connection import Link
from hardware.mavlink.signing import SigningConfig, key_from_passphrase
from hardware.mavlink.sitl import SimulatedAutopilot, SitlParams
from hardware.sim import scenarios
from mpc_teleop.state import AttitudeCommand
from tests.hardware.net import free_port

START = np.array([5.0, 6.3, 0.0])  # the wall world's start, on the floor; the inspection wall is 1.75 m south
AIR = START + np.array([0.0, 0.0, 1.5])  # spawned flying there


class Client:
    """A MAVLink client that listens (``udpin``), as MAVSDK and QGroundControl do."""

    def __init__(self, system: int, component: int, signing: SigningConfig | None = None) -> None:
        self.port = free_port()
        self.link = Link(f"udpin:127.0.0.1:{self.port}", system, component, signing)
        self.got: list[Any] = []

    def pump(self, seconds: float) -> list[Any]:
        out: list[Any] = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            out += self.link.poll(0.02)
        self.got += out
        return out

    def wait(self, pred: Callable[[Any], bool], timeout: float = 5.0, seen: bool = False) -> Any:
        """The next message for which ``pred`` holds (``seen``: or one already received)."""
        if seen:
            for msg in self.got:
                if pred(msg):
                    return msg
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            batch = self.link.poll(0.02)
            self.got += batch  # all of it: what follows the match is waited for next
            match = next((msg for msg in batch if pred(msg)), None)
            if match is not None:
                return match
        raise AssertionError("no matching message")

    def command(self, command: int, *params: float, timeout: float = 3.0) -> Any:
        ps = (list(params) + [0.0] * 7)[:7]
        while batch := self.link.poll(0.0):  # a full socket buffer would drop the ACK
            self.got += batch
        self.link.send(lambda mav: mav.command_long_encode(1, 1, command, 0, *ps))
        return self.wait(lambda x: x.get_type() == "COMMAND_ACK" and x.command == command, timeout)

    def set_mode(self, main: str, sub: str | None = None) -> int:
        custom = m.px4_custom_mode(main, sub)
        main_id, sub_id = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
        return int(self.command(m.CMD_DO_SET_MODE, 1, main_id, sub_id).result)

    def heartbeat(self) -> None:
        self.link.send(lambda mav: mav.heartbeat_encode(6, 8, 0, 0, 4))


@contextmanager
def autopilot(
    params: SitlParams | None = None, signing: SigningConfig | None = None, start: np.ndarray = START
) -> Iterator[tuple[SimulatedAutopilot, Client, Client]]:
    """The wall world's autopilot in a thread, sending to an onboard and a ground-station client."""
    onboard, gcs = Client(1, 191, signing), Client(255, 190, signing)
    ap_on = Link(f"udpout:127.0.0.1:{onboard.port}", 1, 1, signing)
    ap_gcs = Link(f"udpout:127.0.0.1:{gcs.port}", 1, 1, signing)
    sc = scenarios.get("wall")
    ap = SimulatedAutopilot(sc.world, start, 0.0, ap_on, ap_gcs, params)
    thread = threading.Thread(target=ap.run, daemon=True)
    thread.start()
    try:
        for client in (onboard, gcs):  # a udpin client learns its peer from what it hears
            client.wait(lambda x: x.get_type() == "HEARTBEAT")
        yield ap, onboard, gcs
    finally:
        ap.stop = True
        thread.join(timeout=5)
        for link in (ap_on, ap_gcs, onboard.link, gcs.link):
            link.close()


def rates(msgs: list[Any], seconds: float) -> Counter[str]:
    return Counter({k: v / seconds for k, v in Counter(x.get_type() for x in msgs).items()})


def stream_setpoints(link: Link, build: Callable[[Any], Any], seconds: float, hz: float = 50.0) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.send(build)
        time.sleep(1.0 / hz)


def until(pred: Callable[[], bool], timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return False


def test_px4_roles_and_rates_per_link() -> None:
    with autopilot() as (ap, onboard, gcs):
        # the clients never spoke: the autopilot sends to their ports, as PX4 does
        on, gc = onboard.pump(1.5), gcs.pump(0.0)
        gc = gcs.pump(1.5)
        assert any(x.get_type() == "HEARTBEAT" and x.autopilot == m.MAV_AUTOPILOT_PX4 for x in on)
        assert any(x.get_type() == "HEARTBEAT" for x in gc)
        before_on = rates(on, 1.5)["LOCAL_POSITION_NED"]
        assert before_on > 30

        ack = gcs.command(m.CMD_SET_MESSAGE_INTERVAL, 32, 5e5)  # the ground station asks for 2 Hz
        assert ack.result == m.MAV_RESULT_ACCEPTED
        assert (ack.target_system, ack.target_component) == (255, 190)  # the ACK names its requester
        on, gc = [], []
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            on += onboard.link.poll(0.01)
            gc += gcs.link.poll(0.0)
        assert rates(on, 2.0)["LOCAL_POSITION_NED"] > 30  # the onboard link keeps its 50 Hz
        assert 1.0 <= rates(gc, 2.0)["LOCAL_POSITION_NED"] <= 3.0

        interval = gcs.command(m.CMD_GET_MESSAGE_INTERVAL, 32)
        assert interval.result == m.MAV_RESULT_ACCEPTED
        mi = gcs.wait(lambda x: x.get_type() == "MESSAGE_INTERVAL", seen=True)
        assert mi.message_id == 32 and mi.interval_us == 500000
        # only what is streamed can be set
        assert gcs.command(m.CMD_SET_MESSAGE_INTERVAL, 230, 1e5).result == m.MAV_RESULT_DENIED
        assert onboard.command(m.CMD_SET_MESSAGE_INTERVAL, 31, -1).result == m.MAV_RESULT_ACCEPTED
        onboard.pump(0.2)
        assert not [x for x in onboard.pump(0.5) if x.get_type() == "ATTITUDE_QUATERNION"]
        assert [x for x in gcs.pump(0.5) if x.get_type() == "ATTITUDE_QUATERNION"]


def test_standard_telemetry_ping_and_parameters() -> None:
    with autopilot() as (ap, onboard, gcs):
        got = gcs.pump(2.2)
        kinds = {x.get_type() for x in got}
        for kind in ("ATTITUDE", "ATTITUDE_QUATERNION", "SYS_STATUS", "BATTERY_STATUS", "HOME_POSITION",
                     "GLOBAL_POSITION_INT", "EXTENDED_SYS_STATE", "LOCAL_POSITION_NED"):  # fmt: skip
            assert kind in kinds, kind
        battery = next(x for x in got if x.get_type() == "BATTERY_STATUS")
        assert 0 < battery.battery_remaining <= 100 and battery.voltages[0] > 3000
        home = next(x for x in got if x.get_type() == "HOME_POSITION")
        assert abs(home.x - START[1]) < 1e-3 and abs(home.y - START[0]) < 1e-3  # NED of ENU

        assert gcs.command(m.CMD_REQUEST_MESSAGE, 148).result == m.MAV_RESULT_ACCEPTED
        version = gcs.wait(lambda x: x.get_type() == "AUTOPILOT_VERSION", seen=True)
        assert version.capabilities & 8192 and version.capabilities & 128  # MAVLink 2, attitude target
        assert gcs.command(m.CMD_REQUEST_MESSAGE, 9999).result == m.MAV_RESULT_DENIED

        gcs.link.send(lambda mav: mav.ping_encode(123456, 7, 0, 0))
        pong = gcs.wait(lambda x: x.get_type() == "PING")
        assert (pong.seq, pong.time_usec, pong.target_system, pong.target_component) == (7, 123456, 255, 190)

        gcs.link.send(lambda mav: mav.param_request_list_encode(1, 1))
        gcs.pump(0.5)
        values = {x.param_id: x for x in gcs.got if x.get_type() == "PARAM_VALUE"}
        assert {"MPC_THR_HOVER", "COM_OF_LOSS_T", "MIS_TAKEOFF_ALT", "MAV_SYS_ID"} <= set(values)
        assert values["MPC_THR_HOVER"].param_count == len(values)
        assert decode_value(values["MAV_SYS_ID"].param_value, ParamType.INT32) == 1  # bytewise, as PX4

        gcs.link.send(lambda mav: mav.param_set_encode(1, 1, b"MPC_THR_HOVER", 0.6, ParamType.REAL32))
        pv = gcs.wait(lambda x: x.get_type() == "PARAM_VALUE" and x.param_id == "MPC_THR_HOVER")
        assert math.isclose(pv.param_value, 0.6, rel_tol=1e-6) and math.isclose(
            ap.params["MPC_THR_HOVER"], 0.6, rel_tol=1e-6
        )
        gcs.link.send(lambda mav: mav.param_set_encode(1, 1, b"MPC_THR_HOVER", 5.0, ParamType.REAL32))
        pv = gcs.wait(lambda x: x.get_type() == "PARAM_VALUE" and x.param_id == "MPC_THR_HOVER")
        assert math.isclose(pv.param_value, 0.6, rel_tol=1e-6)  # out of range: the value kept
        wire = struct.unpack("<f", struct.pack("<i", 9))[0]
        gcs.link.send(lambda mav: mav.param_set_encode(1, 1, b"MAV_SYS_ID", wire, ParamType.INT32))
        pv = gcs.wait(lambda x: x.get_type() == "PARAM_VALUE" and x.param_id == "MAV_SYS_ID")
        assert decode_value(pv.param_value, ParamType.INT32) == 1  # read-only
        gcs.link.send(lambda mav: mav.param_request_read_encode(1, 1, b"MIS_TAKEOFF_ALT", -1))
        pv = gcs.wait(lambda x: x.get_type() == "PARAM_VALUE" and x.param_id == "MIS_TAKEOFF_ALT")
        assert math.isclose(pv.param_value, 2.5)


def test_arm_takeoff_hold_rtl_land_and_refusals() -> None:
    with autopilot() as (ap, onboard, gcs):
        gcs.pump(0.3)
        assert gcs.set_mode("MANUAL") == m.MAV_RESULT_DENIED  # a mode this autopilot does not fly
        assert gcs.set_mode("OFFBOARD") == m.MAV_RESULT_DENIED  # no setpoint stream
        assert gcs.command(m.CMD_NAV_TAKEOFF).result == m.MAV_RESULT_DENIED  # disarmed
        assert gcs.set_mode("AUTO", "LAND") == m.MAV_RESULT_ACCEPTED
        assert gcs.command(m.CMD_ARM_DISARM, 1).result == m.MAV_RESULT_DENIED  # PX4 refuses in LAND
        assert gcs.set_mode("AUTO", "LOITER") == m.MAV_RESULT_ACCEPTED
        assert gcs.command(m.CMD_ARM_DISARM, 1).result == m.MAV_RESULT_ACCEPTED
        assert gcs.command(m.CMD_NAV_TAKEOFF).result == m.MAV_RESULT_ACCEPTED
        assert until(lambda: ap.mode_name == "AUTO.LOITER" and not ap.landed, 20.0)
        assert abs(ap.plant.position[2] - 2.5) < 0.15  # MIS_TAKEOFF_ALT
        assert gcs.command(m.CMD_ARM_DISARM, 0).result == m.MAV_RESULT_DENIED  # in the air
        held = ap.plant.position.copy()
        time.sleep(1.0)
        assert np.linalg.norm(ap.plant.position - held) < 0.15  # HOLD holds

        # offboard position setpoint 1.5 m east, then RTL: back over home, down, disarmed
        target = (START[1], START[0] + 1.5, -2.5)  # NED

        def setpoint(mav: Any) -> Any:
            mask = m.POS_IGNORE_VELOCITY | m.POS_IGNORE_ACCELERATION | m.POS_IGNORE_YAW_RATE
            return mav.set_position_target_local_ned_encode(
                0, 1, 1, 1, mask, *target, 0, 0, 0, 0, 0, 0, math.pi / 2, 0
            )

        stream_setpoints(onboard.link, setpoint, 0.3)
        assert onboard.set_mode("OFFBOARD") == m.MAV_RESULT_ACCEPTED
        end = time.monotonic() + 10.0  # about 3 s; more on a loaded machine
        while time.monotonic() < end and abs(ap.plant.position[0] - (START[0] + 1.5)) >= 0.15:
            stream_setpoints(onboard.link, setpoint, 0.2)
        assert abs(ap.plant.position[0] - (START[0] + 1.5)) < 0.15
        assert gcs.command(m.CMD_NAV_RETURN_TO_LAUNCH).result == m.MAV_RESULT_ACCEPTED
        assert until(lambda: ap.landed and not ap.armed, 30.0)
        assert np.linalg.norm(ap.plant.position[:2] - START[:2]) < 0.2
        assert not ap.crashed
        assert gcs.command(m.CMD_ARM_DISARM, 1).result == m.MAV_RESULT_DENIED  # still in RTL


def test_disarmed_in_the_air_falls_and_crashes() -> None:
    with autopilot(start=AIR) as (ap, onboard, gcs):
        assert ap.armed and ap.mode_name == "POSCTL"  # spawned flying, as a pilot left it
        assert gcs.command(m.CMD_ARM_DISARM, 0, m.FORCE_DISARM).result == m.MAV_RESULT_ACCEPTED
        assert until(lambda: ap.landed, 10.0)
        assert ap.crashed and "floor" in ap.crashes[0]["what"]
        text = gcs.wait(lambda x: x.get_type() == "STATUSTEXT" and "crash" in x.text, seen=True)
        assert text.severity == m.MAV_SEVERITY_CRITICAL
        assert gcs.command(m.CMD_ARM_DISARM, 1).result == m.MAV_RESULT_DENIED  # after a crash


def test_offboard_velocity_into_the_wall_is_a_crash() -> None:
    with autopilot(start=AIR) as (ap, onboard, gcs):
        assert ap.armed and ap.mode_name == "POSCTL"  # spawned flying, as a pilot left it

        def south(mav: Any) -> Any:  # 1.5 m/s south (NED -x), hold the height by velocity alone
            mask = (
                m.POS_IGNORE_POSITION | m.POS_IGNORE_ACCELERATION | m.POS_IGNORE_YAW | m.POS_IGNORE_YAW_RATE
            )
            return mav.set_position_target_local_ned_encode(
                0, 1, 1, 1, mask, 0, 0, 0, -1.5, 0, 0, 0, 0, 0, 0, 0
            )

        stream_setpoints(onboard.link, south, 0.3)
        assert onboard.set_mode("OFFBOARD") == m.MAV_RESULT_ACCEPTED
        stream_setpoints(onboard.link, south, 2.5)
        assert ap.crashed and "obstacle" in ap.crashes[0]["what"]
        assert not ap.armed
        wall = scenarios.get("wall").world.without("floor")
        clear = [r[8] for r in ap.rows]
        assert min(clear) > 0.2  # stopped at the surface, never through it
        assert float(wall.signed_distance(ap.plant.position[None, :])[0]) > 0.2
        assert ap.summary()["collisions"] == 1


def test_offboard_attitude_and_body_rates() -> None:
    with autopilot(start=AIR) as (ap, onboard, gcs):
        assert ap.armed and ap.mode_name == "POSCTL"  # spawned flying, as a pilot left it

        def rates_sp(mav: Any) -> Any:  # roll right at 0.3 rad/s, hover thrust
            return mav.set_attitude_target_encode(0, 1, 1, m.IGNORE_ATTITUDE, [1, 0, 0, 0], 0.3, 0, 0, 0.5)

        stream_setpoints(onboard.link, rates_sp, 0.3)
        assert onboard.set_mode("OFFBOARD") == m.MAV_RESULT_ACCEPTED
        roll0 = ap.plant.roll
        stream_setpoints(onboard.link, rates_sp, 0.5)
        assert ap.plant.roll - roll0 > 0.05  # FRD and FLU share the x axis: roll right is positive in both
        aq = [x for x in onboard.pump(0.3) if x.get_type() == "ATTITUDE_QUATERNION"]
        assert aq and max(x.rollspeed for x in aq) > 0.1  # body rates are reported, not zeros

        q = m.attitude_target(
            AttitudeCommand(1.68 * 9.81, 0.0, 0.0, 0.0), m.Autopilot.PX4, mass=1.68, gravity=9.81,
            hover_thrust=0.5, yaw=ap.plant.yaw,
        ).q  # fmt: skip

        def level(mav: Any) -> Any:
            return mav.set_attitude_target_encode(0, 1, 1, m.IGNORE_BODY_RATES, q, 0, 0, 0, 0.5)

        stream_setpoints(onboard.link, level, 0.6)
        assert abs(ap.plant.roll) < 0.03 and ap.mode_name == "OFFBOARD"
        assert gcs.set_mode("AUTO", "LAND") == m.MAV_RESULT_ACCEPTED
        assert until(lambda: ap.landed and not ap.armed, 20.0)
        assert not ap.crashed


def test_forged_frame_cannot_lock_out_a_signed_stream() -> None:
    key = key_from_passphrase("hangar 3")
    port = free_port()
    rx = Link(f"udpin:127.0.0.1:{port}", 1, 1, SigningConfig(key))
    good = Link(f"udpout:127.0.0.1:{port}", 1, 191, SigningConfig(key, link_id=1))
    forger = Link(f"udpout:127.0.0.1:{port}", 1, 191, SigningConfig(key_from_passphrase("bad"), link_id=1))
    plain = Link(f"udpout:127.0.0.1:{port}", 1, 191)
    try:
        good.send(lambda mav: mav.heartbeat_encode(18, 8, 0, 0, 4))
        assert [x.get_type() for x in rx.poll(0.5)] == ["HEARTBEAT"]
        # the same stream (link id 1, system 1, component 191), a wrong key, an hour ahead
        forger.conn.mav.signing.timestamp = good.conn.mav.signing.timestamp + 3600 * 100000
        forger.send(lambda mav: mav.heartbeat_encode(18, 8, 0, 0, 4))
        plain.send(lambda mav: mav.heartbeat_encode(18, 8, 0, 0, 4))
        assert rx.poll(0.5) == [] and rx.counters.rejected_signature == 2
        for _ in range(3):
            good.send(lambda mav: mav.heartbeat_encode(18, 8, 0, 0, 4))
        assert [x.get_type() for x in rx.poll(0.5)] == ["HEARTBEAT"] * 3  # the genuine stream goes on
        # only the signed sender became a peer of the udpin link
        assert {port for _, port in rx.peers} == {good.conn.port.getsockname()[1]}
    finally:
        for link in (rx, good, forger, plain):
            link.close()


def test_unsigned_sender_is_not_admitted_as_a_peer() -> None:
    port = free_port()
    rx = Link(f"udpin:127.0.0.1:{port}", 1, 1)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = Link(f"udpout:127.0.0.1:{port}", 1, 191)
    try:
        raw.sendto(b"not MAVLink at all", ("127.0.0.1", port))
        rx.poll(0.3)
        assert rx.peers == set()  # junk makes no peer
        tx.send(lambda mav: mav.heartbeat_encode(18, 8, 0, 0, 4))
        rx.poll(0.3)
        assert {port for _, port in rx.peers} == {tx.conn.port.getsockname()[1]}
    finally:
        raw.close()
        rx.close()
        tx.close()


@pytest.mark.parametrize("action, mode", [("land", "AUTO.LAND"), ("rtl", "AUTO.RTL")])
def test_offboard_loss_action(action: str, mode: str) -> None:
    params = SitlParams(offboard_loss_action=action, offboard_loss_timeout=0.3)
    with autopilot(params, start=AIR) as (ap, onboard, gcs):
        q = [1.0, 0.0, 0.0, 0.0]

        def hover(mav: Any) -> Any:
            return mav.set_attitude_target_encode(0, 1, 1, m.IGNORE_BODY_RATES, q, 0, 0, 0, 0.5)

        stream_setpoints(onboard.link, hover, 0.3)
        assert onboard.set_mode("OFFBOARD") == m.MAV_RESULT_ACCEPTED
        assert until(lambda: ap.mode_name == mode, 6.0)
