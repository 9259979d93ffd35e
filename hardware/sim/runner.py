"""Flies a scenario in the simulator, faster than real time, and measures it.

The loop is wired here and only here: plant -> state provider -> controller (with its distance
field) -> command (optionally delayed) -> plant. Its parts come in through the constructor, so the
same loop flies on the ground-truth map or the perceived one, on the noisy truth or the on-board
estimator, and feeds any telemetry sink (GUI, logs).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from mpc_teleop.controller import Controller, Diagnostics
from mpc_teleop.field import DistanceField
from mpc_teleop.laws.base import REASON_CODES, STATUS_CODES, Status
from mpc_teleop.params import ControllerConfig
from mpc_teleop.state import AttitudeCommand, VehicleState

from .plant import PlantParams, QuadrotorPlant
from .scenarios import Scenario, field_region
from .world import World

FloatArray = NDArray[np.float64]


class FieldProvider(Protocol):
    """Gives the controller its distance field at each step (ground truth or perceived map)."""

    def update(self, t: float, plant: QuadrotorPlant) -> DistanceField: ...


class StateProvider(Protocol):
    """Gives the controller its state estimate at each step."""

    def update(self, t: float, plant: QuadrotorPlant) -> VehicleState: ...


TelemetrySink = Callable[[float, VehicleState, Diagnostics, AttitudeCommand], None]


class TruthField:
    """The world's voxel map and EDT, built once (the whole map known, always fresh).

    ``delay`` makes the map's stamp lag the clock (a map update delay, s).
    """

    def __init__(self, world: World, region: tuple[Any, Any], resolution: float = 0.1, delay: float = 0.0):
        self.field = world.distance_field(resolution, region)
        self.delay = delay

    def update(self, t: float, plant: QuadrotorPlant) -> DistanceField:
        self.field.stamp = t - self.delay
        return self.field


class NoisyTruthState:
    """The plant's state plus its configured white noise."""

    def update(self, t: float, plant: QuadrotorPlant) -> VehicleState:
        return plant.measured_state()


@dataclass
class SimOptions:
    """How to fly a scenario."""

    seed: int = 0
    plant: PlantParams = field(default_factory=PlantParams)
    command_latency: float = 0.0  # delay between the controller and the autopilot, s
    map_resolution: float = 0.1  # voxel edge of the ground-truth map, m
    map_delay: float = 0.0  # age of the map data, s
    collision_radius: float = 0.3  # the MAV's centre this close to a surface is a collision, m
    progress: bool = False  # show a progress bar
    start_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # MAV start relative to the trajectory's, m


@dataclass
class SimResult:
    """What a flight produced: per-step series, the summary, and what the plots need."""

    scenario: Scenario
    config: ControllerConfig
    series: dict[str, FloatArray]
    summary: dict[str, Any]
    last_feasible_point: FloatArray
    distance_field: DistanceField  # the field the controller read at the last step
    extras: dict[str, Any] = field(default_factory=dict)


