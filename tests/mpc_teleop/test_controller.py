import math

import numpy as np
import pytest

from mpc_teleop.controller import Controller
from mpc_teleop.field import DistanceField, EmptyField
from mpc_teleop.laws.base import Reason, SpeedLaw, Status
from mpc_teleop.operator import OperatorInput, YawMode
from mpc_teleop.params import ControllerConfig
from mpc_teleop.state import VehicleState
from tests.conftest import field_of, wall_world


def state_at(tr, index, speed=0.0, yaw=0.0, healthy=True, t=0.0):
    p, v, _ = tr.sample(index)
    direction = v / max(np.linalg.norm(v), 1e-9)
    return VehicleState(t, p, direction * speed, yaw, healthy=healthy)


def test_free_path_advances_at_the_operator_speed(straight_trajectory):
    tr = straight_trajectory
    c = Controller(tr, ControllerConfig())
    c.reset(index=500)
    for k in range(300):  # 3 s at 1 m/s: eq. (2) converges, mu -> 1
        out = c.step(state_at(tr, c.index, 1.0, t=k * 0.01), OperatorInput(1.0), EmptyField())
    d = out.diagnostics
    assert d.filtered_speed == pytest.approx(1.0, abs=1e-6) and d.mu == pytest.approx(1.0, abs=1e-6)
    assert d.status is Status.FREE and not d.avoidance_active
    assert c.index == pytest.approx(d.index + 1.0)
    assert np.isfinite([out.command.thrust, out.command.roll, out.command.pitch, out.command.yaw_rate]).all()


def test_stabilisation_below_threshold_holds_the_index(straight_trajectory):
    tr = straight_trajectory
    c = Controller(tr, ControllerConfig())
    c.reset(index=500)
    out = c.step(state_at(tr, 500), OperatorInput(0.01), EmptyField())
    assert c.index == 500 and np.allclose(out.diagnostics.reference_velocity, 0)


def test_bad_operator_input_is_clamped_or_rejected(straight_trajectory):
    tr = straight_trajectory
    c = Controller(tr, ControllerConfig())
    out = c.step(state_at(tr, 0), OperatorInput(5.0, -9.0), EmptyField())
    assert out.diagnostics.operator_speed == 1.0 and out.diagnostics.input_clamped
    out = c.step(state_at(tr, 0), OperatorInput(float("nan"), float("inf")), EmptyField())
    assert out.diagnostics.operator_speed == 0.0 and out.diagnostics.input_rejected
    assert math.isfinite(out.diagnostics.filtered_speed)


def test_emergency_under_d_safe_stops_and_holds(straight_trajectory):
    tr = straight_trajectory
    field = field_of(wall_world(12.0))
    c = Controller(tr, ControllerConfig())
    i = float(tr.index_at_arc_length(11.5))
    c.reset(index=i)
    c.speed = 1.0
    out = c.step(state_at(tr, i, 1.0), OperatorInput(1.0), field)
    d = out.diagnostics
    assert d.emergency and d.speed == 0.0 and d.status is Status.EMERGENCY
    assert out.command.acceleration[0] < 0  # braking: the hold point is where the MAV is, it moves +x
    # reversing away is allowed at once
    for _ in range(50):
        out = c.step(state_at(tr, c.index, 0.0), OperatorInput(-1.0), field)
    assert not out.diagnostics.emergency and out.diagnostics.speed < 0


class _Stale(DistanceField):
    def __init__(self, inner, stamp):
        self.inner, self._stamp = inner, stamp

    def query(self, points):
        return self.inner.query(points)

    @property
    def stamp(self):
        return self._stamp


class _Broken(DistanceField):
    def query(self, points):
        raise RuntimeError("map server gone")


