import numpy as np
import pytest

from mpc_teleop.laws.analytic import AnalyticLaw, braking_speed, stopping_distance
from mpc_teleop.laws.base import LawInput
from mpc_teleop.obstacles import PathScan
from mpc_teleop.params import AvoidanceParams, ControllerConfig


def test_eq15_stopping_distance_by_hand():
    # v_c = 2 m/s, a_stop = 1: 4 / 2 = 2 m > d_act - d_des = 1.8 m
    assert stopping_distance(2.0, 1.0, 3.0, 1.2) == pytest.approx(2.0)
    # v_c = 1 m/s: 0.5 m < 1.8 m -> early braking over 1.8 m
    assert stopping_distance(1.0, 1.0, 3.0, 1.2) == pytest.approx(1.8)


def test_eq16_braking_speed_by_hand():
    # 1 - 1 * 0.01 / (2 * 1.8) = 0.997222...
    assert braking_speed(1.0, 1.8, 0.01) == pytest.approx(1 - 0.01 / 3.6)
    assert braking_speed(0.0, 1.8, 0.01) == 0.0


def _input(distance, vf=1.0, vc=1.0, previous=1.0, s=1):
    scan = PathScan(
        found=np.isfinite(distance),
        direction=s,
        index=500.0,
        path_distance=distance - 1.2,
        obstacle=np.array([distance, 0, 0]),
        mav_distance=distance,
        clearance=distance,
        free_index=499.0,
    )
    return LawInput(0.0, vf, s, vc, vc, 0.0, scan, previous, np.zeros(3), 0.0)


@pytest.mark.parametrize("literal", [False, True])
def test_three_regimes(literal, straight_trajectory):
    cfg = ControllerConfig(avoidance=AvoidanceParams(literal_eq16=literal))
    law = AnalyticLaw(cfg, straight_trajectory)
    free = law.step(_input(float("inf")))
    assert free.speed == 1.0 and not free.avoidance_active
    far = law.step(_input(3.1))  # 3.1 > d_stop + d_des = 3.0: unchanged
    assert far.speed == 1.0 and not far.avoidance_active
    braking = law.step(_input(2.5))
    assert braking.avoidance_active and braking.status == "braking"
    if literal:
        assert braking.speed == pytest.approx(1 - 0.01 / 3.6)  # eq. (16) with d_stop = 1.8
    else:
        # a_env = min(1, 1 / (2 * 1.8)) = 0.2778; left 1.3 m: sqrt(2 * 0.2778 * 1.3) = 0.8498
        assert braking.speed == pytest.approx(np.sqrt(2 / 3.6 * 1.3))
    hold = law.step(_input(1.1))
    assert hold.speed == 0.0 and hold.status == "hold"


def test_never_faster_than_the_operator(straight_trajectory):
    law = AnalyticLaw(ControllerConfig(), straight_trajectory)
    d = law.step(_input(2.5, vf=0.3, vc=1.0, previous=1.0))
    assert d.speed == pytest.approx(0.3)


def test_envelope_starts_at_d_act_at_full_speed_and_lets_a_mav_at_rest_creep_on(straight_trajectory):
    law = AnalyticLaw(ControllerConfig(), straight_trajectory)
    # at d_mav_obs = d_act the envelope equals v_max: no speed jump when braking begins
    assert law.step(_input(3.0 - 1e-9)).speed == pytest.approx(1.0)
    # a MAV at rest 2 m from the obstacle may still approach d_des (the printed law would trap it)
    at_rest = law.step(_input(2.0, vf=0.3, vc=0.0, previous=0.0))
    assert at_rest.speed == pytest.approx(0.3)
    literal = AnalyticLaw(ControllerConfig(avoidance=AvoidanceParams(literal_eq16=True)), straight_trajectory)
    assert literal.step(_input(2.0, vf=0.3, vc=0.0, previous=0.0)).speed == 0.0


def test_envelope_uses_a_stop_when_the_activation_zone_is_short(straight_trajectory):
    cfg = ControllerConfig(avoidance=AvoidanceParams(activation_distance=1.5, desired_distance=1.2))
    law = AnalyticLaw(cfg, straight_trajectory)
    # a_env = min(1, 1 / 0.6) = 1 = a_stop; d_stop = 0.5 m: left 0.32 m -> sqrt(0.64) = 0.8
    assert law.step(_input(1.52)).speed == pytest.approx(0.8)


def test_ours_accumulates_braking_when_the_mav_lags(straight_trajectory):
    """With the MAV lagging its reference (v_c stays 1 m/s), the literal law keeps asking ~1 m/s."""
    ours = AnalyticLaw(ControllerConfig(), straight_trajectory)
    literal = AnalyticLaw(ControllerConfig(avoidance=AvoidanceParams(literal_eq16=True)), straight_trajectory)
    v_ours = v_lit = 1.0
    for k in range(100):
        dist = 3.0 - 0.01 * k
        v_ours = ours.step(_input(dist, vf=1.0, vc=1.0, previous=v_ours)).speed
        v_lit = literal.step(_input(dist, vf=1.0, vc=1.0, previous=v_lit)).speed
    assert v_lit == pytest.approx(1 - 0.01 / 3.6)
    assert v_ours < 0.8
