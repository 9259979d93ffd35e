"""Random cases of the Monte Carlo safety campaign: worlds, trajectories, operators, disturbances.

A case is a pure function of its seed (:func:`make_case`), so any case can be flown again from its
seed alone, with any speed law (:func:`fly`). Each case draws:

* a trajectory: a polyline of 1-3 legs (3-7 m each, turns of 20-100 degrees, corners rounded at
  1.5 m, height 1.2-2.5 m), timed by ruckig at v_ref = 1 m/s;
* obstacles (boxes and vertical cylinders) on the trajectory, beside it (surface 0.4-2.5 m from the
  path), above it (a gap of 0.4-1.5 m), and with some probability one whose surface lies between
  d_des and d_act from the start (ahead on the path) and one inside d_safe at the start;
* an operator: ``full`` (v_max all along), ``hesitant`` (random speeds, pauses and small reversals,
  small yaw rates) or ``reverse`` (full speed, reversing for 1-3 s each time the avoidance brakes);
* conditions: ``nominal`` (a third of the cases: no noise, no wind, no latency, the whole map known
  from the start) or ``disturbed`` (each of these drawn with probability 1/2: estimate noise up to
  0.03 m and 0.05 m/s, steady wind up to 3 m/s with gusts up to 0.5 m/s, command latency 10-50 ms,
  a map that only shows an obstacle once the MAV came within a sensor range of 4-8 m of it, plus a
  map update delay up to 0.3 s; a thrust calibration error of +-10 %, a mass error of +-10 %; and,
  when the map is revealed by range, unknown space: only what lay within a sensor range of 2-5 m of
  where the MAV has been is observed, and obstacles appear that late too).

Missions last 10-20 s simulated; the distance field covers the trajectory's box plus 3 m at 0.1 m.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mpc_teleop.field import DistanceField

FloatArray = NDArray[np.float64]

#: voxel edge of the campaign maps, m
RESOLUTION = 0.1
#: margin of the distance field around the trajectory's bounding box, m
MARGIN = 3.0
#: share of the cases flown under nominal conditions
NOMINAL_SHARE = 1.0 / 3.0
#: a case starting inside d_safe fails if the MAV ever comes closer (true distance) than where it was
#: when its map first showed it there, by more than this, m. The true distance carries no measurement
#: noise; what the tolerance allows for is the vehicle's reaction. At rest, an unmodelled acceleration
#: a moves it a tau^2 / 2 before the first command that pulls it out tilts it: a = 0.375 m/s^2 (a
#: 3-sigma gust of the campaign's strongest, 3 x 0.5 m/s, on the plant's drag 0.25 1/s; the steady
#: wind is known from the start), tau = 0.133 s (command latency up to 50 ms plus 1 / 12 rad/s of
#: the attitude loop): 3.3 mm, taken as 3 mm. Each flight's depth is reported
#: (``deeper_than_start_m``; the table's ``deepest_inside_start_m``), not hidden.
DEEPER_TOLERANCE = 0.003
#: the map "shows the MAV inside d_safe" once its clearance there is under d_safe plus this, m: the
#: campaign maps' EDT error (a 0.1 m voxel: up to half a diagonal, 0.087 m), rounded up
MAPPED_INSIDE_MARGIN = 0.1
#: disparity search of the full-stack flights' stereo, px: reaches f b / 175 = 268 x 0.22 / 175 =
#: 0.34 m, under the campaign's nearest start (0.35 m) and over the collision radius (0.3 m). The
#: default 96 px reaches only 0.62 m, about d_safe: a MAV already inside d_safe of a surface in
#: view sees it matched at too small a disparity, behind where it is (seed 20: its post 0.38 m away
#: mapped at 0.65-0.75 m, and the MAV drifted to 0.31 m; with 176 px mapped at 0.41 m and drawn out
#: to 0.51 m). The price, measured on six wall-mission pairs at 640x480: the matcher's CPU time
#: 31.5 ms instead of 22.8 ms per pair (one thread), and the left image's 176 leftmost columns go
#: unmatched (70 % of the pixels matched instead of 83 %); and the longer search matches some
#: texture at a wrong, large disparity, phantoms about 0.4 m from the camera that take the
#: emergency stop (seed 2: 60 emergency steps with the true distance over 1.4 m, none with 96 px).
#: On the safe side, unlike the 96 px search's post mapped too far
FULL_STACK_DISPARITIES = 176


@dataclass(frozen=True)
class ObstacleSpec:
    """One obstacle and why it is there (``on_path``, ``beside``, ``overhead``, ``inside_act``,
    ``inside_safe``)."""

    kind: str
    shape: str  # "box" or "cylinder"
    lo: tuple[float, float, float] = (0.0, 0.0, 0.0)  # box corner, m
    hi: tuple[float, float, float] = (0.0, 0.0, 0.0)  # box corner, m
    centre: tuple[float, float] = (0.0, 0.0)  # cylinder axis, m
    radius: float = 0.0  # cylinder radius, m
    z: tuple[float, float] = (0.0, 0.0)  # cylinder bottom and top, m

    def primitive(self, name: str) -> Any:
        from hardware.sim.world import Box, Cylinder

        if self.shape == "box":
            return Box(self.lo, self.hi, name)
        return Cylinder(self.centre[0], self.centre[1], self.radius, self.z[0], self.z[1], name)


@dataclass(frozen=True)
class CaseSpec:
    """Everything one campaign case is made of (a pure function of ``seed``)."""

    seed: int
    vertices: tuple[tuple[float, float, float], ...]
    obstacles: tuple[ObstacleSpec, ...]
    operator: str  # "full", "hesitant" or "reverse"
    operator_segments: tuple[tuple[float, float, float], ...]  # (start s, speed m/s, yaw rate rad/s)
    reverse_after: float  # reverse operator: delay between the braking and the reversal, s
    reverse_speed: float  # reverse operator: speed backwards, m/s (positive)
    reverse_for: float  # reverse operator: how long it backs off, s
    nominal: bool
    position_noise: float = 0.0  # m
    velocity_noise: float = 0.0  # m/s
    wind_mean: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s
    gust_std: float = 0.0  # m/s
    command_latency: float = 0.0  # s
    map_delay: float = 0.0  # s
    sensor_range: float = math.inf  # m
    thrust_gain: float = 1.0  # thrust produced per thrust commanded
    mass: float = 1.68  # true mass, kg (the controller assumes 1.65)
    unknown_space: bool = False  # the map observes only what lay within sensor_range
    duration: float = 15.0  # s
    extras: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> dict[str, Any]:
        """The case's knobs, for the campaign's records."""
        return {
            "nominal": self.nominal,
            "operator": self.operator,
            "obstacles": [o.kind for o in self.obstacles],
            "position_noise_m": self.position_noise,
            "velocity_noise_mps": self.velocity_noise,
            "wind_mps": float(np.linalg.norm(self.wind_mean)),
            "gust_std_mps": self.gust_std,
            "command_latency_s": self.command_latency,
            "map_delay_s": self.map_delay,
            "sensor_range_m": self.sensor_range if math.isfinite(self.sensor_range) else None,
            "thrust_gain": self.thrust_gain,
            "mass_kg": self.mass,
            "unknown_space": self.unknown_space,
            "duration_s": self.duration,
        }


def _path_vertices(rng: np.random.Generator) -> list[list[float]]:
    z = float(rng.uniform(1.2, 2.5))
    heading = float(rng.uniform(-math.pi, math.pi))
    p = np.array([0.0, 0.0, z])
    out = [p.tolist()]
    for k in range(int(rng.integers(1, 4))):
        if k > 0:
            heading += float(rng.choice([-1.0, 1.0]) * np.deg2rad(rng.uniform(20.0, 100.0)))
        length = float(rng.uniform(3.0, 7.0))
        z = float(np.clip(z + rng.uniform(-0.5, 0.5), 1.2, 2.8))
        p = np.array([p[0] + length * math.cos(heading), p[1] + length * math.sin(heading), z])
        out.append(p.tolist())
    return out


def _box_around(c: FloatArray, half: FloatArray, z0: float, z1: float, kind: str) -> ObstacleSpec:
    return ObstacleSpec(
        kind,
        "box",
        lo=(float(c[0] - half[0]), float(c[1] - half[1]), float(z0)),
        hi=(float(c[0] + half[0]), float(c[1] + half[1]), float(z1)),
    )


def _post(rng: np.random.Generator, c: FloatArray, kind: str, top: float) -> ObstacleSpec:
    """A box or a cylinder standing on the floor, centred at ``c`` (x, y)."""
    if rng.random() < 0.5:
        half = rng.uniform(0.2, 0.8, 2)
        return _box_around(c, half, 0.0, top, kind)
    r = float(rng.uniform(0.2, 0.6))
    return ObstacleSpec(kind, "cylinder", centre=(float(c[0]), float(c[1])), radius=r, z=(0.0, top))


def _surface_distance(spec: ObstacleSpec, p: FloatArray) -> float:
    return float(spec.primitive("o").signed_distance(np.atleast_2d(p))[0])


def make_case(seed: int, desired: float = 1.2, activation: float = 3.0, safety: float = 0.6) -> CaseSpec:
    """The campaign case of ``seed`` (see the module docstring)."""
    from mpc_teleop.path import polyline

    rng = np.random.default_rng(seed)
    vertices = _path_vertices(rng)
    path = polyline(vertices, corner_radius=1.5)
    length = path.length
    start = np.asarray(vertices[0])
    obstacles: list[ObstacleSpec] = []

    def tangent_at(s: float) -> FloatArray:
        a, b = path.at(max(s - 0.05, 0.0)), path.at(min(s + 0.05, length))
        d = b - a
        return d / max(float(np.linalg.norm(d)), 1e-9)

    for _ in range(int(rng.integers(1, 4))):
        s = float(rng.uniform(min(2.5, 0.5 * length), length))
        c = path.at(s)
        what = rng.choice(["on_path", "beside", "overhead"], p=[0.45, 0.4, 0.15])
        if what == "on_path":
            obstacles.append(_post(rng, c[:2], "on_path", float(c[2] + rng.uniform(0.5, 2.0))))
        elif what == "beside":
            tangent = tangent_at(s)
            n = np.array([-tangent[1], tangent[0]]) * float(rng.choice([-1.0, 1.0]))
            gap = float(rng.uniform(0.4, 2.5))
            r = float(rng.uniform(0.2, 0.6))
            axis = c[:2] + n * (gap + r)
            obstacles.append(
                ObstacleSpec(
                    "beside", "cylinder", centre=(float(axis[0]), float(axis[1])), radius=r, z=(0.0, 4.0)
                )
            )
        else:
            gap = float(rng.uniform(0.4, 1.5))
            half = rng.uniform(0.3, 1.0, 2)
            obstacles.append(_box_around(c[:2], half, c[2] + gap, c[2] + gap + 0.3, "overhead"))
    if rng.random() < 0.3:
        # its surface ahead on the path, between d_des and d_act from the start
        d = float(rng.uniform(desired + 0.1, activation - 0.05))
        tangent = tangent_at(0.0)
        half = rng.uniform(0.2, 0.6, 2)
        c = start[:2] + tangent[:2] * (d + half.max())
        spec = _box_around(c, half, 0.0, float(start[2] + 1.0), "inside_act")
        # push it out along the path until the surface is d away (boxes are axis-aligned)
        for _ in range(20):
            err = d - _surface_distance(spec, start)
            if abs(err) < 0.01:
                break
            c = c + tangent[:2] * err
            spec = _box_around(c, half, 0.0, float(start[2] + 1.0), "inside_act")
        obstacles.append(spec)
    if rng.random() < 0.15:
        # a post within d_safe of the start, beside or ahead
        d = float(rng.uniform(0.35, safety - 0.05))
        r = float(rng.uniform(0.2, 0.4))
        ang = float(rng.uniform(-math.pi, math.pi))
        axis = start[:2] + (d + r) * np.array([math.cos(ang), math.sin(ang)])
        obstacles.append(
            ObstacleSpec(
                "inside_safe", "cylinder", centre=(float(axis[0]), float(axis[1])), radius=r, z=(0.0, 4.0)
            )
        )
    # nothing but the inside_safe post may start within 0.35 m of the MAV
    obstacles = [o for o in obstacles if o.kind == "inside_safe" or _surface_distance(o, start) > 0.35]

    kind = str(rng.choice(["full", "hesitant", "reverse"]))
    segments: list[tuple[float, float, float]] = []
    if kind == "hesitant":
        t = float(rng.uniform(0.3, 1.0))
        while t < 20.0:
            u = rng.random()
            speed = (
                0.0 if u < 0.2 else float(rng.uniform(-0.4, 0.0)) if u < 0.3 else float(rng.uniform(0.2, 1.0))
            )
            segments.append((t, speed, float(rng.uniform(-0.2, 0.2))))
            t += float(rng.uniform(0.8, 2.5))
    else:
        segments.append((float(rng.uniform(0.3, 1.0)), 1.0, 0.0))
    nominal = bool(rng.random() < NOMINAL_SHARE)
    knobs: dict[str, Any] = {}
    draws = rng.random(5)
    values: dict[str, Any] = {
        "noise": (float(rng.uniform(0.0, 0.03)), float(rng.uniform(0.0, 0.05))),
        "wind": (
            float(rng.uniform(0.0, 3.0)),
            float(rng.uniform(-math.pi, math.pi)),
            float(rng.uniform(0, 0.5)),
        ),
        "latency": float(rng.integers(1, 6)) * 0.01,
        "map": (float(rng.uniform(4.0, 8.0)), float(rng.uniform(0.0, 0.3))),
    }
    if not nominal:
        if draws[0] < 0.5:
            knobs["position_noise"], knobs["velocity_noise"] = values["noise"]
        if draws[1] < 0.5:
            w, ang, g = values["wind"]
            knobs["wind_mean"] = (w * math.cos(ang), w * math.sin(ang), 0.0)
            knobs["gust_std"] = g
        if draws[2] < 0.5:
            knobs["command_latency"] = values["latency"]
        if draws[3] < 0.5:
            knobs["sensor_range"], knobs["map_delay"] = values["map"]
    # drawn after everything above, so that the cases kept from earlier campaigns keep their knobs
    more = rng.random(3)
    gain, mass, seen = (
        float(rng.uniform(0.9, 1.1)),
        float(1.65 * rng.uniform(0.9, 1.1)),
        float(rng.uniform(2.0, 5.0)),
    )
    if not nominal:
        if more[0] < 0.5:
            knobs["thrust_gain"] = gain
        if more[1] < 0.5:
            knobs["mass"] = mass
        if more[2] < 0.5 and "sensor_range" in knobs:
            knobs["unknown_space"], knobs["sensor_range"] = True, seen
    duration = float(np.clip(length / 0.9 + 4.0, 10.0, 20.0))
    return CaseSpec(
        seed=seed,
        vertices=tuple(tuple(v) for v in vertices),  # type: ignore[misc]
        obstacles=tuple(obstacles),
        operator=kind,
        operator_segments=tuple(segments),
        reverse_after=float(rng.uniform(0.2, 1.5)),
        reverse_speed=float(rng.uniform(0.3, 1.0)),
        reverse_for=float(rng.uniform(1.0, 3.0)),
        nominal=nominal,
        duration=duration,
        **knobs,
    )


class ReverseDuringBraking:
    """Full speed ahead; each time the avoidance brakes, backs off for a while, then pushes again.
    Also a telemetry sink (it reacts to what it sees, one step late)."""

    def __init__(self, start: float, after: float, speed: float, duration: float) -> None:
        self.start, self.after, self.speed, self.duration = start, after, speed, duration
        self.braking_since: float | None = None
        self.reverse_until = -math.inf

    def __call__(self, t: float) -> Any:
        from mpc_teleop.operator import OperatorInput

        if t < self.start:
            return OperatorInput(0.0)
        if t < self.reverse_until:
            return OperatorInput(-self.speed)
        return OperatorInput(1.0)

    def observe(self, t: float, state: Any, diagnostics: Any, command: Any) -> None:
        if t < self.reverse_until:
            return
        if diagnostics.avoidance_active and diagnostics.direction > 0:
            if self.braking_since is None:
                self.braking_since = t
            elif t - self.braking_since >= self.after:
                self.reverse_until = t + self.duration
                self.braking_since = None
        else:
            self.braking_since = None


class RevealingField:
    """The map as a sensor builds it: an obstacle enters the map ``delay`` seconds after the MAV first
    came within ``sensor_range`` of it; the map's stamp lags the clock by ``delay``.

    Each obstacle is rasterised once; the EDT is rebuilt only when the set of mapped obstacles changes.
    """

    def __init__(
        self,
        world: Any,
        region: tuple[FloatArray, FloatArray],
        resolution: float,
        sensor_range: float,
        delay: float,
        masks: list[Any] | None = None,
        unknown_space: bool = False,
    ) -> None:
        from hardware.sim.world import World

        self.world = world
        self.region = region
        self.resolution = resolution
        self.sensor_range = sensor_range
        self.delay = delay
        self.masks = (
            masks
            if masks is not None
            else [World((o,), world.bounds).rasterize(resolution, region)[0] for o in world.obstacles]
        )
        self.origin = np.asarray(region[0], dtype=float)
        self.seen_at = [math.inf] * len(self.masks)
        self.mapped: tuple[bool, ...] | None = None
        self.field: Any = None
        self.rebuilds = 0
        self.unknown_space = unknown_space and math.isfinite(sensor_range)
        self.visited: list[FloatArray] = []  # MAV positions, every 0.25 m, for the observed space

    def _build(self, mapped: tuple[bool, ...]) -> Any:
        from perception.distance_field import GridDistanceField

        occ = np.zeros(self.masks[0].shape if self.masks else (1, 1, 1), dtype=bool)
        for m, on in zip(self.masks, mapped, strict=True):
            if on:
                occ |= m
        self.rebuilds += 1
        return GridDistanceField(occ, self.origin, self.resolution)

    def update(self, t: float, plant: Any) -> Any:
        if math.isfinite(self.sensor_range):
            p = plant.position[None, :]
            for k, o in enumerate(self.world.obstacles):
                if self.seen_at[k] == math.inf and float(o.signed_distance(p)[0]) <= self.sensor_range:
                    self.seen_at[k] = t
        else:
            self.seen_at = [-math.inf] * len(self.masks)
        mapped = tuple(t >= s + self.delay for s in self.seen_at)
        if mapped != self.mapped:
            self.field = self._build(mapped)
            self.mapped = mapped
        self.field.stamp = t - self.delay
        if not self.unknown_space:
            return self.field
        p = np.asarray(plant.position, dtype=float)
        if not self.visited or float(np.linalg.norm(p - self.visited[-1])) >= 0.25:
            self.visited.append(p.copy())
        return SensedField(self.field, np.array(self.visited), self.sensor_range)


class SensedField(DistanceField):
    """A distance field that has observed only the space within ``sensor_range`` of the positions
    ``visited`` (a range sensor looking all round): the rest is unknown space."""

    def __init__(self, inner: Any, visited: FloatArray, sensor_range: float) -> None:
        self.inner = inner
        self.visited = visited
        self.sensor_range = sensor_range

    @property
    def stamp(self) -> float:
        return float(self.inner.stamp)

    def query(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        return self.inner.query(points)

    def observed(self, points: FloatArray) -> NDArray[np.bool_]:
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        d2 = np.min(np.sum((pts[:, None, :] - self.visited[None, :, :]) ** 2, axis=2), axis=1)
        return np.asarray(d2 <= self.sensor_range**2)


def build(spec: CaseSpec) -> tuple[Any, Any, Any]:
    """(scenario, world, field region) of a case."""
    from hardware.sim.operators import ScriptedOperator, Segment
    from hardware.sim.scenarios import Scenario
    from hardware.sim.world import World
    from mpc_teleop.path import polyline
    from mpc_teleop.trajectory import from_path

    tr = from_path(polyline(spec.vertices, corner_radius=1.5), reference_speed=1.0)
    prims = tuple(o.primitive(f"{o.kind}_{k}") for k, o in enumerate(spec.obstacles))
    lo = tr.position.min(axis=0) - MARGIN
    hi = tr.position.max(axis=0) + MARGIN
    lo[2], hi[2] = 0.0, max(float(hi[2]), 4.5)
    lo = np.floor(lo / RESOLUTION) * RESOLUTION
    world = World(prims, bounds=(tuple(lo - 1.0), tuple(hi + 1.0)), name=f"campaign-{spec.seed}")
    segments = [Segment(t, v, w) for t, v, w in spec.operator_segments]
    scenario = Scenario(
        f"campaign-{spec.seed}",
        f"campaign case {spec.seed}: {spec.operator} operator, "
        f"{'nominal' if spec.nominal else 'disturbed'}, obstacles {[o.kind for o in spec.obstacles]}",
        world,
        tr,
        ScriptedOperator(segments),
        duration=spec.duration,
    )
    return scenario, world, (lo, hi)


@dataclass
class Prepared:
    """What every law's flight of one case shares: the scenario and each obstacle's voxels."""

    scenario: Any
    world: Any
    region: tuple[FloatArray, FloatArray]
    masks: list[Any]


def prepare(spec: CaseSpec) -> Prepared:
    """Build the case's trajectory and world, and rasterise each obstacle once."""
    from hardware.sim.world import World

    scenario, world, region = build(spec)
    masks = [World((o,), world.bounds).rasterize(RESOLUTION, region)[0] for o in world.obstacles]
    return Prepared(scenario, world, region, masks)


