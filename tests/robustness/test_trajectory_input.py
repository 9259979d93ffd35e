"""Every declared limit of a trajectory file is checked against its samples, with tolerances that
scale with the timestep; a trajectory faster than the controller's limits is refused."""

from __future__ import annotations

import numpy as np
import pytest

from mpc_teleop.controller import Controller
from mpc_teleop.errors import ConfigError, TrajectoryError
from mpc_teleop.params import ControllerConfig
from mpc_teleop.trajectory import Trajectory
from tests.conftest import straight


def _write(tmp_path, rows, ts=0.01, v_ref=1.0, a_max=0.5, jerk=1.0, name="t.csv"):
    head = [
        "# mpc-teleop trajectory v1",
        f"# timestep = {ts}",
        f"# reference_speed = {v_ref}",
        f"# max_acceleration = {a_max}",
        f"# max_jerk = {jerk}",
        "t,x,y,z,vx,vy,vz,ax,ay,az",
    ]
    f = tmp_path / name
    f.write_text("\n".join(head + [",".join(f"{x:.12g}" for x in r) for r in rows]) + "\n")
    return f


def _rows(position, velocity, acceleration, ts):
    t = np.arange(len(position)) * ts
    return np.column_stack([t, position, velocity, acceleration])


def test_velocity_column_changing_faster_than_the_limit_is_refused(tmp_path):
    n, ts = 50, 0.01
    v = np.zeros((n, 3))
    v[25:, 0] = 0.5  # a step of 0.5 m/s in one sample: 50 m/s^2 against 0.5
    p = np.zeros((n, 3))
    p[1:, 0] = np.cumsum(0.5 * (v[:-1, 0] + v[1:, 0]) * ts)
    f = _write(tmp_path, _rows(p, v, np.zeros((n, 3)), ts))
    with pytest.raises(TrajectoryError, match="sample 25: velocity changes at 50"):
        Trajectory.load(f)


def test_tolerance_scales_with_the_timestep(tmp_path):
    # timestep 1e-4 with x = k * 0.00102: 10 m/s hidden in the positions, zero velocity columns
    n, ts = 200, 1e-4
    p = np.zeros((n, 3))
    p[:, 0] = np.arange(n) * 0.00102
    f = _write(tmp_path, _rows(p, np.zeros((n, 3)), np.zeros((n, 3)), ts), ts=ts)
    with pytest.raises(TrajectoryError, match="sample 1: position jumps"):
        Trajectory.load(f)


def test_positions_and_velocities_must_agree(tmp_path):
    tr = straight(length=5.0)
    pos = tr.position.copy()
    pos[:, 1] += np.linspace(0.0, 0.05, len(pos))  # a slow sideways drift no velocity accounts for
    f = _write(tmp_path, _rows(pos, tr.velocity, tr.acceleration, tr.timestep))
    with pytest.raises(TrajectoryError, match="positions drift .* m from the integrated velocities"):
        Trajectory.load(f)


def test_zero_timestep_and_huge_limits_are_refused(tmp_path):
    rows = np.zeros((3, 10))
    with pytest.raises(TrajectoryError, match=r":2: timestep = 1e-12: allowed range"):
        Trajectory.load(_write(tmp_path, rows, ts=1e-12))
    tr = straight(length=5.0)
    rows = _rows(tr.position, tr.velocity, tr.acceleration, tr.timestep)
    with pytest.raises(TrajectoryError, match=r":3: reference_speed = 1000000.0: allowed range"):
        Trajectory.load(_write(tmp_path, rows, v_ref=1e6))
    with pytest.raises(TrajectoryError, match="allowed range"):
        Trajectory(tr.timestep, tr.position, tr.velocity, tr.acceleration, 1e6, 0.5, 1.0)
    with pytest.raises(TrajectoryError, match="positive number"):
        Trajectory(True, tr.position, tr.velocity, tr.acceleration, 1.0, 0.5, 1.0)  # type: ignore[arg-type]


def test_a_huge_cell_is_not_echoed_whole(tmp_path):
    tr = straight(length=2.0)
    f = tmp_path / "big.csv"
    tr.save(f)
    lines = f.read_text().splitlines()
    lines[8] = "0.02," + "1" * 5_000_000 + "x,0,2,0,0,0,0,0,0"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(TrajectoryError, match=r":9: x = '111") as exc:
        Trajectory.load(f)
    assert len(str(exc.value)) < 300


def test_unknown_or_repeated_header_fields_are_refused(tmp_path):
    tr = straight(length=2.0)
    f = tmp_path / "h.csv"
    tr.save(f)
    lines = f.read_text().splitlines()
    f.write_text("\n".join([*lines[:2], "# timestep = 0.01", *lines[2:]]) + "\n")
    with pytest.raises(TrajectoryError, match=":3: header field 'timestep' given twice"):
        Trajectory.load(f)
    f.write_text("\n".join([*lines[:2], "# speed = 3", *lines[2:]]) + "\n")
    with pytest.raises(TrajectoryError, match=":3: unknown header field 'speed'"):
        Trajectory.load(f)


def test_directories_and_fifos_are_refused(tmp_path):
    import os

    with pytest.raises(TrajectoryError, match="is a directory"):
        Trajectory.load(tmp_path)
    fifo = tmp_path / "fifo.csv"
    os.mkfifo(fifo)
    with pytest.raises(TrajectoryError, match="not a regular file"):
        Trajectory.load(fifo)


def test_a_trajectory_faster_than_the_controller_is_refused():
    fast = straight(length=30.0, speed=3.0)  # valid on its own terms, v_ref = 3 m/s
    cfg = ControllerConfig(law="analytic")  # max_speed = reference_speed = 1 m/s
    with pytest.raises(ConfigError, match="flown at up to 3 m/s, over speed.max_speed"):
        Controller(fast, cfg)
    slow = straight(length=10.0, speed=0.5)  # slower than the configuration's v_ref: flown slower
    Controller(slow, cfg)
