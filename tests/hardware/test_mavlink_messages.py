"""Malformed and unexpected MAVLink input is ignored and counted; setpoint encoding per autopilot."""

from __future__ import annotations

import math
import socket

import numpy as np

from hardware.mavlink import messages as m
from hardware.mavlink.connection import Link
from hardware.mavlink.frames import mavlink_attitude
from hardware.mavlink.sitl import SimulatedAutopilot
from hardware.sim.scenarios import warehouse
from mpc_teleop.state import AttitudeCommand
from tests.hardware.net import free_port


def test_malformed_frames_are_counted_and_skipped():
    port = free_port()
    rx = Link(f"udpin:127.0.0.1:{port}", 1, 1)
    tx = Link(f"udpout:127.0.0.1:{port}", 1, 191)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        good = bytearray(tx.mav.heartbeat_encode(18, 8, 0, 0, 4).pack(tx.mav))
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        for junk in (b"\x00\x01\x02garbage", bytes(bad_crc), bytes(good[:7]) + b"\xfd\xfd"):
            raw.sendto(junk, ("127.0.0.1", port))
        for _ in range(3):
            raw.sendto(bytes(good), ("127.0.0.1", port))
        got = []
        for _ in range(5):
            got += rx.poll(0.2)
        assert [x.get_type() for x in got].count("HEARTBEAT") >= 1
        assert rx.counters.malformed >= 2
    finally:
        raw.close()
        rx.close()
        tx.close()


def test_autopilot_ignores_unexpected_and_invalid():
    port = free_port()
    link = Link(f"udpin:127.0.0.1:{port}", 1, 1)
    tx = Link(f"udpout:127.0.0.1:{port}", 1, 191)
    try:
        ap = SimulatedAutopilot(warehouse(), [5.0, 6.3, 0.0], 0.0, link)
        q = [1.0, 0.0, 0.0, 0.0]
        tx.send(lambda mav: mav.mission_request_list_encode(1, 1))  # nothing this autopilot answers
        tx.send(lambda mav: mav.set_attitude_target_encode(0, 1, 1, 3, [math.nan, 0, 0, 0], 0, 0, 0, 0.5))
        tx.send(lambda mav: mav.set_attitude_target_encode(0, 1, 1, 3, [2.0, 0, 0, 0], 0, 0, 0, 0.5))
        tx.send(lambda mav: mav.set_attitude_target_encode(0, 1, 1, 3, q, 0, 0, 0, 1.7))
        tx.send(lambda mav: mav.set_attitude_target_encode(0, 7, 1, 3, q, 0, 0, 0, 0.5))  # another system
        msgs = []
        for _ in range(5):
            msgs += link.poll(0.1)
        assert sum(ap.handle(link, msg) for msg in msgs) == 0
        assert ap.setpoint is None
        assert link.counters.invalid == 3
        assert link.counters.unexpected == 2
        tx.send(lambda mav: mav.set_attitude_target_encode(0, 1, 1, 3, q, 0, 0, 0, 0.5))
        assert sum(ap.handle(link, msg) for msg in link.poll(0.5)) == 1
        assert ap.setpoint is not None and math.isclose(ap.setpoint.thrust, 1.68 * 9.81)
    finally:
        link.close()
        tx.close()


def test_px4_setpoint():
    cmd = AttitudeCommand(thrust=1.65 * 9.81 * 1.2, roll=0.1, pitch=0.2, yaw_rate=0.3)
    t = m.attitude_target(cmd, m.Autopilot.PX4, mass=1.65, gravity=9.81, hover_thrust=0.45, yaw=1.0)
    assert t.type_mask == 3
    assert math.isclose(t.thrust, 0.45 * 1.2)
    assert np.allclose(mavlink_attitude(t.q), (0.1, 0.2, 1.0))
    assert t.body_rates[0] == t.body_rates[1] == 0.0 and t.body_rates[2] < 0  # CCW from above: negative r


def test_ardupilot_setpoints():
    cmd = AttitudeCommand(thrust=1.65 * 9.81, roll=0.0, pitch=0.1, yaw_rate=0.2)
    kw = dict(mass=1.65, gravity=9.81, hover_thrust=0.5, yaw=0.0)
    t = m.attitude_target(cmd, m.Autopilot.ARDUPILOT, yaw_setpoint=0.05, **kw)
    assert t.type_mask == 7 and t.body_rates == (0.0, 0.0, 0.0)  # never mask 3 for ArduPilot
    assert np.allclose(mavlink_attitude(t.q), (0.0, 0.1, 0.05))
    t = m.attitude_target(cmd, m.Autopilot.ARDUPILOT, ardupilot_rates=True, **kw)
    assert t.type_mask == 0 and math.isclose(float(np.linalg.norm(t.body_rates)), 0.2)
    bad = AttitudeCommand(thrust=math.nan, roll=0.0, pitch=0.0, yaw_rate=0.0)
    assert m.attitude_target(bad, m.Autopilot.PX4, **kw).thrust == 0.5  # non-finite: hover, level


def test_mode_names():
    assert m.mode_name(m.Autopilot.PX4, m.px4_custom_mode("OFFBOARD")) == "OFFBOARD"
    assert m.mode_name(m.Autopilot.PX4, m.px4_custom_mode("AUTO", "LAND")) == "AUTO.LAND"
    assert m.mode_name(m.Autopilot.ARDUPILOT, 20) == "GUIDED_NOGPS"
    assert m.px4_custom_mode("OFFBOARD") == 6 << 16


def test_timesync_requests_give_round_trips_only_for_our_own_recent_requests():
    from hardware.mavlink.messages import TimesyncRequests

    pending = TimesyncRequests(horizon=5.0)
    pending.sent(101, wall=10.0)
    pending.sent(202, wall=11.0)
    assert pending.round_trip(303, wall=11.5) is None  # another client's request
    assert pending.round_trip(202, wall=11.25) == 0.25
    assert pending.round_trip(202, wall=11.3) is None  # answered once only
    pending.sent(404, wall=16.0)  # 101 is 6 s old by now: dropped
    assert pending.round_trip(101, wall=16.1) is None
    pending.sent(505, wall=20.0)
    assert pending.round_trip(505, wall=26.0) is None  # an answer later than the horizon