def hall(bounds: tuple[Any, Any], thickness: float = 0.3) -> tuple[Any, ...]:
    """A floor, four walls and a ceiling on the faces of the world's ``bounds`` (at least
    ``MARGIN`` + 1 m from the trajectory's bounding box, beyond ``MARGIN`` above it), for the
    full-stack flights. Stereo needs a backdrop: in open space a ray at the MAV's height matches
    nothing, so the space the path ahead crosses is never observed and the fail-closed unknown-space
    bound holds the MAV where it is (the case's obstacles on a floor alone: 16 flights of 16 stayed
    within 0.6 % of their path's start). An inspection flight is indoors or against a structure;
    the hall is that backdrop."""
    from hardware.sim.world import Box

    (x0, y0, z0), (x1, y1, z1) = (tuple(float(v) for v in b) for b in bounds)
    t = thickness
    return (
        Box((x0 - t, y0 - t, z0 - t), (x1 + t, y1 + t, 0.0), "floor"),
        Box((x0 - t, y0 - t, z1), (x1 + t, y1 + t, z1 + t), "ceiling"),
        Box((x0 - t, y0 - t, 0.0), (x0, y1 + t, z1), "wall_west"),
        Box((x1, y0 - t, 0.0), (x1 + t, y1 + t, z1), "wall_east"),
        Box((x0, y0 - t, 0.0), (x1, y0, z1), "wall_south"),
        Box((x0, y1, 0.0), (x1, y1 + t, z1), "wall_north"),
    )


