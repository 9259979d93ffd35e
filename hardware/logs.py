"""Mission logs in MCAP: written during every mission, opened by Foxglove, read back for replay.

Channels (JSON with a JSON schema unless said otherwise; times in ``log_time`` are the log's start
epoch plus the mission time, and every message also carries ``t``, the mission time in s):

==================  ==========================================================================
``/mission``        once: name, kind (sim, fly), law, seed, controller configuration, options
``/trajectory``     once: the reference T of eq. (1): timestep, reference speed and limits,
                    positions, velocities, accelerations (world ENU, m, m/s, m/s^2)
``/map``            at start and on each map change: the simulator world's obstacles, or the map's
                    description (kind, resolution, bounds)
``/telemetry``      every step: the ground station's telemetry fields plus mu, obstacle index,
                    solve time (see ``hardware.telemetry.TELEMETRY_FIELDS``)
``/operator``       every step: the operator's raw input {speed, yaw_rate, yaw_mode}, before any
                    sanitising (replay re-flies these)
``/command``        every step: thrust (N), roll, pitch (rad), yaw rate (rad/s), acceleration u_k
``/mav/pose``       every step, ``foxglove.PoseInFrame`` (protobuf), frame ``world``; also every
                    control period of take-off and landing (:meth:`MissionLog.observe`)
``/phase``          every control period outside tele-operation: the mission state, the state
                    the loop used, the height above the floor and the command
``/events``         every mission event, taken or refused: from, to, reason, accepted
``/scene``          once, ``foxglove.SceneUpdate``: reference path and obstacles
``/summary``        once at the end: the mission summary (summary.json's fields) and log counters
==================  ==========================================================================

Writing never blocks the control loop for long: the loop puts a tuple in a bounded queue and a
writer thread builds and logs the messages (foxglove-sdk's MCAP writer). If the disk stalls long
enough to fill the queue, records are dropped and counted in ``/summary``. The same channels can
also be streamed live to Foxglove (``foxglove_port``).
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hardware.arguments import integer
from mpc_teleop.controller import Diagnostics
from mpc_teleop.errors import MpcTeleopError
from mpc_teleop.operator import OperatorInput, YawMode
from mpc_teleop.state import AttitudeCommand, VehicleState, quaternion
from mpc_teleop.trajectory import Trajectory

from .mavlink.mission import Event
from .runtime import StepRecord
from .telemetry import footprints, telemetry_message

FloatArray = NDArray[np.float64]

CHANNELS = (
    "/mission",
    "/trajectory",
    "/map",
    "/telemetry",
    "/operator",
    "/command",
    "/mav/pose",
    "/phase",
    "/events",
    "/scene",
    "/summary",
)


class LogError(MpcTeleopError):
    """A mission log cannot be written or read (missing file, not MCAP, missing channel)."""


def _schema(title: str, props: dict[str, str]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": {k: {"type": v} for k, v in props.items()}}


_SCHEMAS = {
    "/mission": _schema("mpc_teleop.Mission", {"name": "string", "kind": "string", "law": "string"}),
    "/trajectory": _schema("mpc_teleop.Trajectory", {"timestep": "number", "position": "array"}),
    "/map": _schema("mpc_teleop.Map", {"t": "number", "kind": "string", "obstacles": "array"}),
    "/telemetry": _schema(
        "mpc_teleop.Telemetry", {"t": "number", "speed_real": "number", "clearance": "number"}
    ),
    "/operator": _schema(
        "mpc_teleop.OperatorInput",
        {"t": "number", "speed": "number", "yaw_rate": "number", "yaw_mode": "string"},
    ),
    "/command": _schema(
        "mpc_teleop.AttitudeCommand",
        {"t": "number", "thrust": "number", "roll": "number", "pitch": "number", "yaw_rate": "number"},
    ),
    "/phase": _schema(
        "mpc_teleop.Phase", {"t": "number", "state": "string", "position": "array", "height": "number"}
    ),
    "/events": _schema(
        "mpc_teleop.MissionEvent",
        {"t": "number", "from": "string", "to": "string", "reason": "string", "accepted": "boolean"},
    ),
    "/summary": _schema("mpc_teleop.Summary", {"t": "number"}),
}


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        return _jsonable(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, Path):
        return str(x)
    if x is None or isinstance(x, bool | int | float | str):
        return x
    return str(x)


class MissionLog:
    """Writes one mission's MCAP file (see the module docstring for the channels).

    Args:
        path: the ``.mcap`` file (overwritten).
        mission: what the mission is (name, kind, law, seed, config, options); JSON-able values.
        trajectory: the reference T.
        world: the simulator's world (its obstacles go to ``/map`` and ``/scene``), or None.
        map_info: a description of the map when there is no world (kind, resolution, bounds).
        foxglove_port: also serve the channels live to Foxglove on this port (None: no server).
        foxglove_host: the live server's interface.
        queue_size: records buffered between the loop and the writer thread.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        mission: dict[str, Any],
        trajectory: Trajectory,
        world: Any = None,
        map_info: dict[str, Any] | None = None,
        foxglove_port: int | None = None,
        foxglove_host: str = "127.0.0.1",
        queue_size: int = 50000,
    ) -> None:
        import foxglove
        from foxglove.channels import PoseInFrameChannel, SceneUpdateChannel

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.trajectory = trajectory
        self.epoch_ns = time.time_ns()
        self.context = foxglove.Context()
        try:
            self._writer = foxglove.open_mcap(str(self.path), allow_overwrite=True, context=self.context)
        except Exception as exc:
            raise LogError(f"cannot write the mission log {self.path}: {exc}") from exc
        self.live: Any = None
        if foxglove_port is not None:
            try:
                self.live = foxglove.start_server(
                    name="mpc-teleop", host=foxglove_host, port=foxglove_port, context=self.context
                )
            except Exception as exc:
                self._writer.close()
                raise LogError(
                    f"cannot start the Foxglove server on {foxglove_host}:{foxglove_port}: {exc}"
                ) from exc
        self._channels = {
            name: foxglove.Channel(name, schema=schema, context=self.context)
            for name, schema in _SCHEMAS.items()
        }
        self._pose = PoseInFrameChannel("/mav/pose", context=self.context)
        self._scene = SceneUpdateChannel("/scene", context=self.context)
        self._queue: queue.Queue[tuple[Any, ...] | None] = queue.Queue(maxsize=queue_size)
        self.dropped = 0
        self.records = 0
        self.errors: list[str] = []
        self._fallbacks = 0
        self._closed = False
        self._log("/mission", 0.0, {"t": 0.0, **_jsonable(mission)})
        self._log(
            "/trajectory",
            0.0,
            {
                "t": 0.0,
                "timestep": trajectory.timestep,
                "reference_speed": trajectory.reference_speed,
                "length": trajectory.length,
                "max_acceleration": trajectory.max_acceleration,
                "max_jerk": trajectory.max_jerk,
                "position": trajectory.position.tolist(),
                "velocity": trajectory.velocity.tolist(),
                "acceleration": trajectory.acceleration.tolist(),
            },
        )
        map_msg = {"t": 0.0, "kind": "world" if world is not None else "map", "obstacles": footprints(world)}
        map_msg.update(_jsonable(map_info or {}))
        self._log("/map", 0.0, map_msg)
        self._log_scene(world)
        self._thread = threading.Thread(target=self._run, name="mission-log", daemon=True)
        self._thread.start()

    # --- the control loop's side --------------------------------------------------------------------
    def sink(self, t: float, state: VehicleState, diagnostics: Diagnostics, command: AttitudeCommand) -> None:
        """Telemetry sink: ``sink(t, state, diagnostics, command)``; never waits."""
        self._put(("step", t, state, diagnostics, command))

    def record_operator(self, source: Callable[[float], OperatorInput]) -> Callable[[float], OperatorInput]:
        """Wraps the operator ``source(t)`` so that every input it gives is logged on ``/operator``."""

        def operator(t: float) -> OperatorInput:
            value = source(t)
            self._put(("operator", t, value))
            return value

        return operator

    def observe(self, record: StepRecord) -> None:
        """Runtime observer: a control period outside tele-operation (those of tele-operation come
        through :meth:`sink`) goes to ``/phase``, ``/command`` and ``/mav/pose``; never waits."""
        if record.diagnostics is None:
            self._put(("phase", record.time, record))

    def event(self, ev: Event) -> None:
        """Mission listener: every event, taken or refused, to ``/events``; never waits."""
        self._put(("event", ev.time, ev))

    def map_update(self, t: float, description: dict[str, Any]) -> None:
        """Log a change of the map (kind, resolution, bounds, obstacles...)."""
        self._put(("map", t, description))

    def _put(self, record: tuple[Any, ...]) -> None:
        if self._closed:
            return
        try:
            self._queue.put_nowait(record)
        except queue.Full:
            self.dropped += 1

    # --- writer thread -----------------------------------------------------------------------------
    def _ns(self, t: float) -> int:
        return self.epoch_ns + int(round(t * 1e9))

    def _log(self, topic: str, t: float, msg: dict[str, Any]) -> None:
        self._channels[topic].log(msg, log_time=self._ns(t))

    def _run(self) -> None:
        while True:
            record = self._queue.get()
            if record is None:
                return
            try:
                self._write(record)
                self.records += 1
            except Exception as exc:  # one bad record must not end the log
                if len(self.errors) < 20:
                    self.errors.append(repr(exc)[:200])

    def _write(self, record: tuple[Any, ...]) -> None:
        kind, t = record[0], float(record[1])
        if kind == "operator":
            op: OperatorInput = record[2]
            mode = op.yaw_mode.value if isinstance(op.yaw_mode, YawMode) else str(op.yaw_mode)
            self._log(
                "/operator",
                t,
                _jsonable(
                    {"t": t, "speed": float(op.speed), "yaw_rate": float(op.yaw_rate), "yaw_mode": mode}
                ),
            )
        elif kind == "map":
            self._log("/map", t, {"t": t, **_jsonable(record[2])})
        elif kind == "event":
            ev: Event = record[2]
            self._log(
                "/events",
                t,
                {
                    "t": t,
                    "from": ev.source.value,
                    "to": ev.target.value,
                    "reason": ev.reason,
                    "accepted": ev.accepted,
                },
            )
        elif kind == "phase":
            rec: StepRecord = record[2]
            v = rec.vehicle
            self._log(
                "/phase",
                t,
                _jsonable(
                    {
                        "t": t,
                        "state": rec.state.value,
                        "position": None if v is None else v.position,
                        "velocity": None if v is None else v.velocity,
                        "yaw": None if v is None else v.yaw,
                        "height": rec.height,
                    }
                ),
            )
            self._log_command(t, rec.command)
            if v is not None:
                self._log_pose(t, v)
        elif kind == "step":
            state, d, cmd = record[2], record[3], record[4]
            if d.fallback:
                self._fallbacks += 1
            msg = telemetry_message(t, state, d, cmd, self.trajectory, fallbacks=self._fallbacks)
            msg.update(
                {
                    "mu": d.mu,
                    "obstacle_index": d.obstacle_index,
                    "solve_time": d.solve_time,
                    "reference_velocity": d.reference_velocity,
                    "roll": state.roll,
                    "pitch": state.pitch,
                    "covariance_trace": state.covariance_trace,
                }
            )
            self._log("/telemetry", t, _jsonable(msg))
            self._log_command(t, cmd)
            self._log_pose(t, state)

    def _log_command(self, t: float, cmd: AttitudeCommand) -> None:
        msg = {
            "t": t,
            "thrust": cmd.thrust,
            "roll": cmd.roll,
            "pitch": cmd.pitch,
            "yaw_rate": cmd.yaw_rate,
            "acceleration": cmd.acceleration,
        }
        self._log("/command", t, _jsonable(msg))

    def _log_pose(self, t: float, state: VehicleState) -> None:
        from foxglove.messages import Pose, PoseInFrame, Quaternion, Timestamp, Vector3

        p = np.asarray(state.position, dtype=float)
        qw, qx, qy, qz = quaternion(state.roll, state.pitch, state.yaw)
        ns = self._ns(t)
        self._pose.log(
            PoseInFrame(
                timestamp=Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000),
                frame_id="world",
                pose=Pose(
                    position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                    orientation=Quaternion(x=float(qx), y=float(qy), z=float(qz), w=float(qw)),
                ),
            ),
            log_time=ns,
        )

    def _log_scene(self, world: Any) -> None:
        from foxglove.messages import (
            Color,
            CubePrimitive,
            CylinderPrimitive,
            LinePrimitive,
            LinePrimitiveLineType,
            Point3,
            Pose,
            Quaternion,
            SceneEntity,
            SceneUpdate,
            Vector3,
        )

        pos = self.trajectory.position[:: max(1, len(self.trajectory.position) // 2000)]
        entities = [
            SceneEntity(
                frame_id="world",
                id="reference",
                lines=[
                    LinePrimitive(
                        type=LinePrimitiveLineType.LineStrip,
                        thickness=0.05,
                        points=[Point3(x=float(a), y=float(b), z=float(c)) for a, b, c in pos],
                        color=Color(r=0.1, g=0.62, b=0.23, a=1.0),
                    )
                ],
            )
        ]
        grey = Color(r=0.55, g=0.55, b=0.55, a=0.6)
        cubes, cylinders = [], []
        for ob in getattr(world, "obstacles", ()) if world is not None else ():
            if getattr(ob, "name", "") in ("floor", "ceiling"):
                continue
            if hasattr(ob, "radius"):
                cylinders.append(
                    CylinderPrimitive(
                        pose=Pose(
                            position=Vector3(x=ob.x, y=ob.y, z=(ob.z0 + ob.z1) / 2),
                            orientation=Quaternion(w=1.0),
                        ),
                        size=Vector3(x=2 * ob.radius, y=2 * ob.radius, z=ob.z1 - ob.z0),
                        bottom_scale=1.0,
                        top_scale=1.0,
                        color=grey,
                    )
                )
            else:
                lo, hi = np.asarray(ob.lo, dtype=float), np.asarray(ob.hi, dtype=float)
                c, s = (lo + hi) / 2, hi - lo
                cubes.append(
                    CubePrimitive(
                        pose=Pose(position=Vector3(x=c[0], y=c[1], z=c[2]), orientation=Quaternion(w=1.0)),
                        size=Vector3(x=s[0], y=s[1], z=s[2]),
                        color=grey,
                    )
                )
        if cubes or cylinders:
            entities.append(SceneEntity(frame_id="world", id="obstacles", cubes=cubes, cylinders=cylinders))
        self._scene.log(SceneUpdate(entities=entities), log_time=self._ns(0.0))

    # --- end ---------------------------------------------------------------------------------------
    def close(self, summary: dict[str, Any] | None = None, t: float | None = None) -> None:
        """Flush, write ``/summary`` and finish the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._thread.join()
        end = float(t) if t is not None else 0.0
        self._log(
            "/summary",
            end,
            {
                "t": end,
                "summary": _jsonable(summary or {}),
                "records": self.records,
                "dropped": self.dropped,
                "errors": self.errors,
            },
        )
        self._writer.close()
        if self.live is not None:
            self.live.stop()
            self.live = None


# --- reading -------------------------------------------------------------------------------------
@dataclass
class LogData:
    """A mission log read back."""

    path: Path
    mission: dict[str, Any]
    trajectory: dict[str, Any]
    maps: list[dict[str, Any]]
    telemetry: list[dict[str, Any]]
    operator: list[dict[str, Any]]
    commands: list[dict[str, Any]]
    summary: dict[str, Any] | None
    events: list[dict[str, Any]] = field(default_factory=list)
    phases: list[dict[str, Any]] = field(default_factory=list)
    channels: dict[str, int] = field(default_factory=dict)  # topic -> message count

    def series(self, key: str, source: str = "telemetry") -> FloatArray:
        """One numeric field over time (None, or a value that is not a number -> nan)."""
        rows = getattr(self, source)
        return np.array([_number(r.get(key)) for r in rows], dtype=float)

    def positions(self) -> FloatArray:
        """MAV positions from ``/telemetry``, (N, 3), m (nan where a record has none)."""
        return np.array([_vector(r.get("position")) for r in self.telemetry], dtype=float).reshape(-1, 3)

    def operator_source(self) -> Callable[[float], OperatorInput]:
        """The recorded operator as ``operator(t)``: the last input recorded at or before ``t``
        (zero input before the first). A record without a finite time raises :class:`LogError`;
        a missing or non-numeric speed or yaw rate is replayed as NaN, which the controller's
        input sanitising turns into zero."""
        ts = np.array([_number(r.get("t")) for r in self.operator], dtype=float)
        if not np.all(np.isfinite(ts)) or np.any(np.diff(ts) < 0):
            raise LogError(f"{self.path}: /operator records need finite times in order")
        values = [
            OperatorInput(
                _number(r.get("speed")),
                _number(r.get("yaw_rate")),
                YawMode(r["yaw_mode"]) if r.get("yaw_mode") in ("absolute", "relative") else YawMode.ABSOLUTE,
            )
            for r in self.operator
        ]

        def operator(t: float) -> OperatorInput:
            k = int(np.searchsorted(ts, t + 1e-9, side="right")) - 1
            return values[k] if k >= 0 else OperatorInput()

        return operator

    def rebuild_trajectory(self) -> Trajectory | None:
        """The reference trajectory the mission flew, or None if the log lacks it."""
        tr = self.trajectory
        if not all(k in tr for k in ("timestep", "position", "velocity", "acceleration")):
            return None
        try:
            return Trajectory(
                timestep=float(tr["timestep"]),
                position=np.asarray(tr["position"], dtype=float),
                velocity=np.asarray(tr["velocity"], dtype=float),
                acceleration=np.asarray(tr["acceleration"], dtype=float),
                reference_speed=float(tr["reference_speed"]),
                max_acceleration=float(tr["max_acceleration"]),
                max_jerk=float(tr["max_jerk"]),
            )
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise LogError(f"{self.path}: /trajectory is malformed: {type(exc).__name__}: {exc}") from None


def read_log(path: str | Path) -> LogData:
    """Read a mission log. Raises :class:`LogError` (and nothing else, but a missing extra's
    error) when it is missing, not a regular file, not MCAP or corrupted (truncated, bad chunks or
    compression, bad JSON), lacks ``/mission``, or holds a record that is not a JSON object."""
    from hardware.extras import require

    require("mcap", "gui", "reading a mission log")
    from mcap.reader import make_reader

    path = Path(path)
    if path.is_dir():
        raise LogError(f"{path}: is a directory, expected a mission log")
    if not path.is_file():
        raise LogError(f"no mission log at {path}")
    out: dict[str, list[dict[str, Any]]] = {}
    counts: dict[str, int] = {}
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                if channel.message_encoding != "json":
                    continue
                record = json.loads(message.data)
                if not isinstance(record, dict):
                    raise LogError(f"{path}: a {channel.topic} record is not a JSON object")
                out.setdefault(channel.topic, []).append(record)
    except LogError:
        raise
    except Exception as exc:  # the MCAP reader and its decompressors raise many kinds on corrupt data
        raise LogError(
            f"{path} is not a readable MCAP mission log: {type(exc).__name__}: {str(exc)[:120]}"
        ) from exc
    if not out.get("/mission"):
        raise LogError(f"{path} has no /mission channel: not a mission log")
    summary = out.get("/summary")
    return LogData(
        path=path,
        mission=out["/mission"][0],
        trajectory=(out.get("/trajectory") or [{}])[0],
        maps=out.get("/map", []),
        telemetry=out.get("/telemetry", []),
        operator=out.get("/operator", []),
        commands=out.get("/command", []),
        summary=summary[-1] if summary else None,
        events=out.get("/events", []),
        phases=out.get("/phase", []),
        channels=counts,
    )


def _number(x: Any) -> float:
    """A recorded number, or nan when absent or not a finite-able number."""
    if isinstance(x, bool) or not isinstance(x, int | float):
        return float("nan")
    try:
        return float(x)
    except OverflowError:
        return float("nan")


def _vector(x: Any) -> list[float]:
    """A recorded 3-vector, or three nans."""
    if isinstance(x, list) and len(x) == 3:
        return [_number(v) for v in x]
    return [float("nan")] * 3


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The log options of a flying command."""
    g = p.add_argument_group("mission log (MCAP)")
    g.add_argument("--log", type=Path, default=None, help="MCAP log file (default: OUT/mission.mcap)")
    g.add_argument("--no-log", action="store_true", help="write no MCAP log")
    g.add_argument(
        "--foxglove-port",
        type=integer(1, 65535),
        default=None,
        help="also stream the log's channels live to Foxglove on this port",
    )
