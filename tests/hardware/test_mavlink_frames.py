"""The NED/FRD <-> ENU/FLU boundary, against hand-worked cases and seeded random attitudes."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware.mavlink.frames import (
    body_rates_for_yaw_rate,
    controller_quaternion,
    convert,
    mavlink_attitude,
    yaw_rate_from_body_rate,
)
from mpc_teleop.state import euler, matrix_quaternion, quaternion, quaternion_matrix, rotation

angles = st.floats(-1.2, 1.2)
yaws = st.floats(-math.pi + 1e-3, math.pi - 1e-3)


def test_world_vectors_by_hand():
    v, _ = convert(vector=[1.0, 0.0, 0.0])  # 1 m north in NED
    assert np.allclose(v, [0.0, 1.0, 0.0])  # is 1 m north (y) in ENU
    v, _ = convert(vector=[0.0, 2.0, -3.0])  # 2 m east, 3 m up
    assert np.allclose(v, [2.0, 0.0, 3.0])
    batch, _ = convert(vector=[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    assert np.allclose(batch, [[2.0, 1.0, -3.0], [5.0, 4.0, -6.0]])


def test_level_headings_by_hand():
    # facing east: ENU yaw 0, NED yaw +90 deg (clockwise from north)
    q = controller_quaternion(0.0, 0.0, 0.0)
    _, _, yaw_ned = euler(quaternion_matrix(q))
    assert math.isclose(yaw_ned, math.pi / 2, abs_tol=1e-12)
    # facing north: ENU yaw +90 deg, NED yaw 0: the identity quaternion
    assert np.allclose(controller_quaternion(0.0, 0.0, math.pi / 2), [1.0, 0.0, 0.0, 0.0])


def test_tilts_by_hand():
    # FLU pitch +0.2 is nose down; in FRD nose down is pitch -0.2. Roll keeps its sign (left side up
    # about x forward in FLU == right wing down about x forward in FRD).
    roll_ned, pitch_ned, _ = euler(quaternion_matrix(controller_quaternion(0.1, 0.2, math.pi / 2)))
    assert math.isclose(pitch_ned, -0.2, abs_tol=1e-12)
    assert math.isclose(roll_ned, 0.1, abs_tol=1e-12)


@settings(derandomize=True, max_examples=200)
@given(angles, angles, yaws)
def test_round_trip(roll, pitch, yaw):
    r_back = mavlink_attitude(controller_quaternion(roll, pitch, yaw))
    assert np.allclose(r_back, (roll, pitch, yaw), atol=1e-9)
    # the conversion is an involution on rotations
    r = rotation(roll, pitch, yaw)
    _, once = convert(rotation=r)
    _, twice = convert(rotation=once)
    assert np.allclose(twice, r, atol=1e-12)
    # thrust direction: body z up (FLU) is minus body z down (FRD), in the same physical direction
    ned_thrust, _ = convert(vector=r[:, 2])
    assert np.allclose(-once[:, 2], ned_thrust, atol=1e-12)
    assert np.allclose(quaternion_matrix(matrix_quaternion(once)), once, atol=1e-9)


@settings(derandomize=True, max_examples=100)
@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), yaws, st.floats(-1.0, 1.0))
def test_yaw_rate_through_body_rates(roll, pitch, yaw, rate):
    q = controller_quaternion(roll, pitch, yaw)
    pqr = body_rates_for_yaw_rate(rate, q)
    assert math.isclose(float(np.linalg.norm(pqr)), abs(rate), abs_tol=1e-12)
    assert math.isclose(yaw_rate_from_body_rate(pqr[2], q), rate, abs_tol=1e-9)


def test_level_yaw_rate_sign():
    # counter-clockwise from above (ENU +) is a negative yaw rate about body z down
    assert np.allclose(body_rates_for_yaw_rate(0.3, controller_quaternion(0.0, 0.0, 1.0)), [0.0, 0.0, -0.3])


def test_project_quaternion_by_hand():
    """[w, x, y, z]: a quarter turn about z up is (cos 45, 0, 0, sin 45); the roll/pitch/yaw order
    is R = Rz(yaw) Ry(pitch) Rx(roll)."""
    assert np.allclose(quaternion(0.0, 0.0, math.pi / 2), [math.sqrt(0.5), 0, 0, math.sqrt(0.5)])
    assert np.allclose(quaternion(math.pi / 2, 0.0, 0.0), [math.sqrt(0.5), math.sqrt(0.5), 0, 0])
    # nose down 90 deg maps body x (forward) to world -z
    assert np.allclose(rotation(0.0, math.pi / 2, 0.0) @ [1, 0, 0], [0, 0, -1])
    r = rotation(0.1, -0.2, 0.3)
    assert np.allclose(r, rotation(0, 0, 0.3) @ rotation(0, -0.2, 0) @ rotation(0.1, 0, 0))
    assert np.allclose(euler(r), (0.1, -0.2, 0.3))
    assert np.allclose(quaternion_matrix(quaternion(0.1, -0.2, 0.3)), r)
    q = matrix_quaternion(r)
    assert q[0] >= 0 and np.allclose(q, quaternion(0.1, -0.2, 0.3))