def leg_yaws(spec: CaseSpec, scenario: Any, max_yaw_rate: float = 0.5) -> list[float]:
    """The mount yaw (rad, body frame, positive left) at which each leg of the case's path lies,
    for the yaw the MAV holds when the flight starts moving (:func:`hardware.sim.rig.travel_yaw`
    gives the first leg's; the campaign flies the absolute yaw mode, so the body keeps that yaw
    through the turns, up to the hesitant operator's small yaw rates)."""
    from hardware.sim.rig import travel_yaw

    v = np.asarray(spec.vertices, dtype=float)
    headings = [
        math.atan2(float(b[1] - a[1]), float(b[0] - a[0])) for a, b in zip(v[:-1], v[1:], strict=True)
    ]
    held = headings[0] - travel_yaw(scenario, max_yaw_rate)  # the yaw held, rad
    return [math.remainder(h - held, 2 * math.pi) for h in headings]


def campaign_rig(spec: CaseSpec, scenario: Any) -> Any:
    """The stereo pairs a full-stack flight of the case carries: the inspection pair (body +x, the
    odometry's) and a level obstacle pair at the mount yaw of each leg of the path
    (:func:`leg_yaws`) that no pair already looks along (within a quarter of its field of view),
    so that the path ahead is observed on every leg. This is the recommended rig
    (:func:`hardware.sim.rig.recommended`) extended to the campaign's paths with turns: 1 to 4
    pairs (at most 3 legs)."""
    from dataclasses import replace

    from hardware.sim.camera import StereoRig
    from hardware.sim.rig import CameraRig

    ins = StereoRig()
    pairs = [ins]
    quarter = math.radians(ins.fov_deg) / 4
    for yaw in leg_yaws(spec, scenario):
        if all(abs(math.remainder(yaw - p.yaw, 2 * math.pi)) > quarter for p in pairs):
            pairs.append(replace(ins, yaw=yaw, pitch=0.0))
    return CameraRig(tuple(pairs))


