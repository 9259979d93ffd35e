"""The on-board runtime in the simulator: take-off and landing on the telemeter through the mission
state machine, the airborne start the tests fly, a position gap during tele-operation, the pilot
taking over, and the one stereo pair shared by the map and the odometry."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hardware.links import VehicleStatus
from hardware.mavlink.mission import STATE_CODES, State
from hardware.runtime import SERIES, AutopilotState, FloatRows, RuntimeParams
from hardware.sim.camera import StereoRig
from hardware.sim.operators import Segment
from hardware.sim.runner import SimOptions, Simulation
from mpc_teleop.params import ControllerConfig
from mpc_teleop.state import AttitudeCommand
from perception.estimator import EstimatorParams
from perception.messages import AttitudeSample, PoseSample
from perception.pipeline import PerceptionParams
from perception.stereo import StereoParams
from tests.conftest import scenario, straight, wall_world

TS = 0.01


def accepted(result) -> list[str]:
    return [e["to"] for e in result.extras["events"] if e["accepted"]]


@pytest.fixture(scope="module")
def mission():
    """A whole short mission: on the floor, take-off, 6 s of tele-operation toward a wall, landing."""
    sc = scenario(wall_world(12.0), straight(), [Segment(0.5, 1.0)], 6.0, "ground")
    sim = Simulation(sc, ControllerConfig(), SimOptions(seed=0, start_on_ground=True, land=True))
    return sim, sim.run()


def test_the_mission_takes_off_and_lands_on_the_telemeter(mission) -> None:
    sim, res = mission
    s, summary = res.series, res.summary
    assert accepted(res) == ["waiting", "takeoff", "teleop", "landing", "landed"]
    assert summary["final_state"] == "landed"
    gear = SimOptions().floor.gear
    assert s["z"][0] == pytest.approx(gear) and s["z"][-1] == pytest.approx(gear, abs=1e-6)
    # take-off: about the climb at 0.5 m/s to the start, 1.9 m up, plus settling
    takeoff, landing = summary["takeoff_s"], summary["landing_s"]
    assert 1.9 / 0.5 < takeoff < 1.9 / 0.5 + 3.0
    assert landing == pytest.approx(s["t"][-1])
    # tele-operation lasted its 6 s; the landing took the descent at 0.4 m/s (0.2 m/s under 0.5 m)
    assert summary["duration_s"] == pytest.approx(6.0)
    assert 1.5 / 0.4 + 0.35 / 0.2 < landing - takeoff - 6.0 < 1.5 / 0.4 + 0.35 / 0.2 + 3.0
    # tele-operation began at the start, on the telemeter's height
    first = np.flatnonzero(np.isfinite(s["teleop_time"]))[0]
    assert s["t"][first] == pytest.approx(takeoff)
    assert np.linalg.norm([s["x"][first], s["y"][first], s["z"][first] - 2.0]) < 0.15
    assert s["height"][first] == pytest.approx(2.0, abs=0.15)
    # the phases are in the series, and the controller ran only in tele-operation
    codes = {STATE_CODES[x] for x in (State.TAKEOFF, State.TELEOP, State.LANDING, State.LANDED)}
    assert set(np.unique(s["mission_state"]).astype(int)) == codes
    assert np.all(np.isnan(s["index"][s["mission_state"] != STATE_CODES[State.TELEOP]]))
    assert summary["collisions"] == 0 and summary["takeoff_landing_clearance_m"] > 1.0
    assert 0.2 < summary["landing_max_sink_mps"] < 0.6
    assert sim.runtime.link.contacts > 0  # type: ignore[attr-defined]  # it stood on the floor
    assert list(SERIES) == [k for k in s if k in SERIES]


def test_the_airborne_start_is_tele_operation_from_the_first_step() -> None:
    sc = scenario(wall_world(12.0), straight(), [Segment(0.5, 1.0)], 2.0, "air")
    res = Simulation(sc, ControllerConfig(), SimOptions(seed=0)).run()
    s = res.series
    assert accepted(res) == ["waiting", "takeoff", "teleop"]
    assert res.summary["takeoff_s"] == 0.0 and res.summary["landing_s"] is None
    assert len(s["t"]) == 200 and np.all(np.isfinite(s["teleop_time"]))
    assert np.allclose(s["t"], s["teleop_time"]) and np.allclose(np.diff(s["t"]), TS)


class GapLink:
    """A vehicle link whose position samples are withheld over a window (a telemetry gap)."""

    def __init__(self, link, start: float, length: float) -> None:
        self.link, self.begin, self.end = link, start, start + length

    def _filter(self, status: VehicleStatus) -> VehicleStatus:
        if self.begin <= status.time < self.end:
            kept = tuple(m for m in status.messages if not isinstance(m, PoseSample))
            return dataclasses.replace(status, messages=kept)
        return status

    def start(self) -> VehicleStatus:
        return self._filter(self.link.start())

    def next(self) -> VehicleStatus:
        return self._filter(self.link.next())

    def send(self, command: AttitudeCommand, yaw: float) -> None:
        self.link.send(command, yaw)

    def land(self) -> None:
        self.link.land()

    def disarm(self) -> None:
        self.link.disarm()


def test_a_position_gap_holds_and_resumes_from_where_the_mav_is() -> None:
    sc = scenario(wall_world(25.0), straight(), [Segment(0.5, 1.0)], 9.0, "gap")
    sim = Simulation(sc, ControllerConfig(), SimOptions(seed=0))
    sim.runtime.link = GapLink(sim.runtime.link, 5.0, 0.6)
    res = sim.run()
    s = res.series
    events = [(e["to"], e["t"]) for e in res.extras["events"] if e["accepted"]]
    assert [x for x, _ in events] == ["waiting", "takeoff", "teleop", "pose_hold", "teleop"]
    hold, back = events[3][1], events[4][1]
    assert hold == pytest.approx(5.0 + AutopilotState().timeout, abs=0.02)
    assert back - 5.0 < 1.0  # resumed within 1 s of the gap's start (as soon as positions came back)
    # position control never stopped: the MAV stays on the path through the gap
    off = np.hypot(s["y"], s["z"] - 2.0)
    assert np.max(off) < 0.3
    # and flies on after it, the operator still pushing
    assert s["speed"][-1] > 0.5 and s["x"][-1] > s["x"][int(back / TS)] + 1.0


def test_the_pilot_taking_over_aborts() -> None:
    sc = scenario(wall_world(25.0), straight(), [Segment(0.5, 1.0)], 3.0, "takeover")
    sim = Simulation(sc, ControllerConfig(), SimOptions(seed=0))
    link = sim.runtime.link
    original = link.next

    def next_status():
        status = original()
        return dataclasses.replace(status, in_control_mode=status.time < 1.0, mode="POSCTL")

    link.next = next_status  # type: ignore[method-assign]
    res = sim.run()
    assert accepted(res)[-1] == "aborted" and res.summary["final_state"] == "aborted"
    assert "mode changed to POSCTL" in res.extras["events"][-1]["reason"]
    assert res.series["t"][-1] < 1.0 + TS


def test_the_autopilot_state_predicts_through_a_gap_then_gives_up() -> None:
    cfg = ControllerConfig()
    src = AutopilotState(cfg.vehicle, timeout=0.3, max_gap=1.0)
    assert src.state(0.0) is None
    src.feed(PoseSample(0.0, np.array([0.0, 0.0, 2.0]), np.array([1.0, 0.0, 0.0])))
    src.feed(AttitudeSample(0.0, 0.0, 0.0, 0.0))
    src.feed(AttitudeCommand(cfg.vehicle.mass * cfg.vehicle.gravity, 0.0, 0.0, 0.0))
    s = src.state(0.2)
    assert s is not None and s.healthy and s.position == pytest.approx([0.2, 0.0, 2.0])
    s = src.state(0.5)
    assert s is not None and not s.healthy and s.position == pytest.approx([0.5, 0.0, 2.0])
    assert src.state(1.01) is None
    with pytest.raises(ValueError, match="timeout"):
        AutopilotState(timeout=2.0, max_gap=1.0)


def test_runtime_params_are_checked() -> None:
    with pytest.raises(ValueError, match="land_speed"):
        RuntimeParams(land_speed=0.0)
    with pytest.raises(ValueError, match="duration"):
        RuntimeParams(duration=-1.0)


def test_one_stereo_pair_feeds_both_the_map_and_the_odometry() -> None:
    sc = scenario(wall_world(6.0), straight(), [Segment(0.5, 0.5)], 0.41, "shared")
    opts = SimOptions(
        seed=0,
        map="perceived",
        state="estimated",
        rig=StereoRig(width=160, height=120),
        perception=PerceptionParams(camera_rate_hz=5.0, stereo=StereoParams(num_disparities=32)),
        estimator=EstimatorParams(camera_rate_hz=10.0),
    )
    sim = Simulation(sc, ControllerConfig(), opts)
    res = sim.run()
    cam = sim.sensors.camera
    assert cam is not None
    # frames at 0, 0.1, 0.2, 0.3, 0.4 s: the odometry takes all five, the map those at 0, 0.2, 0.4
    assert cam.frames == 5
    assert sim.estimator is not None and sim.estimator.vo is not None and sim.estimator.vo.frames == 5
    assert res.summary["perception"]["frames"] + res.summary["perception"]["dropped"] == 3


def test_float_rows_keep_the_values_numpy_would() -> None:
    """The series' rows as numpy makes them from tuples: Python and numpy floats, bools, ints, NaN,
    None (NaN); a row of the wrong width is refused and leaves the rows as they were."""
    rows = [
        (1.5, np.float64(-0.1), True, 3, float("nan")),
        (np.float32(0.1), False, -0.0, 1e300, None),
    ]
    kept = FloatRows(5)
    for row in rows:
        kept.append(row)
    with pytest.raises(ValueError, match="expected 5"):
        kept.append((1.0, 2.0))
    assert len(kept) == 2
    expected = np.asarray(rows, dtype=float)
    got = kept.array()
    assert got.shape == (2, 5) and got.tobytes() == expected.tobytes()
    assert FloatRows(3).array().shape == (0, 3)
