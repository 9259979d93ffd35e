"""The control step checks its inputs at the boundary: whatever it is given, it never raises, its
command is finite, and input it cannot read is a braking stop with the reason, never "free"."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpc_teleop.controller import Controller
from mpc_teleop.field import DistanceField, EmptyField
from mpc_teleop.laws.base import Status
from mpc_teleop.operator import OperatorInput, YawMode
from mpc_teleop.params import ControllerConfig
from mpc_teleop.state import VehicleState
from tests.conftest import straight

LAWS = ["analytic", "mpc"]
GO = OperatorInput(1.0, 0.0)


class StampedField(DistanceField):
    """Free space with a chosen stamp."""

    def __init__(self, stamp: object) -> None:
        self._stamp = stamp

    @property
    def stamp(self) -> float:
        return self._stamp  # type: ignore[return-value]

    def query(self, points):
        pts = np.atleast_2d(points)
        return np.full(len(pts), np.inf), np.full((len(pts), 3), np.nan)


class RaisingStamp(EmptyField):
    @property
    def stamp(self) -> float:
        raise RuntimeError("clock gone")


class Answer(DistanceField):
    """Answers every query with ``make(n)``."""

    def __init__(self, make) -> None:
        self.make = make

    def query(self, points):
        return self.make(len(np.atleast_2d(points)))


@pytest.fixture(scope="module")
def trajectory():
    return straight(length=20.0)


def _controller(trajectory, law: str) -> Controller:
    c = Controller(trajectory, ControllerConfig(law=law))
    c.reset(_state(0.0))
    return c


def _state(t: float, **kw) -> VehicleState:
    base = dict(position=np.array([0.0, 0.0, 2.0]), velocity=np.zeros(3))
    base.update(kw)
    return VehicleState(t, **base)  # type: ignore[arg-type]


def _finite(out) -> bool:
    c = out.command
    return all(math.isfinite(x) for x in (c.thrust, c.roll, c.pitch, c.yaw_rate)) and bool(
        np.all(np.isfinite(c.acceleration))
    )


def _fly(c: Controller, steps: int, t0: float = 0.0, field=None) -> float:
    out = None
    for k in range(steps):
        out = c.step(_state(t0 + 0.01 * k), GO, field or EmptyField())
        assert _finite(out)
    return t0 + 0.01 * steps


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize(
    ("field", "why"),
    [
        (StampedField(None), "stamp"),
        (StampedField(float("nan")), "stamp"),
        (StampedField(-math.inf), "stamp"),
        (StampedField("soon"), "stamp"),
        (StampedField(1e9), "ahead of the clock"),
        (RaisingStamp(), "stamp raised RuntimeError"),
    ],
)
def test_a_bad_stamp_is_a_braking_stop_with_the_reason(trajectory, law, field, why):
    c = _controller(trajectory, law)
    t = _fly(c, 100)
    out = c.step(_state(t), GO, field)
    assert _finite(out) and out.diagnostics.status != "free"
    assert why in str(out.diagnostics.reason) + str(getattr(out.diagnostics, "detail", ""))


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize(
    ("make", "label"),
    [
        (lambda n: (np.zeros(n), np.full((n, 3), np.nan)), "distance 0, NaN nearest"),
        (lambda n: (np.full(n, np.nan), np.full((n, 3), np.nan)), "all NaN"),
        (lambda n: (np.full(n, -1.0), np.zeros((n, 3))), "negative"),
        (lambda n: (np.zeros(n + 1), np.zeros((n + 1, 3))), "wrong shape"),
        (lambda n: None, "None"),
    ],
)
def test_a_malformed_field_answer_is_never_free_space(trajectory, law, make, label):
    c = _controller(trajectory, law)
    t = _fly(c, 50)
    for k in range(20):
        out = c.step(_state(t + 0.01 * k), GO, Answer(make))
        assert _finite(out), label
        assert out.diagnostics.status != "free", label


@pytest.mark.parametrize("law", LAWS)
def test_a_stale_map_with_a_nan_clock_is_not_fresh(trajectory, law):
    c = _controller(trajectory, law)
    t = _fly(c, 100, t0=100.0, field=StampedField(100.0))
    out = c.step(_state(float("nan")), GO, StampedField(t - 100.0))  # the map is 100 s old
    assert out.diagnostics.status != "free" and _finite(out)


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize(
    "bad",
    [
        dict(position=np.array([np.nan, 0.0, 2.0])),
        dict(position=[0.0, 0.0]),
        dict(position="here"),
        dict(velocity=np.array([1e155, 0.0, 0.0])),
        dict(velocity=None),
        dict(yaw=float("nan")),
        dict(yaw="north"),
        dict(healthy="yes"),
        dict(covariance_trace=-1.0),
    ],
)
def test_a_malformed_state_brakes_and_commands_a_level_hover(trajectory, law, bad):
    c = _controller(trajectory, law)
    t = _fly(c, 100)
    out = c.step(_state(t, **bad), GO, EmptyField())
    assert _finite(out)
    assert out.diagnostics.status != "free"
    cfg = c.config
    assert out.command.roll == 0.0 and out.command.pitch == 0.0 and out.command.yaw_rate == 0.0
    assert out.command.thrust == pytest.approx(cfg.vehicle.mass * cfg.vehicle.gravity)
    # and the next clean step flies on
    back = c.step(_state(t + 0.01), GO, EmptyField())
    assert _finite(back)


@pytest.mark.parametrize("law", LAWS)
def test_not_a_state_at_all(trajectory, law):
    c = _controller(trajectory, law)
    for junk in (None, 5, "state", object()):
        out = c.step(junk, junk, junk, junk)  # type: ignore[arg-type]
        assert _finite(out) and out.diagnostics.status != "free"


def test_one_nan_yaw_with_a_mode_switch_does_not_poison_the_yaw(trajectory):
    c = _controller(trajectory, "analytic")
    t = _fly(c, 50)
    c.step(_state(t), OperatorInput(0.5, 0.0, YawMode.RELATIVE), EmptyField())
    c.step(_state(t + 0.01, yaw=float("nan")), OperatorInput(0.5, 0.0, YawMode.ABSOLUTE), EmptyField())
    for k in range(2, 100):
        out = c.step(_state(t + 0.01 * k, yaw=0.1), OperatorInput(0.5, 0.0, YawMode.ABSOLUTE), EmptyField())
        assert math.isfinite(out.command.yaw_rate)
        assert math.isfinite(out.diagnostics.yaw_desired)


def test_the_yaw_controller_itself_keeps_its_state_through_a_nan(trajectory):
    from mpc_teleop.params import YawParams
    from mpc_teleop.yaw import YawController

    y = YawController(YawParams(), 0.01)
    y.reset(0.3)
    y.reset(float("nan"), YawMode.ABSOLUTE)
    assert y.desired == pytest.approx(0.3)
    out = y.step(trajectory, 0.0, 1, float("nan"), YawMode.ABSOLUTE, float("nan"), 0.0)
    assert out.rate == 0.0 and math.isfinite(y.desired)


@pytest.mark.parametrize("law", LAWS)
def test_seeded_random_steps_never_raise_nor_fly_bad_input_free(trajectory, law):
    """A bounded seeded fuzz (benchmarks/fuzz.py runs the same at scale)."""
    from benchmarks.fuzz import fuzz_steps

    counts = fuzz_steps(law, steps=1500, seed=7, trajectory=trajectory)
    assert counts["raises"] == 0, counts
    assert counts["non_finite_commands"] == 0, counts
    assert counts["bad_input_flown_free"] == 0, counts
    assert counts["bad_steps"] > 300 and counts["clean_steps"] > 300, counts


def test_the_common_state_is_screened_as_any_other_real_valued_one():
    """A state of float64 vectors and floats (the fast path) comes out equal to the same state
    given as lists and ints (the general path), and a bad one of the common types is a fault."""
    from mpc_teleop.step_inputs import InputScreen

    plain = VehicleState(
        1.0, np.array([1.0, -2.0, 3.0]), np.array([0.5, 0.0, -0.25]), 0.5, 0.0, -0.1, True, 0.0
    )
    generic = VehicleState(1, [1, -2, 3], [0.5, 0, -0.25], 0.5, 0, -0.1, np.bool_(True), 0)
    a, fault_a = InputScreen(0.01)._check_state(plain)
    b, fault_b = InputScreen(0.01)._check_state(generic)
    assert fault_a is None and fault_b is None and a is not None and b is not None
    for name in ("time", "yaw", "roll", "pitch", "healthy", "covariance_trace"):
        assert getattr(a, name) == getattr(b, name)
    assert np.array_equal(a.position, b.position) and np.array_equal(a.velocity, b.velocity)
    assert a.position is not plain.position  # a copy: the caller's array may change later
    for bad in (
        VehicleState(1.0, np.array([np.nan, 0.0, 0.0]), np.zeros(3)),
        VehicleState(1.0, np.zeros(3), np.array([0.0, 120.0, 0.0])),
        VehicleState(1.0, np.zeros(3), np.array([60.0, 60.0, 60.0])),  # each under, the norm over
        VehicleState(1.0, np.array([2e5, 0.0, 0.0]), np.zeros(3)),
        VehicleState(1.0, np.zeros(3), np.zeros(3), yaw=float("inf")),
        VehicleState(1.0, np.zeros(3), np.zeros(3), covariance_trace=-1.0),
    ):
        clean, fault = InputScreen(0.01)._check_state(bad)
        assert clean is None and fault, bad


@pytest.mark.parametrize("law", LAWS)
def test_a_clock_that_jumps_back_stops_the_step_until_it_passes_where_it_was(trajectory, law):
    """A time source re-synchronised backwards (0.1 s here) and then running on at the step rate: the
    step stops on the fault while the clock is behind, and flies again once it has passed the time it
    had reached; it is not held in the stop for good."""
    c = _controller(trajectory, law)
    for k in range(100):
        c.step(_state(0.01 * k), GO, EmptyField(), now=0.01 * k)
    statuses = []
    for k in range(60):
        t = 0.89 + 0.01 * k  # back from 0.99 s to 0.89 s, then the step rate again
        out = c.step(_state(t), GO, EmptyField(), now=t)
        statuses.append(out.diagnostics.status)
        assert _finite(out)
    lost = [s is Status.ESTIMATE_LOST_STOP for s in statuses]
    assert all(lost[:10])  # behind the time already reached
    assert not any(lost[12:])  # past it: the stop has ended