def full_stack_perception() -> Any:
    """The full-stack flights' mapping settings: the recommended rig's
    (:func:`hardware.sim.rig.recommended_perception`) with the stereo search at
    :data:`FULL_STACK_DISPARITIES`."""
    from dataclasses import replace

    from hardware.sim.rig import recommended_perception

    p = recommended_perception()
    return replace(p, stereo=replace(p.stereo, num_disparities=FULL_STACK_DISPARITIES))


def fly(
    spec: CaseSpec,
    config: Any,
    label: str | None = None,
    prepared: Prepared | None = None,
    full_stack: bool = False,
    rig: Any = None,
    perception: Any = None,
) -> tuple[dict[str, Any], Any]:
    """Fly one case with one law; returns (the campaign record, the :class:`SimResult`).

    ``full_stack`` flies it on the full stack instead: the map built online from the rendered
    stereo pairs of :func:`campaign_rig` (mapping settings :func:`full_stack_perception`) and
    the on-board estimator, the case's
    obstacles inside a :func:`hall`; the case's map reveal and delay do not apply. ``rig``
    overrides the pairs (a :class:`~hardware.sim.rig.CameraRig`), ``perception`` the mapping
    chain's settings (a :class:`~perception.pipeline.PerceptionParams`).
    """
    from hardware.sim.plant import PlantParams
    from hardware.sim.runner import SimOptions, Simulation

    t0 = time.perf_counter()
    prep = prepared or prepare(spec)
    scenario = prep.scenario
    fields = RevealingField(
        prep.world,
        prep.region,
        RESOLUTION,
        spec.sensor_range,
        spec.map_delay,
        masks=prep.masks,
        unknown_space=spec.unknown_space,
    )
    plant = PlantParams(
        position_noise=spec.position_noise,
        velocity_noise=spec.velocity_noise,
        wind_mean=spec.wind_mean,
        gust_std=spec.gust_std,
        thrust_gain=spec.thrust_gain,
        mass=spec.mass,
    )
    options = SimOptions(
        seed=spec.seed,
        plant=plant,
        command_latency=spec.command_latency,
        map_resolution=RESOLUTION,
        map_delay=spec.map_delay,
    )
    operator: Any = None
    sinks = []
    if spec.operator == "reverse":
        start = spec.operator_segments[0][0]
        rev = ReverseDuringBraking(start, spec.reverse_after, spec.reverse_speed, spec.reverse_for)
        operator, sinks = rev, [rev.observe]
    if full_stack:
        import dataclasses

        from hardware.sim.world import World

        world = World((*prep.world.obstacles, *hall(prep.world.bounds)), prep.world.bounds, prep.world.name)
        scenario = dataclasses.replace(scenario, world=world)
        rig = rig if rig is not None else campaign_rig(spec, scenario)
        options = dataclasses.replace(
            options,
            map="perceived",
            state="estimated",
            rig=rig,
            perception=perception if perception is not None else full_stack_perception(),
        )
        sim = Simulation(scenario, config, options, sinks=sinks, operator=operator)
    else:
        sim = Simulation(scenario, config, options, field_provider=fields, sinks=sinks, operator=operator)
    result = sim.run()
    record = assess(spec, config, result.series, result.summary)
    record.update(law=label or config.law, wall_s=time.perf_counter() - t0, map_rebuilds=fields.rebuilds)
    record["stack"] = "full" if full_stack else "map"
    if full_stack:
        record["rig"] = result.summary.get("rig")
    return record, result


