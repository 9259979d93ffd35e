"""Flies a scenario in the simulator, faster than real time, and measures it.

:class:`Simulation` wires the simulator's parts into the on-board runtime
(:class:`hardware.runtime.Runtime`, the same loop ``fly`` runs): the plant behind a
:class:`~hardware.links.PlantLink`, the simulated sensors (:mod:`hardware.sim.sensors`), a state
source (the autopilot's pose, or the on-board estimator), a map source (the ground truth, or the
map built online), the operator; the :class:`~hardware.sim.evaluator.Evaluator` watches every step
with the truth. By default the MAV starts in the air at the trajectory start and the run ends with
tele-operation (what tests, campaigns and benchmarks fly); ``SimOptions(start_on_ground=True,
land=True)`` flies the whole mission: take-off, tele-operation, landing.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from mpc_teleop.controller import Diagnostics
from mpc_teleop.field import DistanceField
from mpc_teleop.params import ControllerConfig
from mpc_teleop.state import AttitudeCommand, VehicleState
from perception.estimator import Estimator, EstimatorParams
from perception.pipeline import PerceivedMap, PerceptionParams

from ..links import Floor, PlantLink
from ..mavlink.mission import Event
from ..runtime import (
    AutopilotState,
    FixedMap,
    MapSource,
    Observer,
    Runtime,
    RuntimeParams,
    ScriptOperator,
    StateSource,
)
from .camera import StereoCamera, StereoRig
from .evaluator import Evaluator, episodes, stop_distances, summarize
from .imu import Imu
from .plant import PlantParams, QuadrotorPlant
from .rangefinder import Rangefinder
from .rig import CameraRig
from .scenarios import Scenario, field_region
from .sensors import FrameProcess, FrameWorker, SimulatedCamera, SimulatedSensors
from .world import World

FloatArray = NDArray[np.float64]

__all__ = ["SimOptions", "SimResult", "Simulation", "TruthField", "episodes", "stop_distances"]


def _speed_limits(series: dict[str, FloatArray], timestep: float) -> dict[str, float]:
    """Seconds of tele-operation spent under each reason of the avoidance's (``path_not_seen``: the
    path ahead is unknown space), s."""
    from mpc_teleop.laws.base import REASON_CODES

    if "reason_code" not in series or "avoidance_active" not in series:
        return {}
    names = {code: reason.value for reason, code in REASON_CODES.items()}
    active = np.asarray(series["avoidance_active"]) > 0
    codes, counts = np.unique(np.asarray(series["reason_code"])[active].astype(int), return_counts=True)
    return {names.get(int(c), str(c)): float(n * timestep) for c, n in zip(codes, counts, strict=True)}


def _aligned(log: dict[str, FloatArray], t: FloatArray) -> dict[str, FloatArray]:
    """The rows of a per-period log (with its own ``t``) at the series' times; the log's ``t`` and
    the columns the series has already are left out."""
    idx = np.clip(np.searchsorted(log["t"], t - 1e-9), 0, max(len(log["t"]) - 1, 0))
    return {k: v[idx] for k, v in log.items() if k not in ("t", "covariance_trace", "healthy")}


class FieldProvider(Protocol):
    """A simulator-only map that reads the plant (what a sensor of a given range would have
    mapped, in the campaigns): ``update(t, plant) -> DistanceField``."""

    def update(self, t: float, plant: QuadrotorPlant) -> DistanceField: ...


class StateProvider(Protocol):
    """A simulator-only state that reads the plant: ``update(t, plant) -> VehicleState``."""

    def update(self, t: float, plant: QuadrotorPlant) -> VehicleState: ...


TelemetrySink = Callable[[float, VehicleState, Diagnostics, AttitudeCommand], None]


class TruthField(FixedMap):
    """The world's voxel map and EDT, built once (the whole map known, always fresh).

    ``delay`` makes the map's stamp lag the clock (a map update delay, s).
    """

    def __init__(self, world: World, region: tuple[Any, Any], resolution: float = 0.1, delay: float = 0.0):
        super().__init__(world.distance_field(resolution, region), delay)

    def update(self, t: float, plant: Any = None) -> DistanceField:
        return self.field(t)


class _PlantMap:
    """A :class:`FieldProvider` as the runtime's map source (simulator only: it reads the plant)."""

    def __init__(self, provider: FieldProvider, plant: QuadrotorPlant) -> None:
        self.provider, self.plant = provider, plant

    def feed(self, message: Any, state: VehicleState | None) -> None:
        pass

    def field(self, now: float) -> DistanceField:
        return self.provider.update(now, self.plant)


