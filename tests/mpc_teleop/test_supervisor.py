import math

import numpy as np
import pytest

from mpc_teleop.laws.base import Reason, Status
from mpc_teleop.params import AvoidanceParams
from mpc_teleop.supervisor import LAW_STATES, TRANSITIONS, Observation, ObstacleMemory, Supervisor

AV = AvoidanceParams()


def obs(t=0.0, **kw):
    base = dict(time=t, law_status=Status.FREE, law_reason=Reason.NO_OBSTACLE, law_detail="")
    base.update(kw)
    return Observation(**base)


def late(t, age, speed=1.0, distance=1.5):
    # 1 m/s at 1.5 m from the obstacle: 0.3 m to d_des, a_stop = 1 m/s^2 needs 0.5 m
    return obs(
        t,
        law_status=Status.BRAKING,
        law_reason=Reason.BRAKING_ENVELOPE,
        obstacle_ahead=True,
        mav_distance=distance,
        obstacle_age=age,
        path_speed=speed,
        mav_speed=speed,
    )


def test_every_state_is_in_the_table_and_a_law_state_is_always_reachable():
    assert set(TRANSITIONS) == set(Status)
    for source, targets in TRANSITIONS.items():
        assert LAW_STATES <= targets | {source}
    # a hard stop is for a moving MAV: not from a hold or another stop
    assert Status.LATE_OBSTACLE_STOP not in TRANSITIONS[Status.HOLD]
    assert Status.LATE_OBSTACLE_STOP not in TRANSITIONS[Status.EMERGENCY]


def test_late_stop_only_for_an_obstacle_just_mapped():
    sup = Supervisor(AV)
    v = sup.step(late(0.0, age=5.0))
    assert v.status is Status.BRAKING  # known for 5 s: the law's business, refused and recorded
    refused = [e for e in sup.events if not e.accepted]
    assert (
        refused
        and refused[-1].target is Status.LATE_OBSTACLE_STOP
        and "in the map for 5.0 s" in refused[-1].detail
    )
    v = sup.step(late(0.01, age=0.2))
    assert (v.status, v.reason, v.entered) == (Status.LATE_OBSTACLE_STOP, Reason.LATE_OBSTACLE, True)


def test_hard_stop_lasts_until_rest_or_its_time_is_over():
    sup = Supervisor(AV)
    sup.step(late(0.0, age=0.0))
    # still moving: leaving for the law's state is refused, one event counted for the repeats
    for k in range(1, 11):
        v = sup.step(obs(k * 0.01, law_status=Status.HOLD, law_reason=Reason.WITHIN_DESIRED, mav_speed=0.5))
        assert v.status is Status.LATE_OBSTACLE_STOP and not v.entered
    assert sup.events[-1].count == 10 and not sup.events[-1].accepted
    v = sup.step(obs(0.11, law_status=Status.HOLD, law_reason=Reason.WITHIN_DESIRED, mav_speed=0.05))
    assert v.status is Status.HOLD and sup.events[-1].accepted
    # 1 m/s at 4 m/s^2: 0.25 s, plus 0.3 s of slack, then released even if gusts keep it moving
    sup = Supervisor(AV)
    sup.step(late(0.0, age=0.0))
    assert sup.step(obs(0.54, mav_speed=0.4)).status is Status.LATE_OBSTACLE_STOP
    assert sup.step(obs(0.56, mav_speed=0.4)).status is Status.FREE


def test_emergency_has_hysteresis_and_reversing_releases_it():
    sup = Supervisor(AV)
    inside = dict(obstacle_ahead=True, law_status=Status.HOLD, law_reason=Reason.WITHIN_DESIRED)
    assert sup.step(obs(0.0, mav_distance=0.55, **inside)).status is Status.EMERGENCY
    assert sup.step(obs(0.01, mav_distance=0.62, **inside)).status is Status.EMERGENCY  # < d_safe + 0.05
    assert sup.step(obs(0.02, mav_distance=0.66, **inside)).status is Status.HOLD
    assert sup.step(obs(0.03, mav_distance=0.5, **inside)).status is Status.EMERGENCY
    assert sup.step(obs(0.04)).status is Status.FREE  # nothing ahead in the new direction