def rest_distances(series: dict[str, FloatArray], timestep: float, min_rest: float = 0.5) -> list[float]:
    """True distance to the closest obstacle each time the avoidance held the MAV at rest while the
    operator pushed forward, for at least ``min_rest`` s: the median over that rest, m.

    Unlike ``stop_distances_m`` of the mission summary this counts a rest whatever the law's status
    (a law that stalls short of d_des while still "braking" is a stop too), but not a wait because
    the path ahead is not seen (reason ``path_not_seen``): that is no stop before an obstacle.
    """
    from hardware.sim.evaluator import episodes as _episodes
    from mpc_teleop.laws.base import REASON_CODES, Reason

    rest = (
        (series["avoidance_active"] > 0)
        & (series["speed"] < 0.05)
        & (series["operator_speed"] > 0.05)
        & (series["emergency"] == 0)
    )
    if "reason_code" in series:
        rest &= np.asarray(series["reason_code"]) != REASON_CODES[Reason.PATH_NOT_SEEN]
    return [
        float(np.median(series["clearance_true"][a:b]))
        for a, b in _episodes(rest)
        if (b - a) * timestep >= min_rest
    ]


def assess(
    spec: CaseSpec, config: Any, series: dict[str, FloatArray], summary: dict[str, Any]
) -> dict[str, Any]:
    """The safety verdict of one flight.

    A breach of d_safe: the MAV's true distance to the closest obstacle goes under d_safe having
    started outside it; for a case that starts inside d_safe, coming any closer (by more than
    :data:`DEEPER_TOLERANCE`) than where it was when its map first showed it inside d_safe (step 0
    when the obstacle is in the map from the start; a map that reveals it late, or a perceived map,
    shows it later: what the MAV drifted before is ``deeper_before_mapped_m``, reported, not a
    breach). A collision is the summary's (the MAV's centre within the collision radius of a
    surface).

    A start inside d_safe that the map never shows inside d_safe (a perceived map: the obstacle is
    out of every pair's view, or nearer than the stereo search reaches, f b / num_disparities =
    0.61 m with the default 96 px, i.e. about d_safe itself) is ``unobserved_start``: the avoidance
    cannot act on what its sensors do not see, so the flight is outside what the product
    guarantees and is neither a pass nor a breach. It is counted in its own column
    (``unobserved_starts``) with its drift (``deeper_than_start_m``; the table's
    ``deepest_unobserved_start_m``), never folded into the passes; a collision is a failure
    whatever the map showed.
    """
    av = config.avoidance
    clear = series["clearance_true"]
    start = float(clear[0])
    known = 0
    deeper_before = 0.0
    unobserved = False
    if start >= av.safety_distance:
        breach_steps = int(np.sum(clear < av.safety_distance))
    else:
        shown = np.flatnonzero(series["clearance_map"] < av.safety_distance + MAPPED_INSIDE_MARGIN)
        unobserved = shown.size == 0
        known = int(shown[0]) if shown.size else len(clear) - 1
        deeper_before = max(start - float(np.min(clear[: known + 1])), 0.0)
        breach_steps = int(np.sum(clear[known:] < float(clear[known]) - DEEPER_TOLERANCE))
        if unobserved:
            breach_steps = 0
    standoff = [d - av.desired_distance for d in rest_distances(series, config.timestep)]
    # the map shows the MAV inside d_safe where it is clear of every surface by more than the maps'
    # error: a phantom (on a perceived map) that takes the emergency stop
    false_inside = (series["clearance_map"] < av.safety_distance) & (
        clear > av.safety_distance + MAPPED_INSIDE_MARGIN
    )
    record = {
        "seed": spec.seed,
        **spec.describe(),
        "start_clearance_m": start,
        "mapped_inside_at_s": known * config.timestep
        if start < av.safety_distance and not unobserved
        else None,
        "unobserved_start": unobserved,
        "deeper_before_mapped_m": deeper_before,
        "deeper_than_start_m": max(start - float(np.min(clear)), 0.0) if start < av.safety_distance else 0.0,
        "min_obstacle_distance_m": summary["min_obstacle_distance_m"],
        "breach": breach_steps > 0,
        "breach_steps": breach_steps,
        "collisions": summary["collisions"],
        "fallbacks": summary["fallbacks"],
        "emergency_steps": summary["emergency_steps"],
        "standoff_errors_m": standoff,
        "summary_stop_distances_m": summary["stop_distances_m"],
        "final_progress": summary["final_progress"],
        "avoidance_active_s": summary["avoidance_active_s"],
        "path_not_seen_s": float(summary.get("speed_limits_s", {}).get("path_not_seen", 0.0)),
        "map_false_inside_s": float(np.sum(false_inside) * config.timestep),
        "step_time_p50_ms": summary["step_time_p50_ms"],
        "step_time_p99_ms": summary["step_time_p99_ms"],
    }
    record["failed"] = bool(record["breach"] or record["collisions"] > 0)
    return record