class Simulation:
    """One scenario, one law, one seed."""

    def __init__(
        self,
        scenario: Scenario,
        config: ControllerConfig,
        options: SimOptions | None = None,
        *,
        field_provider: FieldProvider | None = None,
        state_provider: StateProvider | None = None,
        sinks: Sequence[TelemetrySink] = (),
        operator: Callable[[float], Any] | None = None,
    ) -> None:
        self.scenario = scenario
        self.config = config
        self.options = options or SimOptions()
        tr = scenario.trajectory
        if field_provider is None:
            region = field_region(tr, scenario.world)
            field_provider = TruthField(
                scenario.world, region, self.options.map_resolution, self.options.map_delay
            )
        self.field_provider = field_provider
        self.state_provider = state_provider or NoisyTruthState()
        self.sinks = list(sinks)
        self.operator = operator or scenario.operator.at
        start = tr.position[0] + np.asarray(self.options.start_offset)
        self.plant = QuadrotorPlant(self.options.plant, start, scenario.start_yaw, seed=self.options.seed)
        self.controller = Controller(tr, config, initial_state=self.plant.true_state())

    def _tangent(self, index: float) -> FloatArray:
        """Unit direction of increasing progress at ``index`` (for the speed along the path)."""
        tr = self.scenario.trajectory
        a = tr.sample(index - 5)[0]
        b = tr.sample(index + 5)[0]
        d = b - a
        n = float(np.linalg.norm(d))
        return d / n if n > 1e-9 else np.zeros(3)

    def run(self) -> SimResult:
        opts = self.options
        cfg = self.config
        ts = cfg.timestep
        steps = int(round(self.scenario.duration / ts))
        world = self.scenario.world
        delay_steps = int(round(opts.command_latency / ts))
        hover = AttitudeCommand(cfg.vehicle.mass * cfg.vehicle.gravity, 0.0, 0.0, 0.0)
        pending: deque[AttitudeCommand] = deque([hover] * delay_steps)
        rows: dict[str, list[Any]] = {k: [] for k in _SERIES}
        bar = None
        if opts.progress:
            from tqdm import tqdm

            bar = tqdm(total=steps, desc=f"{self.scenario.name} ({cfg.law})", unit="step", leave=False)
        field_now: DistanceField | None = None
        for k in range(steps):
            t = k * ts
            truth = self.plant.true_state()
            est = self.state_provider.update(t, self.plant)
            field_now = self.field_provider.update(t, self.plant)
            out = self.controller.step(est, self.operator(t), field_now, now=t)
            d = out.diagnostics
            pending.append(out.command)
            self.plant.step(pending.popleft(), ts)
            true_clear = float(world.signed_distance(truth.position[None, :])[0])
            _record(rows, t, truth, est, d, out.command, true_clear, self._tangent(d.index))
            for sink in self.sinks:
                sink(t, est, d, out.command)
            if bar is not None and k % 100 == 0:
                bar.update(min(100, steps - k))
        if bar is not None:
            bar.close()
        series = {k: np.asarray(v) for k, v in rows.items()}
        assert field_now is not None or steps == 0
        fld = field_now if field_now is not None else self.field_provider.update(0.0, self.plant)
        lf_index = self.controller.scanner.last_feasible_index(0.0, fld, 1)
        last_feasible = self.scenario.trajectory.sample(lf_index)[0]
        summary = summarize(self.scenario, cfg, series, opts)
        return SimResult(self.scenario, cfg, series, summary, last_feasible, fld)


_SERIES = (
    "t",
    "x",
    "y",
    "z",
    "vx",
    "vy",
    "vz",
    "speed",
    "yaw",
    "roll",
    "pitch",
    "est_x",
    "est_y",
    "est_z",
    "ref_x",
    "ref_y",
    "ref_z",
    "operator_speed",
    "filtered_speed",
    "commanded_speed",
    "path_speed",
    "index",
    "progress",
    "avoidance_active",
    "emergency",
    "fallback",
    "mav_distance",
    "clearance_map",
    "clearance_true",
    "stopping_distance",
    "yaw_reference",
    "yaw_desired",
    "yaw_relative",
    "yaw_flipped",
    "thrust",
    "cmd_roll",
    "cmd_pitch",
    "cmd_yaw_rate",
    "ux",
    "uy",
    "uz",
    "step_time",
    "solve_time",
    "law_mpc",
    "status_code",
    "reason_code",
)


