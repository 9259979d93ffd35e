import numpy as np
import pytest

from mpc_teleop.progress import advance, direction, filter_speed, reference, time_multiplier


def test_eq2_first_order_filter_by_hand():
    # alpha = 0.9: 0.9 * 0.5 + 0.1 * 1.0 = 0.55
    assert filter_speed(0.5, 1.0, 0.9) == pytest.approx(0.55)
    assert filter_speed(0.5, 1.0, 1.0) == pytest.approx(0.5)
    assert filter_speed(0.5, 1.0, 0.0) == pytest.approx(1.0)


def test_eq3_time_multiplier_and_direction():
    assert time_multiplier(-0.4, 0.8) == pytest.approx(-0.5)
    assert direction(-0.1, 1) == -1 and direction(0.2, -1) == 1 and direction(0.0, -1) == -1


def test_eq4_to_6_reference_by_hand(straight_trajectory):
    tr = straight_trajectory
    i = 300.0
    p, v, a = tr.sample(i)
    ref = reference(tr, i, mu=0.5, dmu=2.0, stabilizing=False)
    assert np.allclose(ref.position, p)  # eq. (4)
    assert np.allclose(ref.velocity, 0.5 * v)  # eq. (5)
    assert np.allclose(ref.acceleration, 0.25 * a + 2.0 * v)  # eq. (6), exact time scaling
    # at |mu| = 1 it is eq. (6) as printed: mu a + dmu v
    ref1 = reference(tr, i, mu=1.0, dmu=0.3, stabilizing=False)
    assert np.allclose(ref1.acceleration, 1.0 * a + 0.3 * v)
    stab = reference(tr, i, mu=0.01, dmu=0.0, stabilizing=True)
    assert np.allclose(stab.velocity, 0) and np.allclose(stab.acceleration, 0)


def test_reverse_on_a_curve_keeps_the_centripetal_acceleration_inward(pillar_helix):
    _, tr = pillar_helix
    i = tr.n / 2
    p, v, a = tr.sample(i)
    back = reference(tr, i, mu=-1.0, dmu=0.0, stabilizing=False)
    inward = -p[:2] / np.linalg.norm(p[:2])
    assert back.acceleration[:2] @ inward > 0


def test_progress_advances_mu_samples_per_step_within_bounds():
    assert advance(10.0, 0.5, 100) == pytest.approx(10.5)
    assert advance(0.2, -1.0, 100) == 0.0
    assert advance(99.7, 1.0, 100) == 100.0
