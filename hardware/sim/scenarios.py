"""The paper's warehouse and its three inspection missions (section V).

The warehouse is the SNCF hall of the field tests: 25 m x 50 m floor, 10 m under the ceiling. It
holds an inspection wall, a pillar, three shelf rows forming two aisles, and an unforeseen stack of
crates at the end of the wall leg (not in the mission plan; only the map shows it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mpc_teleop.operator import YawMode
from mpc_teleop.path import helix, polyline
from mpc_teleop.trajectory import Trajectory, from_path

from .operators import ScriptedOperator, Segment
from .world import Box, Cylinder, World, hall

HALL = (25.0, 50.0, 10.0)


def warehouse() -> World:
    """The hall with its wall, pillar, shelves and the unforeseen crates."""
    return World(
        obstacles=(
            *hall(HALL),
            Box((3.0, 4.0, 0.0), (23.0, 4.3, 8.0), "inspection_wall"),
            Box((16.0, 5.2, 0.0), (17.0, 7.6, 3.0), "crates"),
            Cylinder(19.0, 32.0, 0.4, 0.0, 10.0, "pillar"),
            Box((4.0, 10.0, 0.0), (5.0, 40.0, 4.0), "shelf_a"),
            Box((8.5, 10.0, 0.0), (9.5, 40.0, 4.0), "shelf_b"),
            Box((13.0, 10.0, 0.0), (14.0, 22.0, 4.0), "shelf_c"),
        ),
        bounds=((-0.5, -0.5, -0.5), (HALL[0] + 0.5, HALL[1] + 0.5, HALL[2] + 0.5)),
        name="warehouse",
        unforeseen=("crates",),
    )


@dataclass(frozen=True)
class Scenario:
    """A mission: a world, a reference trajectory and an operator."""

    name: str
    description: str
    world: World
    trajectory: Trajectory
    operator: ScriptedOperator
    duration: float  # simulated time, s
    start_yaw: float = 0.0  # rad


def _trajectory(path_factory: Callable[[], object], speed: float) -> Trajectory:
    return from_path(path_factory(), reference_speed=speed)  # type: ignore[arg-type]


def wall(reference_speed: float = 1.0) -> Scenario:
    """L along the inspection wall, 2 m off it; crates block the path at the end of the wall leg.
    The operator flies at full speed, then goes back and forth to check repeatability."""
    tr = from_path(
        polyline([[5.0, 6.3, 1.8], [20.0, 6.3, 1.8], [20.0, 14.0, 1.8]], corner_radius=3.0),
        reference_speed=reference_speed,
    )
    v = reference_speed
    ops = ScriptedOperator(
        [
            Segment(1.0, v),
            Segment(20.0, -v),
            Segment(25.0, v),
            Segment(35.0, -0.6 * v),
            Segment(41.0, v),
            Segment(51.0, -v),
            Segment(54.0, 0.0),
        ]
    )
    return Scenario("wall", wall.__doc__ or "", warehouse(), tr, ops, duration=58.0, start_yaw=-math.pi / 2)


def wall_approach(start_x: float = 9.0, reference_speed: float = 1.0) -> Scenario:
    """The wall mission's first approach to the unforeseen crates, from ``start_x`` (m) along the
    wall leg: the operator pushes at full speed until the end, the avoidance must stop the MAV
    before the crates (their face at x = 16 m). A short full-stack flight for tests."""
    if not 5.0 <= start_x <= 13.0:
        raise ValueError(f"wall_approach: start_x = {start_x} m: allowed range is [5, 13] m")
    tr = from_path(
        polyline([[start_x, 6.3, 1.8], [20.0, 6.3, 1.8], [20.0, 14.0, 1.8]], corner_radius=3.0),
        reference_speed=reference_speed,
    )
    ops = ScriptedOperator([Segment(1.0, reference_speed)])
    duration = 1.0 + (16.0 - start_x) / reference_speed + 3.0
    return Scenario(
        "wall-approach", wall_approach.__doc__ or "", warehouse(), tr, ops, duration, start_yaw=-math.pi / 2
    )


def pillar(reference_speed: float = 1.0) -> Scenario:
    """Helix of radius 3 m around the pillar, two turns climbing 1 m each; relative yaw with a
    constant +90 degree offset so the camera faces the pillar."""
    tr = from_path(
        helix([19.0, 32.0, 1.5], radius=3.0, pitch=1.0, turns=2.0, start_angle=-math.pi / 2),
        reference_speed=reference_speed,
    )
    offset_time = (math.pi / 2) / 0.3
    ops = ScriptedOperator(
        [
            Segment(0.0, 0.0, 0.3, YawMode.RELATIVE),
            Segment(offset_time, 0.0, 0.0, YawMode.RELATIVE),
            Segment(offset_time + 2.0, reference_speed, 0.0, YawMode.RELATIVE),
        ]
    )
    duration = offset_time + 2.0 + tr.duration + 4.0
    return Scenario("pillar", pillar.__doc__ or "", warehouse(), tr, ops, duration=duration)


def aisles(reference_speed: float = 1.0) -> Scenario:
    """Long range through two aisles, partly beyond line of sight, with two turnarounds where the
    path doubles back; relative yaw (the heading is kept through each turnaround).

    Up the first aisle from beside the inspection wall, across the north end, down the second aisle
    to its south end (first turnaround), back up it, across, and down the first aisle to its south
    end (second turnaround), then a few metres back north. At 1 m/s the turnarounds are reached at
    96 s and 185 s, as in the paper's flight (96 s and 186 s, section V, Fig. 8)."""
    tr = from_path(
        polyline(
            [
                [6.75, 6.3, 1.8],
                [6.75, 46.5, 1.8],
                [11.25, 46.5, 1.8],
                [11.25, 7.5, 1.8],
                [11.25, 44.6, 1.8],
                [6.75, 44.6, 1.8],
                [6.75, 7.5, 1.8],
                [6.75, 16.0, 1.8],
            ],
            corner_radius=2.5,
        ),
        reference_speed=reference_speed,
    )
    ops = ScriptedOperator([Segment(1.0, reference_speed, 0.0, YawMode.RELATIVE)])
    return Scenario(
        "aisles",
        aisles.__doc__ or "",
        warehouse(),
        tr,
        ops,
        duration=tr.duration + 4.0,
        start_yaw=math.pi / 2,
    )