@pytest.mark.parametrize(
    ("kw", "status", "reason"),
    [
        (dict(healthy=False), Status.ESTIMATE_LOST_STOP, Reason.ESTIMATE_LOST),
        (dict(map_age=2.0), Status.STALE_MAP_STOP, Reason.MAP_TOO_OLD),
        (dict(map_readable=False, map_error="gone"), Status.STALE_MAP_STOP, Reason.MAP_UNREADABLE),
        (dict(law_failed=True, law_error="boom"), Status.LAW_FAILED_STOP, Reason.LAW_ERROR),
    ],
)
def test_stops_take_one_status_and_one_reason_and_end_with_their_cause(kw, status, reason):
    sup = Supervisor(AV)
    v = sup.step(obs(0.0, **kw))
    assert (v.status, v.reason) == (status, reason)
    assert sup.step(obs(0.01)).status is Status.FREE
    assert [(e.source, e.target, e.accepted) for e in sup.events] == [
        (Status.FREE, status, True),
        (status, Status.FREE, True),
    ]


def test_emergency_comes_before_any_other_stop():
    sup = Supervisor(AV)
    v = sup.step(obs(0.0, healthy=False, map_age=5.0, obstacle_ahead=True, mav_distance=0.3))
    assert v.status is Status.EMERGENCY


def test_obstacle_memory_ages_a_surface_and_keeps_a_sliding_wall_old():
    mem = ObstacleMemory()
    assert mem.age(np.array([1.0, 0.0, 1.0]), 0.0) == 0.0
    for k in range(50):  # the nearest point slides along a wall at x = 5 as the MAV moves in y
        mem.observe(np.array([[5.0, 0.02 * k, 1.0]]), 0.01 * k)
    assert mem.age(np.array([5.0, 1.0, 1.0]), 0.5) == pytest.approx(0.5)  # as old as its first sighting
    mem.observe(np.array([[9.0, 0.0, 1.0]]), 0.5)
    assert mem.age(np.array([9.0, 0.0, 1.0]), 0.6) == pytest.approx(0.1)  # a new surface, apart
    assert mem.age(np.array([math.nan, 0.0, 0.0]), 0.5) == 0.0


def test_obstacle_memory_reuses_nothing_that_changed():
    mem = ObstacleMemory()
    q = np.array([3.0, 3.0, 1.0])
    assert mem.age(q, 1.0) == 0.0  # nothing known around q
    mem.observe(np.array([[3.2, 3.0, 1.0]]), 1.0)  # a neighbouring cell, first seen now
    assert mem.age(q, 3.0) == pytest.approx(2.0)  # the age around q follows the new cell
    # a read-only batch observed again is known already; a writeable one changed in place is read anew
    frozen = np.array([[7.0, 0.0, 1.0]])
    frozen.flags.writeable = False
    mem.observe(frozen, 4.0)
    mem.observe(frozen, 5.0)
    assert mem.age(frozen[0], 6.0) == pytest.approx(2.0)
    batch = np.array([[11.0, 0.0, 1.0]])
    mem.observe(batch, 6.0)
    batch[0, 0] = 15.0
    mem.observe(batch, 7.0)
    assert mem.age(np.array([15.0, 0.0, 1.0]), 8.0) == pytest.approx(1.0)
    mem.reset()
    assert mem.age(q, 9.0) == 0.0


@pytest.mark.skipif(
    __import__("mpc_teleop.cells_kernel", fromlist=["x"]).cells_kernel() is None, reason="no numba"
)
@pytest.mark.filterwarnings("ignore:invalid value encountered in cast")
def test_obstacle_memory_files_the_same_cells_compiled_or_not():
    """Batches with repeated cells, cell edges, negative and huge coordinates (beyond an int64 cell:
    numpy's path), non-finite rows and read-only arrays: the same cells, first times and order."""
    fast, plain = ObstacleMemory(compiled=True), ObstacleMemory(compiled=False)
    assert fast._kernel is not None and plain._kernel is None
    rng = np.random.default_rng(11)
    for k in range(300):
        batch = rng.normal(0.0, 2.0, (int(rng.integers(0, 90)), 3))
        if len(batch) > 3:
            batch[1] = batch[0]  # the same point twice
            batch[2] = np.round(batch[2] / 0.2) * 0.2  # on a cell edge
        if k % 7 == 0 and len(batch):
            batch[-1] = [np.nan, 0.0, 1.0] if k % 2 else [1e300, -1e300, 0.0]
        if k % 5 == 0:
            batch.flags.writeable = False
        for mem in (fast, plain):
            mem.observe(batch, 0.01 * k)
        assert list(fast.first_seen.items()) == list(plain.first_seen.items())
    assert len(fast.first_seen) > 1000