def _record(
    rows: dict[str, list[Any]],
    t: float,
    truth: VehicleState,
    est: VehicleState,
    d: Diagnostics,
    cmd: AttitudeCommand,
    true_clear: float,
    tangent: FloatArray,
) -> None:
    p, v = truth.position, truth.velocity
    speed = float(np.linalg.norm(v))
    path_speed = float(v @ tangent)
    values = (
        t,
        p[0],
        p[1],
        p[2],
        v[0],
        v[1],
        v[2],
        speed,
        truth.yaw,
        truth.roll,
        truth.pitch,
        est.position[0],
        est.position[1],
        est.position[2],
        d.reference_position[0],
        d.reference_position[1],
        d.reference_position[2],
        d.operator_speed,
        d.filtered_speed,
        d.speed,
        path_speed,
        d.index,
        d.progress,
        float(d.avoidance_active),
        float(d.emergency),
        float(d.fallback),
        d.mav_distance,
        d.clearance,
        true_clear,
        d.stopping_distance,
        d.yaw_reference,
        d.yaw_desired,
        float(d.yaw_mode == "relative"),
        float(d.yaw_flipped),
        cmd.thrust,
        cmd.roll,
        cmd.pitch,
        cmd.yaw_rate,
        cmd.acceleration[0],
        cmd.acceleration[1],
        cmd.acceleration[2],
        d.step_time,
        d.solve_time,
        float(d.law == "mpc"),
        STATUS_CODES[d.status],
        REASON_CODES[d.reason],
    )
    for key, value in zip(_SERIES, values, strict=True):
        rows[key].append(value)


def _episodes(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """(start, end) index pairs of the runs of True in ``mask`` (end exclusive)."""
    m = np.concatenate([[False], mask, [False]]).astype(int)
    edges = np.diff(m)
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def stop_distances(series: dict[str, FloatArray], ts: float, min_rest: float = 0.5) -> list[float]:
    """For each time the avoidance brought the MAV to rest while the operator still pushed on:
    the median true distance to the obstacle over that rest, m."""
    rest = (
        (series["avoidance_active"] > 0)
        & (series["speed"] < 0.05)
        & (np.abs(series["operator_speed"]) > 0.05)
        & (series["status_code"] >= STATUS_CODES[Status.HOLD])
    )
    out = []
    for a, b in _episodes(rest):
        if (b - a) * ts >= min_rest:
            out.append(float(np.median(series["clearance_true"][a:b])))
    return out


def summarize(
    scenario: Scenario, cfg: ControllerConfig, s: dict[str, FloatArray], opts: SimOptions
) -> dict[str, Any]:
    """The fields of ``summary.json`` (documented in docs/missions.md)."""
    av = cfg.avoidance
    ts = cfg.timestep
    clear = s["clearance_true"]
    err = np.sqrt((s["x"] - s["ref_x"]) ** 2 + (s["y"] - s["ref_y"]) ** 2 + (s["z"] - s["ref_z"]) ** 2)
    step_ms = s["step_time"] * 1e3
    collisions = len(_episodes(clear < opts.collision_radius))
    fallbacks = int(np.sum(s["fallback"] > 0))
    return {
        "scenario": scenario.name,
        "law": cfg.law,
        "seed": opts.seed,
        "duration_s": float(len(s["t"]) * ts),
        "d_act_m": av.activation_distance,
        "d_des_m": av.desired_distance,
        "d_safe_m": av.safety_distance,
        "min_obstacle_distance_m": float(np.min(clear)) if len(clear) else math.inf,
        "safety_breaches": int(np.sum(clear < av.safety_distance)),
        "collisions": collisions,
        "stop_distances_m": stop_distances(s, ts),
        "max_speed_mps": float(np.max(s["speed"])) if len(clear) else 0.0,
        "tracking_rmse_m": float(np.sqrt(np.mean(err**2))) if len(clear) else 0.0,
        "avoidance_active_s": float(np.sum(s["avoidance_active"] > 0) * ts),
        "emergency_steps": int(np.sum(s["emergency"] > 0)),
        "fallbacks": fallbacks,
        "final_progress": float(s["progress"][-1]) if len(clear) else 0.0,
        "step_time_p50_ms": float(np.percentile(step_ms, 50)) if len(clear) else 0.0,
        "step_time_p99_ms": float(np.percentile(step_ms, 99)) if len(clear) else 0.0,
    }


def wall_clock() -> float:
    return time.perf_counter()
