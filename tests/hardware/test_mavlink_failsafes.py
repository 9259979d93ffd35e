"""Failsafes: hand-worked timings of the state source, and each failsafe on loopback between the
on-board runtime over the MAVLink link (what ``mpc-teleop fly`` runs) and the simulated autopilot
(in-process, real sockets, real time)."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from hardware.mavlink import messages as m
from hardware.mavlink.connection import Link
from hardware.mavlink.errors import ParamError
from hardware.mavlink.link import LinkParams, MavlinkLink
from hardware.mavlink.mission import Mission, State
from hardware.mavlink.operator import MavlinkOperator
from hardware.mavlink.sitl import SimulatedAutopilot, SitlParams
from hardware.operator_input import ChannelMap
from hardware.runtime import AutopilotState, Runtime, RuntimeParams
from hardware.sim.scenarios import wall, warehouse
from mpc_teleop.field import EmptyField
from mpc_teleop.laws.base import STATUS_CODES, Status
from mpc_teleop.params import ControllerConfig
from tests.hardware.net import free_port


def test_bad_timeouts_are_refused():
    with pytest.raises(ParamError, match="operator timeout"):
        MavlinkOperator("manual", ChannelMap(), 1.0, 1.0, timeout=0.0)
    with pytest.raises(ParamError, match="heartbeat_timeout"):
        LinkParams(heartbeat_timeout=math.nan)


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


class EmptyMap:
    """No obstacle anywhere, always fresh (a map source of the runtime)."""

    def __init__(self) -> None:
        self.empty = EmptyField()

    def feed(self, message, state) -> None:
        pass

    def field(self, now: float) -> EmptyField:
        return self.empty


class Flight:
    """Autopilot (spawned in the air at the wall trajectory's start, or ``start``: armed, holding in
    POSCTL) in a thread; the on-board runtime over the MAVLink link in the test (the path of
    ``mpc-teleop fly``); ``gcs`` adds a ground-station link to the autopilot (``self.gcs_tx``)."""

    def __init__(
        self,
        sitl: SitlParams | None = None,
        duration: float = 6.0,
        *,
        start: np.ndarray | None = None,
        request_mode: bool = True,
        gcs: bool = False,
        operator_timeout: float = 0.5,
        heartbeat_timeout: float = 5.0,  # generous: a loaded machine starves the autopilot thread
        pose_timeout: float = 0.3,
        hold_time: float = 2.0,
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
        self.mav = MavlinkLink(
            self.link,
            cfg,
            LinkParams(request_mode=request_mode, mode_timeout=5.0, heartbeat_timeout=heartbeat_timeout),
            (self.op_rx,),
        )
        operator = MavlinkOperator(
            "manual", ChannelMap(), cfg.speed.max_speed, cfg.speed.max_yaw_rate, operator_timeout
        )
        state = AutopilotState(cfg.vehicle, pose_timeout, pose_timeout + hold_time - 0.05)  # as fly has it
        self.truth: list[tuple[float, np.ndarray, State]] = []  # (time, true position, state) per step
        self.runtime = Runtime(
            sc.trajectory, cfg, self.mav, state, EmptyMap(), operator,
            params=RuntimeParams(duration=duration, land=True, land_speed=1.0, pose_hold_time=hold_time),
            observers=(lambda rec: self.truth.append((rec.time, self.ap.plant.position.copy(), rec.state)),),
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

    def run(self) -> dict:
        self.runtime.run()
        return self.runtime.summary()

    def on_teleop(self, delay: float, action) -> None:
        """Run ``action`` ``delay`` s after the first entry into tele-operation."""
        fired = []

        def listener(ev):
            if ev.accepted and ev.target is State.TELEOP and not fired:
                fired.append(ev)
                threading.Timer(delay, action).start()

        self.runtime.mission.listeners.append(listener)

    def stick(self, until: float) -> None:
        """Full forward stick at 20 Hz for ``until`` s (then silence)."""

        def send():
            t_end = time.monotonic() + until
            while time.monotonic() < t_end:
                self.op_tx.send(lambda mav: mav.manual_control_encode(1, 600, 0, 500, 0, 0))
                time.sleep(0.05)

        threading.Thread(target=send, daemon=True).start()


def test_operator_stale_holds_on_the_trajectory():
    with Flight(duration=3.0, operator_timeout=0.5) as f:
        f.on_teleop(0.0, lambda: f.stick(1.5))
        summary = f.run()
    assert summary["final_state"] == "landed"
    assert f.runtime.operator.inputs > 10
    s = f.runtime.series()
    teleop = np.isfinite(s["teleop_time"])
    stale = (s["operator_stale"] > 0) & teleop
    assert stale.any() and (~stale & teleop).any()
    assert s["operator_speed"][stale].max() == 0.0  # zero speed once stale
    assert s["operator_speed"][~stale & teleop].max() > 0.3
    assert abs(s["commanded_speed"][teleop][-1]) < 0.1  # braked to a hold


def test_heartbeat_loss_stops_the_stream():
    with Flight(SitlParams(offboard_loss_timeout=0.5), heartbeat_timeout=1.0) as f:
        f.on_teleop(0.5, lambda: setattr(f.ap, "output_off", True))
        summary = f.run()
        time.sleep(0.3)  # what was already on its way
        sent = f.ap.counts["setpoints"]
        time.sleep(1.0)
        assert f.ap.counts["setpoints"] == sent  # nothing streamed after the loss
        assert f.ap.mode_name == "AUTO.LOITER"  # the autopilot's own offboard-loss action
    assert summary["final_state"] == "link_lost"


def test_pose_loss_holds_then_lands():
    with Flight(duration=20.0, pose_timeout=0.3, hold_time=0.7) as f:
        f.on_teleop(0.5, lambda: setattr(f.ap, "position_off", True))
        summary = f.run()
    states = [e["to"] for e in summary["events"] if e["accepted"]]
    assert states[-3:] == ["pose_hold", "failsafe_land", "landed"]
    assert f.ap.landed and not f.ap.armed
    assert any("AUTO.LAND" in e["event"] for e in f.ap.events)


def path_distance(trajectory, points: np.ndarray) -> np.ndarray:
    """Distance of each point to the reference path (its samples are ~1 cm apart), m."""
    ref = trajectory.position
    return np.array([float(np.min(np.linalg.norm(ref - p, axis=1))) for p in points])


def test_position_gap_in_teleop_resumes_on_the_path():
    """0.6 s without position telemetry 3 s into tele-operation at full stick: position control goes
    on, on the predicted state (the controller brakes along the path on it), and tele-operation
    resumes from where the MAV is as soon as the telemetry is back.

    The gap is cut on the runtime's own tele-operation clock (an observer of its steps), so a
    loaded machine that delays a timer thread cannot shorten it."""
    with Flight(duration=7.0, pose_timeout=0.3, hold_time=2.0) as f:
        f.on_teleop(0.0, lambda: f.stick(7.0))
        gap: dict[str, float] = {}

        def cut(rec) -> None:
            if not math.isfinite(rec.teleop_time):
                return
            if "off" not in gap and rec.teleop_time >= 3.0:
                gap["off"] = f.ap.time
                f.ap.position_off = True
            elif "off" in gap and "on" not in gap and rec.teleop_time >= 3.6:
                gap["on"] = f.ap.time
                f.ap.position_off = False

        f.runtime.observers.append(cut)
        summary = f.run()
    assert summary["final_state"] == "landed"
    states = [e["to"] for e in summary["events"] if e["accepted"]]
    assert states == ["waiting", "takeoff", "teleop", "pose_hold", "teleop", "landing", "landed"]
    assert not any(not e["accepted"] for e in summary["events"])  # and no flood of refusals
    s = f.runtime.series()
    teleop = np.isfinite(s["teleop_time"])
    t = s["t"]
    unhealthy = teleop & (s["healthy"] < 0.5)
    assert (
        unhealthy.any() and t[unhealthy].min() >= gap["off"] + 0.25 and t[unhealthy].max() <= gap["on"] + 0.1
    )
    assert (
        s["status_code"][unhealthy] == STATUS_CODES[Status.ESTIMATE_LOST_STOP]
    ).all()  # braking on the path
    before = teleop & (t < gap["off"])
    assert float(np.min(s["commanded_speed"][unhealthy])) < float(s["commanded_speed"][before][-1]) - 0.1
    back = teleop & (t > gap["on"] + 0.1)
    assert (s["healthy"][back] > 0.5).all()
    assert (s["status_code"][back] != STATUS_CODES[Status.ESTIMATE_LOST_STOP]).all()
    # the jerk-limited ramp ends the deceleration it was in, then speeds up again to the stick
    speed_back = s["commanded_speed"][back]
    trough = int(np.argmin(speed_back))
    assert float(t[back][trough]) - gap["on"] < 1.0  # speeding up again within 1 s
    assert np.max(speed_back[trough:]) > speed_back[trough] + 0.25
    flown = np.array([p for _, p, st in f.truth if st is State.TELEOP])
    assert len(flown) > 400
    assert float(np.max(path_distance(f.trajectory, flown))) < 0.3


def test_offboard_switch_from_hover_holds_height():
    """A pilot hovering at 1.6 m in POSCTL switches to OFFBOARD from the ground station (the runtime
    learns it from the next heartbeat, up to 1 s later): the standby stream holds the attitude at
    hover thrust, and the take-off starts from there."""
    sc = wall()
    start = sc.trajectory.position[0].copy()
    start[2] = 1.6
    with Flight(duration=1.0, start=start, request_mode=False, gcs=True) as f:
        assert f.ap.armed and f.ap.mode_name == "POSCTL"  # spawned flying, as a pilot left it

        def switch() -> None:
            f.gcs_tx.send(lambda mav: mav.heartbeat_encode(6, 8, 0, 0, 4))
            f.gcs_tx.send(
                lambda mav: mav.command_long_encode(1, 1, m.CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
            )

        threading.Timer(1.5, switch).start()
        summary = f.run()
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
    with Flight(duration=0.5, start=start) as f:
        at_takeoff: dict[str, float] = {}

        def listener(ev):
            if ev.accepted and ev.target is State.TAKEOFF:
                at_takeoff["t"] = f.ap.time

        f.runtime.mission.listeners.append(listener)
        f.run()
    assert f.mav.counts["mode_from_ack"] == 1
    switched = next(e["t"] for e in f.ap.events if "-> OFFBOARD" in e["event"])
    assert at_takeoff["t"] - switched < 0.3
    rows = np.array(f.ap.rows)
    window = (rows[:, 0] >= switched) & (rows[:, 0] <= switched + 2.0)
    assert float(np.min(rows[window, 3])) > 1.6 - 0.2
