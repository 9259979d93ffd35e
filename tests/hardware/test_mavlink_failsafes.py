"""Failsafes: hand-worked timings of the monitor, and each one on loopback between the onboard runner
and the simulated autopilot (in-process, real sockets, real time)."""

from __future__ import annotations

import math
import socket
import threading

import numpy as np
import pytest

from hardware.mavlink.connection import Link
from hardware.mavlink.errors import ParamError
from hardware.mavlink.failsafe import FailsafeMonitor, FailsafeParams
from hardware.mavlink.mission import Mission, State
from hardware.mavlink.runner import MavlinkOperator, OnboardRunner, RunnerParams
from hardware.mavlink.sitl import SimulatedAutopilot, SitlParams
from hardware.operator_input import ChannelMap
from hardware.sim.scenarios import wall, warehouse
from mpc_teleop.field import EmptyField
from mpc_teleop.params import ControllerConfig


def test_monitor_timings_by_hand():
    mon = FailsafeMonitor(
        FailsafeParams(operator_timeout=0.5, heartbeat_timeout=2.0, pose_timeout=0.3, pose_hold_time=2.0)
    )
    s = mon.status(0.0)
    assert s.operator_stale and s.link_lost and s.pose_lost  # nothing seen yet
    mon.operator_seen(10.0)
    mon.heartbeat_seen(10.0)
    mon.pose_seen(10.0)
    s = mon.status(10.25, wall=11.9)
    assert not (s.operator_stale or s.link_lost or s.pose_lost)
    assert math.isclose(s.operator_age, 0.25)
    s = mon.status(10.51, wall=12.01)
    assert s.operator_stale and s.link_lost and s.pose_lost and not s.land
    assert mon.status(12.29).pose_lost and not mon.status(12.29).land
    assert mon.status(12.31).land  # 0.3 s to hold, 2.0 s more to land
    mon.pose_seen(9.0)  # an older sample never rewinds the clock
    assert mon.pose_time == 10.0


def test_bad_timeouts_are_refused():
    with pytest.raises(ParamError, match="operator_timeout"):
        FailsafeParams(operator_timeout=0.0)
    with pytest.raises(ParamError, match="pose_hold_time"):
        FailsafeParams(pose_hold_time=math.nan)


def test_mission_refuses_unsafe_transitions():
    armed = {"ok": False}
    mission = Mission(guards={State.TAKEOFF: lambda: (armed["ok"], "autopilot not armed")})
    assert not mission.request(State.TELEOP, 0.0, "operator asked")  # not from connecting
    assert mission.request(State.WAITING, 0.1, "heartbeat")
    assert not mission.request(State.TAKEOFF, 0.2, "go")  # guard
    assert "not armed" in mission.events[-1].reason
    armed["ok"] = True
    assert mission.request(State.TAKEOFF, 0.3, "go")
    assert mission.request(State.LINK_LOST, 0.4, "lost") and mission.done
    assert not mission.request(State.TELEOP, 0.5, "again")
    assert [e.accepted for e in mission.events] == [False, True, False, True, True, False]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Field:
    def __init__(self) -> None:
        self.field = EmptyField()

    def update(self, now: float):
        return self.field


class Flight:
    """Autopilot (spawned in the air at the wall trajectory's start) in a thread, runner in the test."""

    def __init__(self, failsafe: FailsafeParams, sitl: SitlParams | None = None, duration: float = 6.0):
        sc = wall()
        self.port, op_port = free_port(), free_port()
        self.ap_link = Link(f"udpin:127.0.0.1:{self.port}", 1, 1)
        self.ap = SimulatedAutopilot(
            warehouse(), sc.trajectory.position[0], sc.start_yaw, self.ap_link, params=sitl
        )
        self.link = Link(f"udpout:127.0.0.1:{self.port}", 1, 191)
        self.op_rx = Link(f"udpin:127.0.0.1:{op_port}", 1, 191)
        self.op_tx = Link(f"udpout:127.0.0.1:{op_port}", 255, 190)
        cfg = ControllerConfig()
        operator = MavlinkOperator("manual", ChannelMap(), cfg.speed.max_speed, cfg.speed.max_yaw_rate)
        params = RunnerParams(
            request_mode=True, mode_timeout=5.0, duration=duration, land_speed=1.0, failsafe=failsafe
        )
        self.runner = OnboardRunner(
            self.link, sc.trajectory, cfg, Field(), operator, params, operator_links=(self.op_rx,)
        )
        self.thread = threading.Thread(target=self.ap.run, daemon=True)

    def __enter__(self) -> Flight:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.ap.stop = True
        self.thread.join(timeout=5)
        for link in (self.ap_link, self.link, self.op_rx, self.op_tx):
            link.close()

    def on_teleop(self, delay: float, action) -> None:
        def listener(ev):
            if ev.accepted and ev.target is State.TELEOP:
                threading.Timer(delay, action).start()

        self.runner.mission.listeners.append(listener)

    def stick(self, until: float) -> None:
        """Full forward stick at 20 Hz for ``until`` s (then silence)."""

        def send():
            import time

            t_end = time.monotonic() + until
            while time.monotonic() < t_end:
                self.op_tx.send(lambda mav: mav.manual_control_encode(1, 600, 0, 500, 0, 0))
                time.sleep(0.05)

        threading.Thread(target=send, daemon=True).start()


def test_operator_stale_holds_on_the_trajectory():
    with Flight(FailsafeParams(operator_timeout=0.5), duration=3.0) as f:
        f.on_teleop(0.0, lambda: f.stick(1.5))
        summary = f.runner.run()
    assert summary["final_state"] == "landed"
    assert summary["counts"]["operator_inputs"] > 10
    assert any("operator input stale" in e["failsafe"] for e in summary["failsafes"])
    s = f.runner.series()
    stale = s["operator_stale"] > 0
    assert stale[0] is np.False_ or not stale[:20].all()
    assert s["operator_speed"][stale].max() == 0.0  # zero speed once stale
    assert s["operator_speed"][~stale].max() > 0.3
    assert abs(s["commanded_speed"][-1]) < 0.1  # braked to a hold


def test_heartbeat_loss_stops_the_stream():
    with Flight(FailsafeParams(heartbeat_timeout=1.0), SitlParams(offboard_loss_timeout=0.5)) as f:
        f.on_teleop(0.5, lambda: setattr(f.ap, "output_off", True))
        summary = f.runner.run()
        sent = f.ap.counts["setpoints"]
        import time

        time.sleep(1.0)
        assert f.ap.counts["setpoints"] == sent  # nothing streamed after the loss
        assert f.ap.mode_name == "AUTO.LOITER"  # the autopilot's own offboard-loss action
    assert summary["final_state"] == "link_lost"
    assert any("heartbeat lost" in e["failsafe"] for e in summary["failsafes"])


def test_pose_loss_holds_then_lands():
    with Flight(FailsafeParams(pose_timeout=0.3, pose_hold_time=0.7), duration=20.0) as f:
        f.on_teleop(0.5, lambda: setattr(f.ap, "position_off", True))
        summary = f.runner.run()
    states = [e["to"] for e in summary["events"] if e["accepted"]]
    assert states[-3:] == ["pose_hold", "failsafe_land", "landed"]
    assert f.ap.landed and not f.ap.armed
    assert any("autopilot landing" in e["failsafe"] for e in summary["failsafes"])
