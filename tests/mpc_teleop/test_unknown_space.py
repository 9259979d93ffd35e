"""Unknown space fails closed, and the reaction delay lengthens the stopping distance."""

import math

import numpy as np
import pytest

from mpc_teleop.controller import Controller
from mpc_teleop.field import EmptyField
from mpc_teleop.laws.analytic import envelope_speed, stopping_distance
from mpc_teleop.laws.base import Reason, Status
from mpc_teleop.operator import OperatorInput
from mpc_teleop.params import AvoidanceParams, ControllerConfig
from mpc_teleop.state import VehicleState


class SeenUpTo(EmptyField):
    """No obstacle, but nothing observed beyond x = ``edge``."""

    def __init__(self, edge: float) -> None:
        self.edge = edge

    def observed(self, points):
        return np.atleast_2d(points)[:, 0] <= self.edge


def test_delay_worked_by_hand():
    # v tau + v^2 / (2 a) = d: a = 1, tau = 0.5, d = 1.5 -> v = sqrt(0.25 + 3) - 0.5
    assert envelope_speed(1.5, 1.0, 0.5) == pytest.approx(math.sqrt(3.25) - 0.5)
    assert envelope_speed(1.5, 1.0, 0.0) == pytest.approx(math.sqrt(3.0))
    assert stopping_distance(1.0, 1.0, 3.0, 1.2, 0.3) == pytest.approx(max(0.3 + 0.5, 1.8))
    assert stopping_distance(2.0, 1.0, 3.0, 1.2, 0.3) == pytest.approx(0.6 + 2.0)


def fly(tr, law, field, steps, unseen_free=False, x0=5.0, **avoidance):
    cfg = ControllerConfig(law=law, avoidance=AvoidanceParams(unseen_counts_as_free=unseen_free, **avoidance))
    i = float(tr.index_at_arc_length(x0))
    p, _, _ = tr.sample(i)
    p, v = p.copy(), np.zeros(3)
    c = Controller(tr, cfg, initial_state=VehicleState(0.0, p, v))
    c.reset(VehicleState(0.0, p, v), index=i)
    out = None
    reasons = set()
    for k in range(steps):
        out = c.step(VehicleState(k * 0.01, p, v), OperatorInput(1.0), field)
        reasons.add(out.diagnostics.reason)
        v = v + out.command.acceleration * 0.01
        p = p + v * 0.01
    return p, v, out.diagnostics, reasons


@pytest.mark.parametrize("law", ["analytic", "mpc"])
def test_the_mav_stops_d_des_before_the_unseen_path(straight_trajectory, law):
    # nothing is in the way, but the map has seen nothing beyond x = 9 m: the MAV stops near
    # 9 - d_des and says why; counted as free, it flies on
    p, v, d, reasons = fly(straight_trajectory, law, SeenUpTo(9.0), 900)
    assert Reason.PATH_NOT_SEEN in reasons
    assert d.status in (Status.HOLD, Status.BRAKING) and np.linalg.norm(v) < 0.05
    assert 9.0 - p[0] == pytest.approx(1.2, abs=0.1)
    p, _, _, reasons = fly(straight_trajectory, law, SeenUpTo(9.0), 900, unseen_free=True)
    assert p[0] > 12.0 and Reason.PATH_NOT_SEEN not in reasons


class BlindAround(EmptyField):
    """No obstacle and everything observed except a ball of ``radius`` about ``centre`` (the
    cameras' own voxel, which their rays never cross)."""

    def __init__(self, centre, radius: float) -> None:
        self.centre, self.radius = np.asarray(centre, dtype=float), radius

    def observed(self, points):
        return np.linalg.norm(np.atleast_2d(points) - self.centre, axis=1) > self.radius


@pytest.mark.parametrize("law", ["analytic", "mpc"])
def test_the_space_the_mav_is_in_counts_as_observed(straight_trajectory, law):
    # the map has not observed the 0.15 m about the MAV's start: with the MAV's own volume known
    # free it flies; with a body radius of zero the path ahead starts unseen and it waits
    tr = straight_trajectory
    start, _, _ = tr.sample(float(tr.index_at_arc_length(5.0)))
    p, _, _, reasons = fly(tr, law, BlindAround(start, 0.15), 300)
    assert Reason.PATH_NOT_SEEN not in reasons and p[0] > 6.0
    p, v, _, reasons = fly(tr, law, BlindAround(start, 0.15), 300, body_radius=0.0)
    assert Reason.PATH_NOT_SEEN in reasons and p[0] < 5.02 and np.linalg.norm(v) < 0.05