@pytest.mark.parametrize("case", ["stale", "broken", "unhealthy"])
def test_no_map_or_no_state_means_stop(straight_trajectory, case):
    tr = straight_trajectory
    c = Controller(tr, ControllerConfig())
    c.reset(index=500)
    c.speed = 1.0
    field = {"stale": _Stale(EmptyField(), stamp=-5.0), "broken": _Broken()}.get(case, EmptyField())
    speeds = []
    for k in range(200):
        st = state_at(tr, c.index, abs(c.speed), healthy=case != "unhealthy", t=k * 0.01)
        out = c.step(st, OperatorInput(1.0), field, now=k * 0.01)
        speeds.append(out.diagnostics.speed)
    expected = {
        "stale": (Status.STALE_MAP_STOP, Reason.MAP_TOO_OLD),
        "broken": (Status.STALE_MAP_STOP, Reason.MAP_UNREADABLE),
        "unhealthy": (Status.ESTIMATE_LOST_STOP, Reason.ESTIMATE_LOST),
    }[case]
    assert (out.diagnostics.status, out.diagnostics.reason) == expected
    # ramps down at a_stop = 1 m/s^2: 1 s to rest, never a jump
    assert speeds[-1] == 0.0 and np.max(np.abs(np.diff(speeds))) <= 0.01 + 1e-9


class _Failing(SpeedLaw):
    name = "failing"

    def step(self, inp):
        raise ZeroDivisionError("boom")


def test_a_failing_law_never_breaks_the_step(straight_trajectory):
    tr = straight_trajectory
    c = Controller(tr, ControllerConfig(), law=_Failing(ControllerConfig(), tr))
    c.speed = 0.5
    out = c.step(state_at(tr, 100, 0.5), OperatorInput(1.0), EmptyField())
    d = out.diagnostics
    assert d.status is Status.LAW_FAILED_STOP and d.reason is Reason.LAW_ERROR and "boom" in d.detail
    assert out.diagnostics.speed < 0.5


def test_relative_yaw_mode_follows_the_path(straight_trajectory):
    tr = straight_trajectory
    c = Controller(tr, ControllerConfig())
    out = c.step(state_at(tr, 500, 1.0, yaw=0.3), OperatorInput(1.0, 0.0, YawMode.RELATIVE), EmptyField())
    assert out.diagnostics.yaw_reference == pytest.approx(0.0)
    assert out.command.yaw_rate < 0  # turn back from 0.3 rad toward the path heading 0


def test_timestep_mismatch_is_refused(straight_trajectory):
    from mpc_teleop.errors import ConfigError

    with pytest.raises(ConfigError, match="timestep"):
        Controller(straight_trajectory, ControllerConfig(timestep=0.02))


def test_obstacle_found_too_late_for_a_stop_brakes_hard(straight_trajectory):
    # the wall appears in the map 1 m ahead of a MAV flying at 1 m/s: at a_stop = 1 m/s^2 it could
    # not stop before d_des (1.2 m), so the supervisor brakes at hard_braking_acceleration until
    # nearly at rest, with the index following the MAV
    tr = straight_trajectory
    cfg = ControllerConfig()
    c = Controller(tr, cfg)
    i = float(tr.index_at_arc_length(11.0))
    c.reset(index=i)
    c.speed = 1.0
    for k in range(5):  # flying free before the wall is seen
        c.step(state_at(tr, c.index, 1.0, t=k * 0.01), OperatorInput(1.0), EmptyField())
    state = state_at(tr, i, 1.0, t=0.05)
    out = c.step(state, OperatorInput(1.0), field_of(wall_world(12.0)))
    d = out.diagnostics
    assert d.emergency and d.status is Status.LATE_OBSTACLE_STOP and d.reason is Reason.LATE_OBSTACLE
    assert d.speed == 0.0 and d.mav_distance > cfg.avoidance.safety_distance
    # the hard-braking rate in all: what the drag gives is fed forward (eq. 9 with the observer)
    np.testing.assert_allclose(
        out.command.acceleration[:2] + d.disturbance[:2],
        [-cfg.avoidance.hard_braking_acceleration, 0.0],
        atol=1e-9,
    )
    assert abs(c.index - i) < 1.0  # the reference is where the MAV is, not ahead of it
    # still braking while it moves, released once nearly at rest
    out = c.step(state_at(tr, i + 10, 0.5, t=0.06), OperatorInput(1.0), field_of(wall_world(12.0)))
    assert out.diagnostics.status is Status.LATE_OBSTACLE_STOP
    out = c.step(state_at(tr, i + 20, 0.05, t=0.07), OperatorInput(1.0), field_of(wall_world(12.0)))
    assert not out.diagnostics.emergency and out.diagnostics.speed <= 0.06

    # in gusts the speed may never settle under 0.1 m/s: the hard stop ends when it should be over
    c.reset(index=i)
    c.speed = 1.0
    first = c.step(state, OperatorInput(1.0), field_of(wall_world(12.0))).diagnostics
    assert first.status is Status.LATE_OBSTACLE_STOP
    late = [
        c.step(
            state_at(tr, i, 0.3, t=0.05 + k * 0.01), OperatorInput(1.0), field_of(wall_world(12.0))
        ).diagnostics.status
        is Status.LATE_OBSTACLE_STOP
        for k in range(1, 80)
    ]
    # 1 m/s at 4 m/s^2 is 0.25 s, plus 0.3 s of slack
    assert all(late[:54]) and not any(late[56:])


