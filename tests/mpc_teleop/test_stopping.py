import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc_teleop.errors import ConfigError
from mpc_teleop.stopping import (
    max_speed_for_distance,
    quickest_stop,
    stop_distance,
    stop_time,
    stop_within,
)


def test_closed_form_by_hand():
    # v = 1, a = 1, j = 4: trapezoid (1 >= 1/4): T = 1/1 + 1/4 = 1.25 s, D = 1/2 + 1/8 = 0.625 m
    assert stop_time(1.0, 1.0, 4.0) == pytest.approx(1.25)
    assert stop_distance(1.0, 1.0, 4.0) == pytest.approx(0.625)
    # v = 0.2 < a^2/j = 0.25: triangle, T = 2 sqrt(0.2/4), D = 0.2 sqrt(0.05)
    assert stop_time(0.2, 1.0, 4.0) == pytest.approx(2 * math.sqrt(0.05))
    assert stop_distance(0.2, 1.0, 4.0) == pytest.approx(0.2 * math.sqrt(0.05))


@settings(derandomize=True, max_examples=40, deadline=None)
@given(v=st.floats(0.01, 3.0), a=st.floats(0.2, 5.0), j=st.floats(0.5, 50.0))
def test_ruckig_quickest_stop_matches_the_closed_form(v, a, j):
    prof = quickest_stop(v, 0.0, a, j)
    assert prof.feasible
    assert prof.duration == pytest.approx(stop_time(v, a, j), rel=1e-6, abs=1e-6)
    assert prof.distance == pytest.approx(stop_distance(v, a, j), rel=1e-6, abs=1e-6)
    assert max_speed_for_distance(stop_distance(v, a, j), a, j) == pytest.approx(v, rel=1e-6)


def test_stop_within_a_budget_ends_at_rest_there_and_respects_the_limits():
    prof = stop_within(2.0, 1.0, 1.0, 4.0)
    assert prof.feasible and prof.distance == pytest.approx(2.0)
    t = [prof.duration * k / 200 for k in range(201)]
    p, v, acc = prof.at(t)
    assert p[-1] == pytest.approx(2.0, abs=1e-6) and abs(v[-1]) < 1e-6
    assert max(abs(x) for x in acc) <= 1.0 + 1e-9
    assert min(v) >= -1e-9  # never backs up


def test_a_budget_shorter_than_the_quickest_stop_is_infeasible():
    prof = stop_within(0.3, 1.0, 1.0, 4.0)
    assert not prof.feasible and prof.distance == pytest.approx(0.625)


def test_bad_limits_raise():
    with pytest.raises(ConfigError, match="max_jerk"):
        stop_time(1.0, 1.0, 0.0)
    with pytest.raises(ConfigError, match="distance"):
        stop_within(-1.0, 1.0, 1.0, 1.0)
