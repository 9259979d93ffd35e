"""The simulated IMU against hand-worked readings and its noise statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hardware.sim.imu import Imu, ImuParams, SensorConfigError, body_rates
from hardware.sim.plant import PlantParams, QuadrotorPlant
from mpc_teleop.state import AttitudeCommand

QUIET = ImuParams(
    accel_noise=0.0,
    accel_bias=0.0,
    accel_bias_walk=0.0,
    gyro_noise=0.0,
    gyro_bias=0.0,
    gyro_bias_walk=0.0,
    attitude_noise=0.0,
    attitude_error=0.0,
    yaw_noise=0.0,
    yaw_error=0.0,
)


def test_hover_reads_gravity_up() -> None:
    plant = QuadrotorPlant(PlantParams(), np.zeros(3))
    s = Imu(QUIET).read(plant)
    np.testing.assert_allclose(s.specific_force, [0.0, 0.0, 9.81])
    np.testing.assert_allclose(s.angular_rate, 0.0)


def test_tilted_specific_force_is_in_body_frame() -> None:
    # pitch 30 deg nose down, thrust along body z accelerating the MAV forward at g tan(30 deg):
    # f_b = R^T (a + g e3) = (0, 0, g / cos 30) in the body frame.
    plant = QuadrotorPlant(PlantParams(), np.zeros(3), yaw=0.7)
    plant.pitch = math.radians(30)
    a_h = 9.81 * math.tan(plant.pitch)
    plant.acceleration = np.array([a_h * math.cos(0.7), a_h * math.sin(0.7), 0.0])
    s = Imu(QUIET).read(plant)
    np.testing.assert_allclose(s.specific_force, [0.0, 0.0, 9.81 / math.cos(plant.pitch)], atol=1e-9)
    assert s.pitch == pytest.approx(plant.pitch) and s.yaw == pytest.approx(0.7)


def test_body_rates_worked_values() -> None:
    # pure yaw rate with 90 deg roll shows up on body y
    np.testing.assert_allclose(body_rates(math.pi / 2, 0.0, 0.0, 0.0, 1.0), [0.0, 1.0, 0.0], atol=1e-12)
    # pure yaw rate level: body z
    np.testing.assert_allclose(body_rates(0.0, 0.0, 0.0, 0.0, 0.5), [0.0, 0.0, 0.5])
    # roll rate at pitch 0: body x
    np.testing.assert_allclose(body_rates(0.3, 0.0, 0.2, 0.0, 0.0), [0.2, 0.0, 0.0])


def test_noise_and_bias_statistics_seeded() -> None:
    params = ImuParams(accel_bias_walk=0.0, gyro_bias_walk=0.0)
    plant = QuadrotorPlant(PlantParams(), np.zeros(3))
    imu = Imu(params, seed=3)
    bias = imu.accel_bias.copy()
    forces = []
    for k in range(4000):
        plant.time = k * 0.01
        forces.append(imu.read(plant).specific_force)
    f = np.array(forces)
    np.testing.assert_allclose(f.mean(axis=0), bias + [0, 0, 9.81], atol=4 * 0.04 / math.sqrt(4000) + 1e-6)
    np.testing.assert_allclose(f.std(axis=0), 0.04, rtol=0.1)


def test_seeded_reproducible_and_rate() -> None:
    plant = QuadrotorPlant(PlantParams(), np.zeros(3))
    a, b = Imu(seed=7), Imu(seed=7)
    assert np.array_equal(a.read(plant).specific_force, b.read(plant).specific_force)
    imu = Imu(ImuParams(rate_hz=50.0))
    got = 0
    for _ in range(100):  # 1 s at 100 Hz
        got += imu.measure(plant) is not None
        plant.step(AttitudeCommand(1.68 * 9.81, 0.0, 0.0, 0.0), 0.01)
    assert got == 50


def test_bad_params_raise() -> None:
    with pytest.raises(SensorConfigError, match="rate_hz"):
        ImuParams(rate_hz=0.0)
    with pytest.raises(SensorConfigError, match="accel_noise"):
        ImuParams(accel_noise=-1.0)