@pytest.mark.parametrize("law", ["analytic", "mpc"])
def test_an_obstacle_known_in_time_never_needs_the_hard_stop(straight_trajectory, law):
    # flying at 1 m/s at a wall that is in the map from the start: the law's braking alone stops
    # the MAV (a double integrator following the commanded acceleration) near d_des
    tr = straight_trajectory
    cfg = ControllerConfig(law=law)
    c = Controller(tr, cfg)
    i = float(tr.index_at_arc_length(5.0))
    c.reset(index=i)
    c.speed = 1.0
    p, v, _ = tr.sample(i)
    p, v = p.copy(), v / np.linalg.norm(v)
    field = field_of(wall_world(12.0))
    reasons = []
    for k in range(1200):
        out = c.step(VehicleState(k * 0.01, p, v, 0.0), OperatorInput(1.0), field)
        reasons.append(out.diagnostics.status)
        v = v + out.command.acceleration * 0.01
        p = p + v * 0.01
    assert Status.LATE_OBSTACLE_STOP not in reasons
    assert np.linalg.norm(v) < 0.05 and 12.0 - p[0] > cfg.avoidance.safety_distance


@pytest.mark.parametrize("given", ["at construction", "from the first step"])
def test_absolute_yaw_starts_at_the_mav_yaw(straight_trajectory, given):
    # psi_des(0) = psi_c(0) (section II-C): a MAV facing 1.2 rad is not turned towards 0 rad
    tr = straight_trajectory
    start = state_at(tr, 0, yaw=1.2)
    c = Controller(tr, ControllerConfig(), initial_state=start if given == "at construction" else None)
    out = c.step(start, OperatorInput(0.0, 0.0, YawMode.ABSOLUTE), EmptyField())
    assert out.diagnostics.yaw_desired == pytest.approx(1.2)
    assert out.command.yaw_rate == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("law", ["analytic", "mpc"])
@pytest.mark.parametrize("start", [0.8, 0.5])  # from the wall: inside d_des (1.2 m), inside d_safe (0.6 m)
def test_a_mav_pushed_in_is_brought_back_out_along_the_path(straight_trajectory, law, start):
    # the operator pushes on towards the wall: the hold point is the path point at d_des, behind
    # the MAV, and it never moves towards the wall (a double integrator follows the command)
    tr = straight_trajectory
    cfg = ControllerConfig(law=law)
    i = float(tr.index_at_arc_length(12.0 - start))
    p, _, _ = tr.sample(i)
    p, v = p.copy(), np.zeros(3)
    c = Controller(tr, cfg, initial_state=VehicleState(0.0, p, v))
    c.reset(VehicleState(0.0, p, v), index=i)
    field = field_of(wall_world(12.0))
    refs, statuses = [], []
    for k in range(450):
        out = c.step(VehicleState(k * 0.01, p, v), OperatorInput(1.0), field)
        refs.append(out.diagnostics.reference_position[0])
        statuses.append(out.diagnostics.status)
        v = v + out.command.acceleration * 0.01
        p = p + v * 0.01
    assert np.all(np.diff(refs) <= 1e-9)  # the hold point only moves away from the wall
    assert (Status.EMERGENCY in statuses) == (start < cfg.avoidance.safety_distance)
    assert 12.0 - p[0] == pytest.approx(cfg.avoidance.desired_distance, abs=0.1)
    assert statuses[-1] is Status.HOLD and np.linalg.norm(v) < 0.05