class _PlantState:
    """A :class:`StateProvider` as the runtime's state source (simulator only: it reads the plant)."""

    def __init__(self, provider: StateProvider, plant: QuadrotorPlant) -> None:
        self.provider, self.plant = provider, plant

    def feed(self, message: Any) -> None:
        pass

    def state(self, now: float) -> VehicleState | None:
        return self.provider.update(now, self.plant)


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
    start_on_ground: bool = False  # start on the floor under the trajectory start and take off
    land: bool = False  # land when tele-operation ends
    floor: Floor = field(default_factory=Floor)  # the ground the MAV stands on
    map: str = "truth"  # truth: the world's geometry; perceived: the map built online from the cameras
    state: str = "truth"  # truth: the autopilot's pose; estimated: the on-board estimator
    perception: PerceptionParams | None = None  # the perceived map's chain
    estimator: EstimatorParams | None = None  # the on-board estimator
    # the stereo pairs (hardware.sim.rig; a StereoRig: that pair alone; default the inspection pair
    # alone, 640x480 with the perceived map, else 320x240)
    rig: CameraRig | StereoRig | None = None
    # render and map the camera's frames in a worker thread, off the control loop (runs paced to
    # real time: the results then depend on the wall clock; False: in the loop, deterministic)
    frame_worker: bool = False

    def __post_init__(self) -> None:
        if self.map not in ("truth", "perceived"):
            raise ValueError(f"SimOptions.map = {self.map!r}: 'truth' or 'perceived'")
        if self.state not in ("truth", "estimated"):
            raise ValueError(f"SimOptions.state = {self.state!r}: 'truth' or 'estimated'")
        if self.start_on_ground and self.start_offset[2] != 0:
            raise ValueError("SimOptions: a start on the ground takes no vertical start_offset")
        if self.rig is not None and not isinstance(self.rig, CameraRig | StereoRig):
            raise ValueError(f"SimOptions.rig = {self.rig!r}: a CameraRig, a StereoRig or None")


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
    """One scenario, one law, one seed.

    Args:
        scenario: the mission.
        config: the controller's parameters.
        options: how to fly it.
        field_provider: the map: a :class:`~hardware.runtime.MapSource` (the perceived map) or a
            simulator :class:`FieldProvider`; default the ground truth.
        state_provider: the state: a :class:`~hardware.runtime.StateSource` (the on-board
            estimator) or a simulator :class:`StateProvider`; default the autopilot's pose (the
            plant's state plus its configured noise).
        sinks: telemetry sinks of every tele-operation step.
        operator: the operator, a function of tele-operation time; default the scenario's script.
        listeners: called with every mission event.
        observers: called with every control period (:class:`~hardware.runtime.StepRecord`).
        pacer: called as each control period begins with its mission time (the wall-clock pacing
            of a real-time run, :class:`hardware.gui.RealtimePacer`); None: as fast as it runs.
    """

    def __init__(
        self,
        scenario: Scenario,
        config: ControllerConfig,
        options: SimOptions | None = None,
        *,
        field_provider: Any = None,
        state_provider: Any = None,
        sinks: Sequence[TelemetrySink] = (),
        operator: Callable[[float], Any] | None = None,
        listeners: Sequence[Callable[[Event], None]] = (),
        observers: Sequence[Observer] = (),
        pacer: Callable[[float], None] | None = None,
    ) -> None:
        self.scenario = scenario
        self.config = config
        self.options = opts = options or SimOptions()
        tr = scenario.trajectory
        world = scenario.world
        start = tr.position[0] + np.asarray(opts.start_offset, dtype=float)
        if opts.start_on_ground:
            start = np.array([start[0], start[1], opts.floor.height + opts.floor.gear])
        self.plant = QuadrotorPlant(opts.plant, start, scenario.start_yaw, seed=opts.seed)
        region = field_region(tr, world)
        if field_provider is None:
            field_provider = (
                PerceivedMap(region, opts.perception)
                if opts.map == "perceived"
                else TruthField(world, region, opts.map_resolution, opts.map_delay)
            )
        if state_provider is None and opts.state == "estimated":
            state_provider = Estimator(self.plant.true_state(), opts.estimator)  # the known start pose
        self.field_provider = field_provider
        self.state_provider = state_provider
        self.estimator = state_provider if isinstance(state_provider, Estimator) else None
        self.perceived = field_provider if isinstance(field_provider, PerceivedMap) else None
        self.cameras = self._camera() or []
        camera: list[SimulatedCamera] | None = self.cameras
        map_source = self._map_source(field_provider)
        self.frame_worker: FrameWorker | None = None
        if self.cameras and opts.frame_worker:
            to_state = self.estimator is not None
            if isinstance(map_source, PerceivedMap):  # the map's EDT holds the GIL: its own process
                self.frame_worker = FrameProcess(self.cameras, self.plant, map_source, opts.seed, to_state)
            else:  # rendering only (nogil): a thread
                self.frame_worker = FrameWorker(self.cameras, self.plant, map_source, to_state)
            map_source, camera = self.frame_worker, None
        self.sensors = SimulatedSensors(
            self.plant,
            # the autopilot's IMU stream only for an on-board estimator: the autopilot's own pose
            # (the default state) comes with the link, with the plant's attitude
            imu=Imu(seed=opts.seed + 1) if self.estimator is not None else None,
            rangefinder=Rangefinder(world, seed=opts.seed + 2),
            camera=camera,
        )
        hover = AttitudeCommand(config.vehicle.mass * config.vehicle.gravity, 0.0, 0.0, 0.0)
        latency = int(round(opts.command_latency / config.timestep))
        link = PlantLink(
            self.plant, config.timestep, hover, latency, opts.floor, attitude=self.sensors.imu is None
        )
        self.evaluator = Evaluator(self.plant, world, tr, self.estimator)
        self.runtime = Runtime(
            tr,
            config,
            link,
            self._state_source(state_provider),
            map_source,
            ScriptOperator(operator or scenario.operator.at),
            sensors=[self.sensors, *([self.frame_worker] if self.frame_worker is not None else [])],
            params=self._params(),
            sinks=sinks,
            listeners=listeners,
            observers=[self.evaluator.observe, *observers],
            pacer=pacer,
        )
        self.controller = self.runtime.controller
        self.controller.set_command_latency(opts.command_latency)  # the link's latency is known here

    def _camera(self) -> list[SimulatedCamera] | None:
        """The rig's cameras, rendering for the consumers that need images, the odometry's pair
        first (none: no camera). The odometry's pair renders at the mapping's and the odometry's
        rates, the others only for the mapping (without a perceived map, only the odometry's)."""
        map_rates = [self.perceived.params.camera_rate_hz] if self.perceived is not None else []
        odo_rates = [self.estimator.params.camera_rate_hz] if self.estimator is not None else []
        if not map_rates and not odo_rates:
            return None
        rig = self.options.rig
        if rig is None:
            rig = CameraRig.single() if self.perceived is not None else CameraRig.single().scaled(2.0)
        elif isinstance(rig, StereoRig):
            rig = CameraRig.single(rig)
        world, seed = self.scenario.world, self.options.seed
        cameras = [SimulatedCamera(StereoCamera(world, rig.odometry_pair, seed=seed), map_rates + odo_rates)]
        if map_rates:
            cameras += [
                # the same seed: the texture is the world's, the same for every pair
                SimulatedCamera(StereoCamera(world, pair, seed=seed), map_rates)
                for k, pair in enumerate(rig.pairs)
                if k != rig.odometry
            ]
        return cameras

    def _params(self) -> RuntimeParams:
        return RuntimeParams(
            duration=self.scenario.duration,
            land=self.options.land,
            airborne_start=not self.options.start_on_ground,
        )

    def _state_source(self, provider: Any) -> StateSource:
        if provider is None:
            return AutopilotState(self.config.vehicle)
        if hasattr(provider, "state") and hasattr(provider, "feed"):
            return provider
        return _PlantState(provider, self.plant)

    def _map_source(self, provider: Any) -> MapSource:
        if hasattr(provider, "field") and callable(provider.field) and hasattr(provider, "feed"):
            return provider
        return _PlantMap(provider, self.plant)

    def _sensor_time(self) -> dict[str, Any]:
        """Wall-clock seconds the run spent on its camera: rendering the pairs, the map's chain
        (stereo, occupancy, EDT) and the visual odometry, with the pairs rendered."""
        out: dict[str, Any] = {
            "frames_rendered": sum(c.frames for c in self.cameras),
            "render_s": float(sum(sum(c.render_time) for c in self.cameras)),
        }
        chain = self.perceived.chain if self.perceived is not None else None
        if chain is not None:
            out["mapping_s"] = float(sum(sum(v) for v in chain.timings.values()))
        if self.estimator is not None:
            out["vo_s"] = float(sum(r.frame_time for r in self.estimator.vo_results))
        return out

    def run(self) -> SimResult:
        opts = self.options
        cfg = self.config
        self.runtime.params = self._params()  # the scenario may have been changed since construction
        bar = None
        if opts.progress:
            from tqdm import tqdm

            steps = int(round(self.scenario.duration / cfg.timestep))
            bar = tqdm(total=steps, desc=f"{self.scenario.name} ({cfg.law})", unit="step", leave=False)
            self.runtime.observers.append(lambda rec: bar.update(1) if bar is not None else None)
        try:
            out = self.runtime.run()
        finally:
            if bar is not None:
                bar.close()
            if self.frame_worker is not None:
                self.frame_worker.close()
        series = {**out.series, **self.evaluator.series()}
        fld = self.runtime.last_field
        if fld is None:
            fld = self.runtime.map_source.field(self.runtime.now)
        lf_index = self.controller.scanner.last_feasible_index(0.0, fld, 1)
        last_feasible = self.scenario.trajectory.sample(lf_index)[0]
        summary = summarize(
            self.scenario.name, cfg, series, opts.seed, opts.collision_radius, self.scenario.world
        )
        summary.update({k: out.summary[k] for k in ("final_state", "takeoff_s", "landing_s")})
        if self.estimator is not None:
            series.update(_aligned(self.estimator.series(), series["t"]))
            summary.update(self.evaluator.estimation_metrics(series, self.estimator))
        if self.perceived is not None:
            summary["perception"] = self.perceived.stats()
        if self.frame_worker is not None:
            summary["frame_worker"] = self.frame_worker.stats()
        summary["speed_limits_s"] = _speed_limits(series, cfg.timestep)
        if self.cameras:
            summary["rig"] = [
                {
                    "yaw_deg": round(math.degrees(c.camera.rig.yaw), 1),
                    "pitch_deg": round(math.degrees(c.camera.rig.pitch), 1),
                }
                for c in self.cameras
            ]
            summary["sensor_time"] = self._sensor_time()
        return SimResult(
            self.scenario, cfg, series, summary, last_feasible, fld, {"events": out.summary["events"]}
        )
