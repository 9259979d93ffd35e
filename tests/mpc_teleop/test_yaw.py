import math

import numpy as np
import pytest

from mpc_teleop.operator import YawMode
from mpc_teleop.params import YawParams
from mpc_teleop.path import polyline
from mpc_teleop.trajectory import from_path
from mpc_teleop.yaw import YawController, integrate_desired, path_heading, yaw_rate_command


def test_eq10_integration_wraps():
    assert integrate_desired(0.1, 0.5, 0.01) == pytest.approx(0.105)
    assert integrate_desired(math.pi - 0.001, 1.0, 0.01) == pytest.approx(-math.pi + 0.009)


def test_eq13_wrapped_error_and_saturation():
    # error 0.2 rad, k = 1.5 -> 0.3 rad/s
    assert yaw_rate_command(0.3, 0.1, 1.5, 1.0) == pytest.approx(0.3)
    # from 179 deg to -179 deg is +2 deg, not -358 deg
    assert yaw_rate_command(math.radians(-179), math.radians(179), 1.0, 1.0) == pytest.approx(math.radians(2))
    assert yaw_rate_command(3.0, 0.0, 1.5, 0.6) == pytest.approx(0.6)


def test_eq11_path_heading_follows_direction(straight_trajectory):
    tr = straight_trajectory
    assert path_heading(tr, 500, +1, 50) == pytest.approx(0.0)
    assert abs(path_heading(tr, 500, -1, 50)) == pytest.approx(math.pi)


def test_absolute_and_relative_modes(straight_trajectory):
    tr = straight_trajectory
    y = YawController(YawParams(), 0.01)
    y.reset(0.7, YawMode.ABSOLUTE)
    out = y.step(tr, 500, 1, 0.0, YawMode.ABSOLUTE, 0.7, 1.0)
    assert out.reference == pytest.approx(0.7)  # psi_des(0) = psi_c(0)
    out = y.step(tr, 500, 1, 0.2, YawMode.RELATIVE, 0.7, 1.0)  # entering relative: psi_des(0) = 0
    assert out.desired == pytest.approx(0.002)
    assert out.reference == pytest.approx(0.002)  # + heading 0 along +x


def test_turnaround_keeps_heading_then_follows_back():
    """Section V: at a path reversal while moving, the reference takes the opposite angle; after
    the MAV has been slow for `release_after`, it follows the user input back."""
    tr = from_path(polyline([[0, 0, 1], [6, 0, 1], [0, 0, 1]], corner_radius=1.0))
    p = YawParams()
    y = YawController(p, 0.01)
    y.reset(0.0, YawMode.RELATIVE)
    refs = []
    turn = int(np.argmax(tr.position[:, 0]))
    for k in range(0, tr.n, 1):
        speed = float(np.linalg.norm(tr.velocity[k]))
        refs.append(y.step(tr, k, 1, 0.0, YawMode.RELATIVE, 0.0, speed).reference)
    refs = np.array(refs)
    assert abs(refs[turn - 200]) < 1e-6  # heading +x before the turnaround
    assert abs(refs[turn + 200]) < 1e-6  # still facing +x while flying back (opposite angle)
    # now hold still: after release_after the reference goes back to the path heading (-x)
    out = None
    for _ in range(int(p.release_after / 0.01) + 5):
        out = y.step(tr, tr.n - 300, 1, 0.0, YawMode.RELATIVE, 0.0, 0.0)
    assert out is not None and not out.flipped
    assert abs(out.reference) == pytest.approx(math.pi, abs=1e-6)
