import numpy as np
import pytest

from mpc_teleop.errors import TrajectoryError
from mpc_teleop.path import helix, polyline
from mpc_teleop.trajectory import Trajectory, from_path


def finite_difference(x, ts):
    return np.diff(x, axis=0) / ts


def test_straight_ramp_respects_limits_and_reaches_cruise():
    tr = from_path(polyline([[0, 0, 1], [10, 0, 1]], corner_radius=1.0), max_acceleration=0.5, max_jerk=1.0)
    speed = np.linalg.norm(tr.velocity, axis=1)
    assert speed[0] == pytest.approx(0.0) and speed[-1] == pytest.approx(0.0, abs=1e-6)
    assert speed.max() == pytest.approx(1.0, abs=1e-6)
    acc = finite_difference(tr.velocity[:, 0], tr.timestep)
    assert np.abs(acc).max() <= 0.5 * 0.7 + 1e-3
    jerk = finite_difference(acc, tr.timestep)
    assert np.abs(jerk).max() <= 1.0 + 1e-2
    assert tr.length == pytest.approx(10.0, abs=1e-6)
    assert np.allclose(tr.position[-1], [10, 0, 1], atol=1e-6)


def test_corner_is_rounded_within_the_acceleration_limit():
    tr = from_path(polyline([[0, 0, 1], [10, 0, 1], [10, 10, 1]], corner_radius=1.0), max_acceleration=0.5)
    acc = np.linalg.norm(tr.acceleration, axis=1)
    assert acc.max() <= 0.5 + 1e-6
    # the corner's arc radius fits v^2 / r <= 0.35: with r = 1 m the leg slows below 1 m/s
    assert np.linalg.norm(tr.velocity, axis=1).max() == pytest.approx(np.sqrt(0.35 * 1.0), rel=1e-3)
    # the path passes inside the sharp corner
    d = np.linalg.norm(tr.position[:, :2] - [10, 0], axis=1)
    assert d.min() > 0.3


def test_turnaround_stops_and_doubles_back():
    p = polyline([[0, 0, 1], [5, 0, 1], [2, 0, 1]], corner_radius=1.0)
    assert p.stops == (pytest.approx(5.0),)
    tr = from_path(p)
    k = int(np.argmax(tr.position[:, 0]))
    assert tr.position[k, 0] == pytest.approx(5.0, abs=1e-3)
    assert np.linalg.norm(tr.velocity[k]) < 1e-3


def test_helix_geometry():
    tr = from_path(helix([0, 0, 1], radius=3.0, pitch=1.0, turns=1.0))
    r = np.hypot(tr.position[:, 0], tr.position[:, 1])
    assert np.allclose(r, 3.0, atol=2e-3)
    assert tr.position[-1, 2] == pytest.approx(2.0, abs=1e-3)
    assert tr.length == pytest.approx(np.hypot(2 * np.pi * 3, 1.0), rel=1e-4)


def test_sample_interpolates_fractional_index(straight_trajectory):
    tr = straight_trajectory
    p0, v0, _ = tr.sample(100)
    p1, v1, _ = tr.sample(101)
    p, v, _ = tr.sample(100.25)
    assert np.allclose(p, 0.75 * p0 + 0.25 * p1)
    assert np.allclose(v, 0.75 * v0 + 0.25 * v1)
    assert np.allclose(tr.sample(-5)[0], tr.position[0]) and np.allclose(tr.sample(1e9)[0], tr.position[-1])


def test_arc_length_inverse(straight_trajectory):
    tr = straight_trajectory
    for s in (0.0, 0.3, 7.7, tr.length):
        assert tr.arc_length_at(float(tr.index_at_arc_length(s))) == pytest.approx(s, abs=1e-6)


def test_save_load_round_trip(tmp_path, straight_trajectory):
    f = tmp_path / "t.csv"
    straight_trajectory.save(f)
    back = Trajectory.load(f)
    assert np.allclose(back.position, straight_trajectory.position, atol=1e-6)
    assert back.timestep == straight_trajectory.timestep


def _corrupt(tmp_path, tr, line_no, text):
    f = tmp_path / "t.csv"
    tr.save(f)
    lines = f.read_text().splitlines()
    lines[line_no - 1] = text
    f.write_text("\n".join(lines) + "\n")
    return f


@pytest.mark.parametrize(
    ("line", "text", "message"),
    [
        (10, "0.03,0,0,nan,0,0,0,0,0,0", ":10: z is not finite"),
        (10, "0.05,0,0,2,0,0,0,0,0,0", ":10: t = 0.05 but timestep"),
        (10, "0.03,0,0,2,0,0", ":10: expected 10 values"),
        (10, "0.03,0,0,two,0,0,0,0,0,0", ":10: z = 'two' is not a number"),
        (1, "# some other format", ":1: expected first line"),
        (2, "# timestep = fast", ":2: timestep = 'fast' is not a number"),
    ],
)
def test_malformed_file_names_the_line(tmp_path, straight_trajectory, line, text, message):
    f = _corrupt(tmp_path, straight_trajectory, line, text)
    with pytest.raises(TrajectoryError, match=message.replace("(", r"\(")):
        Trajectory.load(f)


def test_limits_and_jumps_are_refused(straight_trajectory):
    tr = straight_trajectory
    base = dict(timestep=tr.timestep, reference_speed=1.0, max_acceleration=0.5, max_jerk=1.0)
    vel = tr.velocity.copy()
    vel[50, 0] = 1.5
    with pytest.raises(TrajectoryError, match="sample 50: speed 1.5"):
        Trajectory(position=tr.position, velocity=vel, acceleration=tr.acceleration, **base)
    acc = tr.acceleration.copy()
    acc[60, 2] = 3.0
    with pytest.raises(TrajectoryError, match="sample 60: acceleration"):
        Trajectory(position=tr.position, velocity=tr.velocity, acceleration=acc, **base)
    pos = tr.position.copy()
    pos[500:, 1] += 0.5
    with pytest.raises(TrajectoryError, match="sample 500: position jumps"):
        Trajectory(position=pos, velocity=tr.velocity, acceleration=tr.acceleration, **base)
    with pytest.raises(TrajectoryError, match="at least 2 samples"):
        Trajectory(position=pos[:1], velocity=tr.velocity[:1], acceleration=tr.acceleration[:1], **base)


def test_bad_paths_are_refused():
    with pytest.raises(TrajectoryError, match="at least 2 vertices"):
        polyline([[0, 0, 0]], corner_radius=1)
    with pytest.raises(TrajectoryError, match="coincide"):
        polyline([[0, 0, 0], [0, 0, 0]], corner_radius=1)
    with pytest.raises(TrajectoryError, match="finite"):
        polyline([[0, 0, 0], [1, np.nan, 0]], corner_radius=1)
