"""Failsafes: hand-worked timings of the monitor, and each one on loopback between the onboard runner
and the simulated autopilot (in-process, real sockets, real time)."""

from __future__ import annotations

import math
import socket
import threading

import numpy as np
import pytest

from hardware.mavlink import messages as m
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
    """Autopilot (spawned in the air at the wall trajectory's start, or ``start``) in a thread, runner
    in the test; ``gcs`` adds a ground-station link to the autopilot (``self.gcs_tx``)."""

    def __init__(
        self,
        failsafe: FailsafeParams,
        sitl: SitlParams | None = None,
        duration: float = 6.0,
        *,
        start: np.ndarray | None = None,
        request_mode: bool = True,
        gcs: bool = False,
    ):
        sc = wall()
        self.trajectory = sc.trajectory
        self.port, op_port = free_port(), free_port()
        self.ap_link = Link(f"udpin:127.0.0.1:{self.port}", 1, 1)
        self.gcs_rx = self.gcs_tx = None
        if gcs:
            gcs_port = free_port()
            self.gcs_rx = Link(f"udpin:127.0.0.1:{gcs_port}", 1, 1)
            self.gcs_tx = Link(f"udpout:127.0.0.1:{gcs_port}", 255, 190)
        spawn = sc.trajectory.position[0] if start is None else start
        self.ap = SimulatedAutopilot(warehouse(), spawn, sc.start_yaw, self.ap_link, self.gcs_rx, params=sitl)
        self.link = Link(f"udpout:127.0.0.1:{self.port}", 1, 191)
        self.op_rx = Link(f"udpin:127.0.0.1:{op_port}", 1, 191)
        self.op_tx = Link(f"udpout:127.0.0.1:{op_port}", 255, 190)
        cfg = ControllerConfig()
        operator = MavlinkOperator("manual", ChannelMap(), cfg.speed.max_speed, cfg.speed.max_yaw_rate)
        params = RunnerParams(
            request_mode=request_mode, mode_timeout=5.0, duration=duration, land_speed=1.0, failsafe=failsafe
        )
        self.truth: list[tuple[float, np.ndarray, str]] = []  # (runner time, true position, state) per step
        self.runner = OnboardRunner(
            self.link, sc.trajectory, cfg, Field(), operator, params, operator_links=(self.op_rx,),
            sinks=(lambda t, *_: self.truth.append((t, self.ap.plant.position.copy(), self.runner.mission.state)),),
        )  # fmt: skip
        self.thread = threading.Thread(target=self.ap.run, daemon=True)

    def __enter__(self) -> Flight:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.ap.stop = True
        self.thread.join(timeout=5)
        for link in (self.ap_link, self.link, self.op_rx, self.op_tx, self.gcs_rx, self.gcs_tx):
            if link is not None:
                link.close()

    def on_teleop(self, delay: float, action) -> None:
        """Run ``action`` ``delay`` s after the first entry into tele-operation."""
        fired = []

        def listener(ev):
            if ev.accepted and ev.target is State.TELEOP and not fired:
                fired.append(ev)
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


def path_distance(trajectory, points: np.ndarray) -> np.ndarray:
    """Distance of each point to the reference path (its samples are ~1 cm apart), m."""
    ref = trajectory.position
    return np.array([float(np.min(np.linalg.norm(ref - p, axis=1))) for p in points])


def test_position_gap_in_teleop_resumes_on_the_path():
    """0.6 s without position telemetry 3 s into tele-operation at full stick: the runner keeps
    position control on the predicted state (braking on the path), and resumes tele-operation from
    where the MAV is as soon as the telemetry is back."""
    with Flight(FailsafeParams(pose_timeout=0.3, pose_hold_time=2.0), duration=7.0) as f:
        f.on_teleop(0.0, lambda: f.stick(7.0))
        gap: dict[str, float] = {}

        def cut(off: bool) -> None:
            gap["off" if off else "on"] = f.runner.wall()
            f.ap.position_off = off

        f.on_teleop(3.0, lambda: cut(True))
        f.on_teleop(3.6, lambda: cut(False))
        summary = f.runner.run()
    assert summary["final_state"] == "landed"
    moves = [(e["t"], e["to"]) for e in summary["events"] if e["accepted"]]
    states = [to for _, to in moves]
    assert states == ["waiting", "takeoff", "teleop", "pose_hold", "teleop", "landing", "landed"]
    resumed = next(t for t, to in moves[3:] if to == "teleop")
    assert resumed - gap["off"] < 1.0 and resumed >= gap["on"]
    refused = [e for e in summary["events"] if not e["accepted"]]
    assert len(refused) <= 2 and summary["counts"]["resume_refused"] <= 2  # no flood of refusals
    flown = np.array([p for _, p, st in f.truth if st in (State.TELEOP, State.POSE_HOLD)])
    assert len(flown) > 400
    assert float(np.max(path_distance(f.trajectory, flown))) < 0.3
    s = f.runner.series()
    after = s["t"] > resumed - f.runner._teleop_t0 + 0.5
    assert np.max(s["operator_speed"][after]) > 0.3 and np.max(s["speed"][after]) > 0.3  # flying on again


def test_offboard_switch_from_hover_holds_height():
    """A pilot hovering at 1.6 m in POSCTL switches to OFFBOARD from the ground station (the runner
    learns it from the next heartbeat, up to 1 s later): the standby stream holds the attitude at
    hover thrust, and the take-off starts from there."""
    sc = wall()
    start = sc.trajectory.position[0].copy()
    start[2] = 1.6
    with Flight(FailsafeParams(), duration=1.0, start=start, request_mode=False, gcs=True) as f:
        f.ap.armed = True  # armed and hovering under the pilot's position control

        def switch() -> None:
            f.gcs_tx.send(lambda mav: mav.heartbeat_encode(6, 8, 0, 0, 4))
            f.gcs_tx.send(
                lambda mav: mav.command_long_encode(1, 1, m.CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
            )

        threading.Timer(1.5, switch).start()
        summary = f.runner.run()
    assert summary["final_state"] == "landed"
    switched = next(e["t"] for e in f.ap.events if "-> OFFBOARD" in e["event"])
    rows = np.array(f.ap.rows)
    window = (rows[:, 0] >= switched) & (rows[:, 0] <= switched + 2.0)
    assert window.sum() > 150
    assert float(np.min(rows[window, 3])) > 1.6 - 0.2


def test_mode_request_acknowledged_starts_control_at_once():
    """With --request-mode in the air, the COMMAND_ACK of the mode change starts the take-off,
    without waiting for the next heartbeat."""
    sc = wall()
    start = sc.trajectory.position[0].copy()
    start[2] = 1.6
    with Flight(FailsafeParams(), duration=0.5, start=start) as f:
        f.ap.armed = True
        at_takeoff: dict[str, float] = {}

        def listener(ev):
            if ev.accepted and ev.target is State.TAKEOFF:
                at_takeoff["t"] = f.ap.time

        f.runner.mission.listeners.append(listener)
        summary = f.runner.run()
    assert summary["counts"]["mode_from_ack"] == 1
    switched = next(e["t"] for e in f.ap.events if "-> OFFBOARD" in e["event"])
    assert at_takeoff["t"] - switched < 0.3
    rows = np.array(f.ap.rows)
    window = (rows[:, 0] >= switched) & (rows[:, 0] <= switched + 2.0)
    assert float(np.min(rows[window, 3])) > 1.6 - 0.2