@pytest.mark.parametrize("law", ["analytic", "mpc"])
@pytest.mark.parametrize("heading", ["along", "into"])  # the path beside the wall, or from it into it
def test_a_mav_that_starts_inside_d_safe_is_drawn_out_at_once(law, heading):
    # no path behind the MAV leads out: it starts 0.4 m from the wall, at the first path point. The
    # reference is moved out to d_safe + the release margin, so the MAV never comes closer than its
    # start (held at its start, a gust or an estimate error could push it in)
    from mpc_teleop.path import polyline
    from mpc_teleop.trajectory import from_path

    end = [11.6, 4.0, 2.0] if heading == "along" else [12.5, 0.0, 2.0]
    tr = from_path(polyline([[11.6, 0.0, 2.0], end], corner_radius=0.5), reference_speed=1.0)
    cfg = ControllerConfig(law=law)
    av = cfg.avoidance
    p, v = tr.position[0].copy(), np.zeros(3)
    c = Controller(tr, cfg, initial_state=VehicleState(0.0, p, v))
    field = field_of(wall_world(12.0))
    gaps = []
    for k in range(300):
        out = c.step(VehicleState(k * 0.01, p, v), OperatorInput(0.5 if k > 50 else 0.0), field)
        ref = out.diagnostics.reference_position
        assert 12.0 - ref[0] >= av.safety_distance  # the reference is never inside d_safe
        v = v + out.command.acceleration * 0.01
        p = p + v * 0.01
        gaps.append(12.0 - p[0])
    assert np.all(np.diff(gaps) >= -1e-9)  # never closer to the wall than a step before
    assert gaps[-1] >= av.safety_distance



class _Plane(DistanceField):
    """A wall across the path at x = ``wall``, which may move in place (its version says so)."""

    def __init__(self, wall: float, versioned: bool) -> None:
        self.wall, self.versioned, self.moves = wall, versioned, 0

    @property
    def version(self):
        return self.moves if self.versioned else None

    def query(self, points):
        points = np.atleast_2d(points)
        nearest = points.copy()
        nearest[:, 0] = self.wall
        return np.abs(self.wall - points[:, 0]), nearest


@pytest.mark.parametrize("law", ["analytic", "mpc"])
def test_what_is_reused_while_holding_gives_the_same_flight_and_follows_a_moved_wall(straight_trajectory, law):
    # a hold before a wall, then the wall moves 0.5 m nearer in place: a field that reports its
    # version (answers reused while the hold stands still) flies exactly as one that does not
    # (everything recomputed every step), and the hold point retreats with the wall
    tr = straight_trajectory
    flights = []
    for versioned in (True, False):
        field = _Plane(12.0, versioned)
        i = float(tr.index_at_arc_length(8.0))
        p, v = tr.sample(i)[0].copy(), np.zeros(3)
        c = Controller(tr, ControllerConfig(law=law), initial_state=VehicleState(0.0, p, v))
        c.reset(VehicleState(0.0, p, v), index=i)
        rows = []
        for k in range(900):
            if k == 600:
                field.wall, field.moves = 11.5, field.moves + 1
            out = c.step(VehicleState(k * 0.01, p, v), OperatorInput(1.0), field)
            d = out.diagnostics
            rows.append([*d.reference_position, d.speed, d.index, d.clearance, *out.command.acceleration])
            v = v + out.command.acceleration * 0.01
            p = p + v * 0.01
        flights.append(np.array(rows))
    assert np.array_equal(flights[0], flights[1])
    ref_x = flights[0][:, 0]
    assert 12.0 - ref_x[590] == pytest.approx(1.2, abs=0.1)  # held at d_des
    assert 11.5 - ref_x[-1] == pytest.approx(1.2, abs=0.1)  # and again after the wall moved
