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

from .camera import ray_cylinder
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


def _box_arrays(world: World) -> tuple[np.ndarray, np.ndarray]:
    """The world's boxes as (B, 3) arrays of their lower and upper corners, m."""
    boxes = [o for o in world.obstacles if isinstance(o, Box)]
    lo = np.array([b.lo for b in boxes], dtype=float).reshape(-1, 3)
    hi = np.array([b.hi for b in boxes], dtype=float).reshape(-1, 3)
    return lo, hi


def cast(
    world: World,
    origin: np.ndarray,
    direction: np.ndarray,
    boxes: tuple[np.ndarray, np.ndarray] | None = None,
) -> float:
    """Distance from ``origin`` along the unit ``direction`` to the first surface (inf: none).

    The boxes go through one slab test together (the per-element arithmetic of
    :func:`~hardware.sim.camera.ray_box`, over the boxes instead of the rays); ``boxes`` are
    their corners (:func:`_box_arrays`) when the caller keeps them."""
    dirs = np.asarray(direction, dtype=float).reshape(1, 3)
    with np.errstate(divide="ignore"):
        inv = 1.0 / dirs
    lo, hi = boxes if boxes is not None else _box_arrays(world)
    best = math.inf
    if len(lo):
        with np.errstate(invalid="ignore"):
            a = (lo - origin) * inv
            b = (hi - origin) * inv
            # a ray parallel to a slab gives nan (0 * inf) when it grazes a face: count it as inside
            t_near = np.fmax.reduce(np.fmin(a, b), axis=1, initial=-np.inf)
            t_far = np.fmin.reduce(np.fmax(a, b), axis=1, initial=np.inf)
        hit = (t_far >= np.maximum(t_near, 0.0)) & (t_far > 0)
        if np.any(hit):
            best = float(np.min(np.maximum(t_near, 0.0)[hit]))
    for o in world.obstacles:
        if not isinstance(o, Box):
            best = min(best, float(ray_cylinder(origin, dirs, o)[0]))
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
        self._boxes = _box_arrays(world)

    def read(self, plant: Any) -> RangeSample | None:
        """The reading of the plant's current pose (None: out of range)."""
        p = self.params
        s = plant.true_state()
        beam = rotation(s.roll, s.pitch, s.yaw) @ np.array([0.0, 0.0, -1.0])
        r = cast(self.world, np.asarray(s.position, dtype=float), beam, self._boxes) + p.noise * float(
            self.rng.standard_normal()
        )
        if not p.min_range <= r <= p.max_range:
            return None
        return RangeSample(float(plant.time), float(r))

    def measure(self, plant: Any) -> RangeSample | None:
        """The reading due at the plant's time, or None (between samples, or out of range)."""
        return self.read(plant) if self._clock.due(float(plant.time)) else None