def turnarounds(trajectory: Trajectory, window: int = 5) -> list[int]:
    """Sample indices where the trajectory doubles back (its direction turns by more than 120
    degrees over ``2 window`` samples): the paper's turnarounds."""
    d = np.diff(trajectory.position, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]
    if len(d) <= 2 * window:
        return []
    dots = np.einsum("ij,ij->i", d[: -2 * window], d[2 * window :])
    back = np.flatnonzero(dots < -0.5) + window
    runs = np.split(back, np.flatnonzero(np.diff(back) > 1) + 1) if back.size else []
    return [int((r[0] + r[-1]) // 2) for r in runs]


def turnaround_times(trajectory: Trajectory, series: dict[str, NDArray[np.float64]]) -> list[float]:
    """Mission times (s) at which a flight (``series`` of a simulation) reached each turnaround."""
    out = []
    for i in turnarounds(trajectory):
        k = np.flatnonzero(series["index"] >= i - 1)
        if k.size:
            out.append(float(series["t"][k[0]]))
    return out


SCENARIOS: dict[str, Callable[[], Scenario]] = {"wall": wall, "pillar": pillar, "aisles": aisles}


def get(name: str) -> Scenario:
    """The scenario called ``name``; an unknown name raises ValueError listing the known ones."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario '{name}' (available: {', '.join(SCENARIOS)})")
    return SCENARIOS[name]()


def with_trajectory(scenario: Scenario, trajectory: Trajectory) -> Scenario:
    """The same mission flown along another trajectory (the operator script may need adapting)."""
    import dataclasses

    return dataclasses.replace(scenario, trajectory=trajectory)


def field_region(trajectory: Trajectory, world: World, margin_xy: float = 5.0, margin_z: float = 2.5):
    """The part of the world the mission's distance field must cover: the trajectory's bounding box
    grown by the look-ahead, clipped to the world's bounds."""
    lo = trajectory.position.min(axis=0) - np.array([margin_xy, margin_xy, margin_z])
    hi = trajectory.position.max(axis=0) + np.array([margin_xy, margin_xy, margin_z])
    wlo, whi = (np.asarray(b) for b in world.bounds)
    return np.maximum(lo, wlo), np.minimum(hi, whi)
