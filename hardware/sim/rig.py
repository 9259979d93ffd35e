"""The vehicle's stereo pairs: one or more :class:`~hardware.sim.camera.StereoRig`, each with its own
mount yaw and pitch, all rendered at every mapping frame and fused into the one perceived map; the
odometry uses one of them.

Why more than one: unknown space fails closed (``avoidance.unseen_counts_as_free = false``), so
the MAV advances only as far as the path ahead has been observed. An inspection pair faces the
inspected structure (the body +x axis, where the yaw mode points the nose), not the path: in the
wall mission the MAV flies sideways along the wall, in the pillar mission round the pillar, and a
single inspection pair never observes the path ahead, so the MAV waits ("path ahead not seen").

Which direction is "travel" (section II-C): the yaw mode holds the body x axis at a fixed angle to
the path for a whole mission, so the path ahead lies at a fixed mount yaw in the body frame,
:func:`travel_yaw`: the wall mission (absolute yaw facing the wall, the path along it to the
east) +90 degrees, on the body's left; the pillar mission (relative yaw with a +90 degree offset)
-90 degrees, on its right; the aisles (relative yaw, no offset) 0, the inspection pair itself. A
reversal flies back over path the MAV has just flown, which the travel pair observed on the way
(the map keeps it), so no backward pair is needed for the paper's missions; the aisles'
turnarounds keep the heading (the MAV flies on backwards), and each leg after a turnaround retraces
an aisle flown before. The recommended rig (:func:`recommended`) is therefore the inspection pair
plus one level obstacle pair at the travel yaw, or the inspection pair alone when it already looks
along the path (within a quarter of its field of view).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from mpc_teleop.operator import YawMode
from perception.pipeline import PerceptionParams

from .camera import CameraError, StereoRig

MAX_PAIRS = 4  # enough for every horizontal direction with 100-degree pairs; each costs a render
#: the stereo speckle filter's window with the recommended rig, px: the obstacle pair looks down
#: the hall at far, faint walls, where SGBM matches noise into blobs of 100-400 px that put phantom
#: obstacles 0.6-0.9 m ahead of the camera (the default, 100 px, keeps them)
RECOMMENDED_SPECKLE_WINDOW = 400


@dataclass(frozen=True)
class CameraRig:
    """The stereo pairs on the vehicle.

    Attributes:
        pairs: the pairs, each with its mount ``yaw`` and ``pitch`` (see
            :class:`~hardware.sim.camera.StereoRig`); the first is the inspection pair.
        odometry: index of the pair the visual odometry uses (its frames are rendered at the
            odometry's rate too; the others only at the mapping's).
    """

    pairs: tuple[StereoRig, ...] = (StereoRig(),)
    odometry: int = 0

    def __post_init__(self) -> None:
        pairs = tuple(self.pairs)
        if not 1 <= len(pairs) <= MAX_PAIRS:
            raise CameraError(f"CameraRig.pairs: 1 to {MAX_PAIRS} stereo pairs, got {len(pairs)}")
        if not all(isinstance(p, StereoRig) for p in pairs):
            raise CameraError("CameraRig.pairs: every pair must be a StereoRig")
        mounts = [(round(p.yaw, 6), round(p.pitch, 6)) for p in pairs]
        if len(set(mounts)) != len(mounts):
            raise CameraError(f"CameraRig.pairs: two pairs share a mount (yaw, pitch): {mounts}")
        if isinstance(self.odometry, bool) or not isinstance(self.odometry, int):
            raise CameraError(f"CameraRig.odometry = {self.odometry!r}: the index of a pair")
        if not 0 <= self.odometry < len(pairs):
            raise CameraError(f"CameraRig.odometry = {self.odometry}: allowed range is [0, {len(pairs) - 1}]")
        object.__setattr__(self, "pairs", pairs)

    @classmethod
    def single(cls, pair: StereoRig | None = None) -> CameraRig:
        """The inspection pair alone (looking along the body +x axis)."""
        return cls((pair or StereoRig(),))

    @classmethod
    def with_travel_pair(cls, travel_yaw: float, inspection: StereoRig | None = None) -> CameraRig:
        """The inspection pair and a level obstacle pair at mount yaw ``travel_yaw`` (rad), with the
        same optics; the odometry on the inspection pair."""
        ins = inspection or StereoRig()
        yaw = math.remainder(travel_yaw, 2 * math.pi)
        return cls((ins, replace(ins, yaw=yaw, pitch=0.0)))

    @property
    def odometry_pair(self) -> StereoRig:
        return self.pairs[self.odometry]

    def scaled(self, factor: float) -> CameraRig:
        """Every pair with images ``factor`` times smaller per side."""
        return replace(self, pairs=tuple(p.scaled(factor) for p in self.pairs))

    def describe(self) -> list[dict[str, float]]:
        """The pairs' mounts, degrees, for a run's summary."""
        return [
            {"yaw_deg": round(math.degrees(p.yaw), 1), "pitch_deg": round(math.degrees(p.pitch), 1)}
            for p in self.pairs
        ]


def _start_heading(trajectory: Any, run: float = 0.05) -> float:
    """The path's horizontal heading at its start, rad: towards the first trajectory point at least
    ``run`` m away (a trajectory timed from rest has zero velocity at its first point)."""
    pos = np.asarray(trajectory.position, dtype=float)
    away = np.flatnonzero(np.linalg.norm(pos[:, :2] - pos[0, :2], axis=1) >= run)
    d = pos[away[0]] - pos[0] if away.size else trajectory.sample(0.0)[1]
    return math.atan2(float(d[1]), float(d[0]))


def travel_yaw(scenario: Any, max_yaw_rate: float = 0.5) -> float:
    """The mount yaw (rad, body frame, positive left) at which the path ahead lies when the mission
    starts moving: the path's heading at its start minus the yaw the MAV holds then. The yaw held is
    the scenario's start yaw plus the operator's yaw rates before it first moves (absolute mode),
    or the path heading plus those (relative mode, psi_des(0) = 0; eq. 10)."""
    heading = _start_heading(scenario.trajectory)
    segments = list(getattr(scenario.operator, "segments", ()))
    offset, mode = 0.0, YawMode.ABSOLUTE
    for k, seg in enumerate(segments):
        mode = seg.mode
        if abs(seg.speed) > 0.0:
            break
        end = segments[k + 1].start if k + 1 < len(segments) else seg.start
        offset += max(-max_yaw_rate, min(max_yaw_rate, seg.yaw_rate)) * max(end - seg.start, 0.0)
    yaw = heading + offset if mode is YawMode.RELATIVE else float(scenario.start_yaw) + offset
    return math.remainder(heading - yaw, 2 * math.pi)


def recommended(scenario: Any, inspection: StereoRig | None = None, max_yaw_rate: float = 0.5) -> CameraRig:
    """The rig recommended for ``scenario`` (see the module): the inspection pair, plus a level
    obstacle pair at :func:`travel_yaw` unless the inspection pair already looks within a quarter of
    its field of view of it."""
    ins = inspection or StereoRig()
    yaw = travel_yaw(scenario, max_yaw_rate)
    if abs(math.remainder(yaw - ins.yaw, 2 * math.pi)) <= math.radians(ins.fov_deg) / 4:
        return CameraRig.single(ins)
    return CameraRig.with_travel_pair(yaw, ins)


def recommended_perception(base: PerceptionParams | None = None) -> PerceptionParams:
    """The mapping chain's settings to fly the recommended rig with: ``base`` (default the
    defaults) with the speckle window at :data:`RECOMMENDED_SPECKLE_WINDOW`."""
    p = base or PerceptionParams()
    return replace(p, stereo=replace(p.stereo, speckle_window=RECOMMENDED_SPECKLE_WINDOW))
