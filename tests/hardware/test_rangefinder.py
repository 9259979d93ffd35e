"""The simulated downward telemeter: ranges to the floor and to what stands on it, tilt, limits, rate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hardware.sim.imu import SensorConfigError
from hardware.sim.plant import PlantParams, QuadrotorPlant
from hardware.sim.rangefinder import Rangefinder, RangefinderParams
from hardware.sim.world import Box, Cylinder, World, hall

QUIET = RangefinderParams(noise=0.0)
ROOM = World(
    (
        *hall((10.0, 10.0, 5.0)),
        Box((2.0, 2.0, 0.0), (3.0, 3.0, 1.2), "crate"),
        Cylinder(7.0, 7.0, 0.5, 0.0, 2.0, "drum"),
    ),
    ((0.0, 0.0, 0.0), (10.0, 10.0, 5.0)),
)


def plant_at(x: float, y: float, z: float, roll: float = 0.0, pitch: float = 0.0) -> QuadrotorPlant:
    plant = QuadrotorPlant(PlantParams(), np.array([x, y, z]), yaw=0.4)
    plant.roll, plant.pitch = roll, pitch
    return plant


def test_ranges_to_the_floor_and_to_obstacles_below() -> None:
    rf = Rangefinder(ROOM, QUIET)
    assert rf.read(plant_at(5.0, 5.0, 1.8)).range == pytest.approx(1.8)
    assert rf.read(plant_at(2.5, 2.5, 1.8)).range == pytest.approx(0.6)  # the crate's top
    assert rf.read(plant_at(7.0, 7.0, 3.0)).range == pytest.approx(1.0)  # the drum's lid


def test_tilt_lengthens_the_beam() -> None:
    rf = Rangefinder(ROOM, QUIET)
    roll = math.radians(20)
    r = rf.read(plant_at(5.0, 5.0, 2.0, roll=roll)).range
    assert r == pytest.approx(2.0 / math.cos(roll))
    r = rf.read(plant_at(5.0, 5.0, 2.0, roll=0.1, pitch=-0.2)).range
    assert r * math.cos(0.1) * math.cos(-0.2) == pytest.approx(2.0)


def test_out_of_range_gives_nothing() -> None:
    rf = Rangefinder(ROOM, RangefinderParams(noise=0.0, max_range=1.5))
    assert rf.read(plant_at(5.0, 5.0, 2.0)) is None
    assert rf.read(plant_at(5.0, 5.0, 1.0)) is not None
    assert Rangefinder(World((), ((0, 0, 0), (1, 1, 1))), QUIET).read(plant_at(0.5, 0.5, 0.5)) is None


def test_noise_and_rate() -> None:
    rf = Rangefinder(ROOM, RangefinderParams(noise=0.02, rate_hz=20.0), seed=3)
    plant = plant_at(5.0, 5.0, 1.5)
    readings = []
    for k in range(2000):
        plant.time = k * 0.01
        s = rf.measure(plant)
        if s is not None:
            readings.append(s.range)
    assert len(readings) == 400  # 20 s at 20 Hz: every 5th 100 Hz step
    assert np.mean(readings) == pytest.approx(1.5, abs=0.003)
    assert np.std(readings) == pytest.approx(0.02, rel=0.1)


def test_bad_params() -> None:
    with pytest.raises(SensorConfigError, match="rate_hz"):
        RangefinderParams(rate_hz=0.0)
    with pytest.raises(SensorConfigError, match="min_range"):
        RangefinderParams(min_range=5.0, max_range=4.0)
