"""The command latency over MAVLink, from TIMESYNC round trips (127.0.0.1 only)."""

from __future__ import annotations

import time

import pytest

from hardware.mavlink.connection import Link
from hardware.mavlink.link import LinkParams, MavlinkLink
from mpc_teleop.params import ControllerConfig
from tests.hardware.net import free_port


def _answer_timesyncs(autopilot: Link, delay: float) -> int:
    """Answer every TIMESYNC request waiting, ``delay`` s late, as an autopilot does; returns how many."""
    n = 0
    for msg in autopilot.poll(0.5):
        if msg.get_type() == "TIMESYNC" and int(msg.tc1) == 0:
            ts1 = int(msg.ts1)
            time.sleep(delay)
            autopilot.send(lambda mav, ts1=ts1: mav.timesync_encode(int(time.monotonic() * 1e9), ts1))
            n += 1
    return n


def test_half_the_timesync_round_trip_is_the_command_latency() -> None:
    port = free_port()
    autopilot = Link(f"udpin:127.0.0.1:{port}", 1, 1)
    link = Link(f"udpout:127.0.0.1:{port}", 1, 191)
    mav = MavlinkLink(link, ControllerConfig(), LinkParams())
    try:
        assert mav.command_latency is None
        for _ in range(3):
            mav._last_timesync = float("-inf")  # one request per call (the link sends one a second)
            mav._request_timesync()
            assert _answer_timesyncs(autopilot, 0.04) == 1
            mav._pump(0.5)
        assert mav.command_latency == pytest.approx(0.02, abs=0.015)
        assert mav.counts["timesync_round_trips"] == 3
        # an answer to a request never sent (another client's, behind a router) and the autopilot's
        # own request change nothing; the request is answered with our clock (the autopilot's, as
        # estimated from its attitude stamps: none yet here, so the smallest valid stamp)
        before = mav.command_latency
        autopilot.send(lambda mav_: mav_.timesync_encode(5, 12345))
        autopilot.send(lambda mav_: mav_.timesync_encode(0, 777))
        mav._pump(0.3)
        assert mav.command_latency == before
        assert mav.counts["timesync_foreign"] == 1 and mav.counts["timesync_answered"] == 1
        answers = [x for x in autopilot.poll(0.5) if x.get_type() == "TIMESYNC"]
        assert [(int(x.tc1), int(x.ts1)) for x in answers] == [(1, 777)]
    finally:
        link.close()
        autopilot.close()


def test_no_timesync_in_lockstep() -> None:
    port = free_port()
    autopilot = Link(f"udpin:127.0.0.1:{port}", 1, 1)
    link = Link(f"udpout:127.0.0.1:{port}", 1, 191)
    mav = MavlinkLink(link, ControllerConfig(), LinkParams(lockstep=True))
    try:
        mav._request_timesync()
        assert _answer_timesyncs(autopilot, 0.0) == 0 and mav.command_latency is None
    finally:
        link.close()
        autopilot.close()
