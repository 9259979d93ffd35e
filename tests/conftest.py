"""Named scenarios shared by the tests: a wall ahead, a helix around a pillar, an obstacle inside the
emergency distance, a reversal during braking; and every compiled kernel compiled once before the
first test (:mod:`hardware.warmup`), so that no test's subprocess spends its first seconds
compiling while a peer's clock runs."""

from __future__ import annotations

import numpy as np
import pytest

from hardware.sim.operators import ScriptedOperator, Segment
from hardware.sim.scenarios import Scenario
from hardware.sim.world import Box, Cylinder, World
from mpc_teleop.params import ControllerConfig
from mpc_teleop.path import helix, polyline
from mpc_teleop.trajectory import Trajectory, from_path
from perception.distance_field import GridDistanceField

BOUNDS = ((-2.0, -6.0, -0.5), (30.0, 6.0, 6.0))


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels() -> None:
    """Compile (or load from numba's on-disk cache) every kernel once, in this process: the
    processes the tests start then load them from the cache instead of compiling them (the
    renderer's kernels take over 10 s to compile on a fresh install)."""
    from hardware.warmup import compile_kernels

    compile_kernels()


def straight(length: float = 20.0, z: float = 2.0, speed: float = 1.0) -> Trajectory:
    """A straight trajectory along +x from the origin at height z."""
    return from_path(polyline([[0.0, 0.0, z], [length, 0.0, z]], corner_radius=1.0), reference_speed=speed)


def wall_world(wall_x: float = 12.0) -> World:
    """A wall across the path at x = wall_x (its near face), and a floor."""
    return World(
        (
            Box((wall_x, -5.0, 0.0), (wall_x + 0.4, 5.0, 5.0), "wall"),
            Box((-2, -6, -0.5), (30, 6, 0.0), "floor"),
        ),
        BOUNDS,
        "wall-ahead",
    )


def field_of(world: World, resolution: float = 0.1) -> GridDistanceField:
    return world.distance_field(resolution, BOUNDS)


def scenario(
    world: World, trajectory: Trajectory, segments: list[Segment], duration: float, name: str = "test"
) -> Scenario:
    return Scenario(name, "", world, trajectory, ScriptedOperator(segments), duration)


@pytest.fixture(scope="session")
def config() -> ControllerConfig:
    return ControllerConfig()


@pytest.fixture(scope="session")
def straight_trajectory() -> Trajectory:
    return straight()


@pytest.fixture(scope="session")
def wall_ahead() -> Scenario:
    """Full speed toward a wall across the path."""
    return scenario(wall_world(), straight(), [Segment(0.5, 1.0)], 20.0, "wall-ahead")


@pytest.fixture(scope="session")
def reversal_during_braking() -> Scenario:
    """Full speed toward the wall, the operator reverses while the law is braking."""
    return scenario(wall_world(), straight(), [Segment(0.5, 1.0), Segment(9.5, -1.0)], 16.0, "reversal")


@pytest.fixture(scope="session")
def emergency_start() -> Scenario:
    """The MAV starts 0.45 m from a wall across the path (inside d_safe = 0.6 m), operator pushing on."""
    world = wall_world(wall_x=0.45)
    return scenario(world, straight(), [Segment(0.0, 1.0), Segment(6.0, -1.0)], 10.0, "emergency")


@pytest.fixture(scope="session")
def pillar_helix() -> tuple[World, Trajectory]:
    world = World((Cylinder(0.0, 0.0, 0.4, 0.0, 6.0, "pillar"),), ((-6, -6, -0.5), (6, 6, 6)), "pillar")
    tr = from_path(helix([0.0, 0.0, 1.5], 3.0, 1.0, 1.0))
    return world, tr


def flight_speeds(series: dict[str, np.ndarray]) -> np.ndarray:
    return np.asarray(series["speed"])
