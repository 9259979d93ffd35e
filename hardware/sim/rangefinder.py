"""Simulated downward laser telemeter (section IV-A: "a laser telemeter pointing downward for
altitude measurement").

The beam leaves the body origin along the body's -z axis; the range is the distance to the first
surface it meets in the :class:`~hardware.sim.world.World` (the floor, or a crate or shelf below the
MAV), plus white noise. Beyond ``max_range`` or under ``min_range`` there is no reading (None), as a
real telemeter reports out of range. Samples come at ``rate_hz`` whatever the caller's rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from mpc_teleop.state import rotation
from perception.messages import RangeSample

from .camera import ray_box, ray_cylinder
from .imu import SampleClock, SensorConfigError
from .world import Box, World


@dataclass(frozen=True)
class RangefinderParams:
    """The telemeter (defaults: a small indoor lidar range finder)."""

    rate_hz: float = 20.0  # Hz
    noise: float = 0.02  # std of a range, m
    min_range: float = 0.05  # m
    max_range: float = 12.0  # m

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise SensorConfigError(f"RangefinderParams.{f.name} = {value!r}: expected a finite number")
            if value < 0 or (f.name in ("rate_hz", "max_range") and value <= 0):
                raise SensorConfigError(f"RangefinderParams.{f.name} = {value!r}: out of range")
        if self.min_range >= self.max_range:
            raise SensorConfigError(
                f"RangefinderParams: min_range {self.min_range} must be below max_range {self.max_range}"
            )


def cast(world: World, origin: np.ndarray, direction: np.ndarray) -> float:
    """Distance from ``origin`` along the unit ``direction`` to the first surface (inf: none)."""
    dirs = np.asarray(direction, dtype=float).reshape(1, 3)
    with np.errstate(divide="ignore"):
        inv = 1.0 / dirs
    best = math.inf
    for o in world.obstacles:
        if isinstance(o, Box):
            t = ray_box(origin, inv, np.asarray(o.lo), np.asarray(o.hi))
        else:
            t = ray_cylinder(origin, dirs, o)
        best = min(best, float(t[0]))
    return best


class Rangefinder:
    """The downward telemeter over ``world``.

    Args:
        world: what the beam can hit.
        params: rate, noise and range limits.
        seed: seed of its noise.
    """

    def __init__(self, world: World, params: RangefinderParams | None = None, seed: int = 0) -> None:
        self.world = world
        self.params = params or RangefinderParams()
        self.rng = np.random.default_rng(seed)
        self._clock = SampleClock(1.0 / self.params.rate_hz)

    def read(self, plant: Any) -> RangeSample | None:
        """The reading of the plant's current pose (None: out of range)."""
        p = self.params
        s = plant.true_state()
        beam = rotation(s.roll, s.pitch, s.yaw) @ np.array([0.0, 0.0, -1.0])
        r = cast(self.world, np.asarray(s.position, dtype=float), beam) + p.noise * float(
            self.rng.standard_normal()
        )
        if not p.min_range <= r <= p.max_range:
            return None
        return RangeSample(float(plant.time), float(r))

    def measure(self, plant: Any) -> RangeSample | None:
        """The reading due at the plant's time, or None (between samples, or out of range)."""
        return self.read(plant) if self._clock.due(float(plant.time)) else None
