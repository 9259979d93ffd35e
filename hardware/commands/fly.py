"""``mpc-teleop fly``: the on-board runtime (:mod:`hardware.runtime`) flying a PX4 or ArduPilot
autopilot over MAVLink (:mod:`hardware.mavlink.link`).

State: the autopilot's position telemetry (``--state autopilot``), or the on-board estimator on the
IMU, attitude and telemeter the autopilot streams and the stereo camera (``--state estimated
--camera ...``), whose estimate goes back to the autopilot as ODOMETRY. Map: a simulated world's
ground truth (``--map scenario:NAME``) or the map built online from the camera (``--map
perceived``). Camera: ``sim://HOST:PORT`` (``mpc-teleop sitl --camera-port``) or a real rig
(``--camera DEVICE --calibration FILE``).
"""

from __future__ import annotations

import argparse
import csv
import json
import signal
import sys
import tomllib
from pathlib import Path
from typing import Any

from hardware.arguments import duration, input_file, integer, number, output_dir

_TIMEOUT = number(0.0, 60.0, lo_open=True, unit=" s")

NAME = "fly"
HELP = "fly the trajectory through a PX4/ArduPilot autopilot over MAVLink (onboard runner)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--connect",
        default="udpin:127.0.0.1:14540",
        help="autopilot link (pymavlink URL; default %(default)s: PX4 sends to 14540, the runner listens)",
    )
    p.add_argument(
        "--autopilot", choices=("px4", "ardupilot"), default="px4", help="which autopilot (default px4)"
    )
    p.add_argument("--trajectory", required=True, help="trajectory CSV file, or scenario:NAME")
    p.add_argument(
        "--map",
        default=None,
        help="distance field: perceived (built online from --camera) or scenario:NAME (a simulated world's "
        "ground truth; default: the trajectory's scenario)",
    )
    p.add_argument("--law", default=None, help="speed law (default: the configuration's)")
    p.add_argument("--config", type=input_file, default=None, help="controller configuration (TOML)")
    p.add_argument(
        "--operator", default="manual", help="manual (MANUAL_CONTROL), rc (RC_CHANNELS) or script:NAME"
    )
    p.add_argument("--operator-link", default=None, help="extra link for the ground station's MANUAL_CONTROL")
    p.add_argument(
        "--channel-map", type=input_file, default=None, help="TOML with ChannelMap fields (deadband, expo...)"
    )
    p.add_argument(
        "--hover-thrust",
        type=number(0.0, 1.0, lo_open=True),
        default=0.5,
        help="normalised hover thrust (default 0.5)",
    )
    p.add_argument("--ardupilot-rates", action="store_true", help="ArduPilot type_mask 0 instead of 7")
    p.add_argument("--request-mode", action="store_true", help="switch mode and arm from here (bench, SITL)")
    p.add_argument(
        "--connect-timeout",
        type=number(0.0, 600.0, lo_open=True, unit=" s"),
        default=10.0,
        help="wait for the autopilot's heartbeat, s (default 10)",
    )
    p.add_argument(
        "--mode-timeout",
        type=number(0.0, 600.0, lo_open=True, unit=" s"),
        default=10.0,
        help="wait for arming and mode, s (default 10)",
    )
    p.add_argument("--duration", type=duration, default=None, help="tele-operation time before landing, s")
    p.add_argument("--lockstep", action="store_true", help="step on the autopilot's clock (lockstep SITL)")
    p.add_argument(
        "--signing-key", type=input_file, default=None, help="MAVLink 2 signing key file (64 hex digits)"
    )
    p.add_argument(
        "--operator-timeout", type=_TIMEOUT, default=0.5, help="stale operator input, s (default 0.5)"
    )
    p.add_argument(
        "--heartbeat-timeout", type=_TIMEOUT, default=2.0, help="autopilot heartbeat lost, s (default 2)"
    )
    p.add_argument(
        "--pose-timeout",
        type=_TIMEOUT,
        default=0.3,
        help="position telemetry older than this: the state is unhealthy and the MAV holds on the "
        "predicted position, s (default 0.3)",
    )
    p.add_argument(
        "--pose-hold-time",
        type=_TIMEOUT,
        default=2.0,
        help="an unhealthy state (position telemetry or visual odometry lost) is held this long, then the MAV "
        "lands (on the estimate; the autopilot lands when there is no position at all), s (default 2)",
    )
    p.add_argument(
        "--system", type=integer(1, 255), default=1, help="the vehicle's MAVLink system id (default 1)"
    )
    p.add_argument(
        "--state",
        choices=("autopilot", "estimated"),
        default="autopilot",
        help="state: the autopilot's position telemetry, or the on-board estimator (IMU over MAVLink + stereo "
        "VO on --camera + the downward telemeter)",
    )
    p.add_argument(
        "--camera",
        default=None,
        help="stereo camera: sim://HOST:PORT (mpc-teleop sitl --camera-port), or a device (0: side by side; "
        "0,1: two devices; or a video file) with --calibration",
    )
    p.add_argument(
        "--calibration", type=input_file, default=None, help="the rig's stereo calibration (OpenCV YAML/XML)"
    )
    p.add_argument(
        "--start-pose",
        default=None,
        help="known start pose X,Y,Z,YAW for the estimator (default: on the "
        "floor under the trajectory start)",
    )
    p.add_argument(
        "--vo-rate",
        type=number(0.0, 100.0, lo_open=True, unit=" Hz"),
        default=None,
        help="frames per second the visual odometry takes, Hz (default: the estimator's, 15)",
    )
    p.add_argument(
        "--vision-output",
        choices=("none", "odometry", "vision_position_estimate"),
        default=None,
        help="send the estimate to the autopilot (default with --state estimated: odometry)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="write fly_summary.json, fly_series.csv and the mission log (mission.mcap) here",
    )
    from hardware import gui, logs

    gui.add_arguments(p)
    logs.add_arguments(p)  # --log, --no-log, --foxglove-port: the same MCAP layout as sim


def load_trajectory(spec: str) -> tuple[Any, Any]:
    """(trajectory, scenario or None) of ``scenario:NAME`` or a CSV file."""
    from hardware.sim import scenarios
    from mpc_teleop.trajectory import Trajectory

    if spec.startswith("scenario:"):
        sc = scenarios.get(spec.split(":", 1)[1])
        return sc.trajectory, sc
    return Trajectory.load(spec), None


def load_map(spec: str | None, trajectory: Any, scenario: Any) -> Any:
    """The runtime's map source: ``perceived`` (the map built online, no prior, over the mission's
    volume) or ``scenario:NAME`` (that world's ground truth, for the simulated autopilot)."""
    import numpy as np

    from hardware.cli import UsageError
    from hardware.runtime import FixedMap
    from hardware.sim import scenarios

    if spec is None:
        if scenario is None:
            raise UsageError(
                "--map is needed with a trajectory file: perceived (the on-board map) or scenario:NAME "
                "(a simulated world)"
            )
        spec = f"scenario:{scenario.name}"
    if spec == "perceived":
        from perception.pipeline import PerceivedMap

        if scenario is not None:
            region = scenarios.field_region(trajectory, scenario.world)
        else:  # the trajectory's bounding box grown by the look-ahead
            pos = np.asarray(trajectory.position, dtype=float)
            margin = np.array([5.0, 5.0, 2.5])
            region = (pos.min(axis=0) - margin, pos.max(axis=0) + margin)
        return PerceivedMap(region)
    if spec.startswith("scenario:"):
        world = scenarios.get(spec.split(":", 1)[1]).world
        return FixedMap(world.distance_field(0.1, scenarios.field_region(trajectory, world)))
    raise UsageError(f"unknown map '{spec}' (known: perceived, scenario:NAME)")


def load_channel_map(path: Path | None) -> Any:
    from hardware.operator_input import ChannelMap
    from mpc_teleop.errors import ConfigError

    if path is None:
        return ChannelMap()
    from mpc_teleop.params import MAX_CONFIG_BYTES, read_text_file

    text = read_text_file(path, "channel map", MAX_CONFIG_BYTES, ConfigError)
    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, RecursionError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    try:
        return ChannelMap(**data)
    except TypeError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _start_pose(spec: str | None, trajectory: Any, scenario: Any) -> Any:
    """The vehicle's known start pose (the estimator's initial state): ``X,Y,Z,YAW`` (m, rad, world
    ENU), or by default standing on the floor under the trajectory start, facing the scenario's
    start yaw (or the path's first heading)."""
    import math

    import numpy as np

    from hardware.cli import UsageError
    from hardware.links import Floor
    from mpc_teleop.state import VehicleState

    if spec is not None:
        try:
            x, y, z, yaw = (float(v) for v in spec.split(","))
        except ValueError:
            raise UsageError(f"--start-pose {spec!r}: X,Y,Z,YAW (m, m, m, rad)") from None
        if not all(math.isfinite(v) for v in (x, y, z, yaw)):
            raise UsageError(f"--start-pose {spec!r}: values must be finite")
        return VehicleState(0.0, np.array([x, y, z]), np.zeros(3), yaw)
    floor = Floor()
    p0 = np.array(trajectory.position[0], dtype=float)
    p0[2] = floor.height + floor.gear
    if scenario is not None:
        yaw = float(scenario.start_yaw)
    else:
        v = np.asarray(trajectory.velocity[min(1, len(trajectory.velocity) - 1)], dtype=float)
        yaw = math.atan2(float(v[1]), float(v[0])) if float(np.hypot(v[0], v[1])) > 1e-9 else 0.0
    return VehicleState(0.0, p0, np.zeros(3), yaw)


def run(args: argparse.Namespace) -> int:
    from hardware.cli import UsageError
    from hardware.commands.sim import load_config
    from hardware.mavlink.connection import Link
    from hardware.mavlink.errors import MavlinkError
    from hardware.mavlink.link import LinkParams, MavlinkLink
    from hardware.mavlink.operator import MavlinkOperator
    from hardware.mavlink.signing import SigningConfig, load_key
    from hardware.runtime import AutopilotState, Runtime, RuntimeParams, ScriptOperator
    from hardware.sim import scenarios
    from perception.errors import PerceptionError

    if args.out is not None:
        output_dir(args.out)  # before the flight, not after it
    cfg = load_config(args.config, args.law)
    trajectory, scenario = load_trajectory(args.trajectory)
    cmap = load_channel_map(args.channel_map)
    duration = args.duration
    if args.operator.startswith("script:"):
        script = scenarios.get(args.operator.split(":", 1)[1])
        operator: Any = ScriptOperator(script.operator.at, script.operator.end)
        duration = script.duration if duration is None else duration
    else:
        operator = MavlinkOperator(
            args.operator, cmap, cfg.speed.max_speed, cfg.speed.max_yaw_rate, args.operator_timeout
        )
    if args.state == "estimated" or args.map == "perceived":
        if args.camera is None:
            raise UsageError(
                "--state estimated and --map perceived need --camera (sim://HOST:PORT or a device)"
            )
    field = load_map(args.map, trajectory, scenario)
    vision_output = args.vision_output or ("odometry" if args.state == "estimated" else "none")
    try:
        params = LinkParams(
            autopilot=args.autopilot,
            hover_thrust=args.hover_thrust,
            request_mode=args.request_mode,
            mode_timeout=args.mode_timeout,
            connect_timeout=args.connect_timeout,
            heartbeat_timeout=args.heartbeat_timeout,
            lockstep=args.lockstep,
            ardupilot_rates=args.ardupilot_rates,
            vision_output=vision_output if args.state == "estimated" else "none",
            target_system=args.system,
        )
        signing = SigningConfig(load_key(args.signing_key), link_id=1) if args.signing_key else None
        mav = Link(args.connect, args.system, 191, signing)
        extra = (Link(args.operator_link, args.system, 191, signing),) if args.operator_link else ()
    except MavlinkError as exc:
        print(f"mpc-teleop fly: error: {exc}", file=sys.stderr)
        return 2
    link = MavlinkLink(mav, cfg, params, extra)
    sensors: list[Any] = []
    camera = None
    try:
        if args.camera is not None:
            from hardware.cameras import open_camera

            camera = open_camera(args.camera, args.calibration, link.autopilot_time, lockstep=args.lockstep)
            sensors.append(camera)
        if args.state == "estimated":
            from perception.estimator import Estimator, EstimatorParams

            est_params = (
                EstimatorParams() if args.vo_rate is None else EstimatorParams(camera_rate_hz=args.vo_rate)
            )
            state: Any = Estimator(_start_pose(args.start_pose, trajectory, scenario), est_params)
            link.position_covariance = lambda: state.position_covariance
        else:
            # predicted through a gap for the hold time; just before it ends there is no state, so a
            # position still missing hands the landing to the autopilot
            state = AutopilotState(
                cfg.vehicle,
                args.pose_timeout,
                max(args.pose_timeout, args.pose_timeout + args.pose_hold_time - 0.05),
            )
    except (PerceptionError, OSError) as exc:
        link.close()
        print(f"mpc-teleop fly: error: {exc}", file=sys.stderr)
        return 2
    from hardware import gui

    # the remote's second switch changes the page's view (section IV-C)
    switch = (
        (lambda: bool(operator.last is not None and operator.last.gui)) if hasattr(operator, "last") else None
    )
    station = gui.start(args, trajectory, cfg, name="fly", gui_switch=switch)
    log = _mission_log(args, trajectory, cfg, scenario, duration)
    runtime = Runtime(
        trajectory,
        cfg,
        link,
        state,
        field,
        operator,
        sensors=sensors,
        params=RuntimeParams(duration=duration, land=True, pose_hold_time=args.pose_hold_time),
        sinks=tuple(x.sink for x in (station, log) if x is not None),
        listeners=(lambda ev: _announce(ev, link), *((log.event,) if log is not None else ())),
        observers=(link.observe, *((log.observe,) if log is not None else ())),
    )

    def stop(_sig: int, _frame: object) -> None:
        if runtime.stop_requested:
            raise KeyboardInterrupt
        runtime.stop_requested = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    code = 0
    try:
        runtime.run()
    except MavlinkError as exc:
        print(f"mpc-teleop fly: refused to start: {exc}", file=sys.stderr)
        code = 2
    finally:
        link.close()
        if camera is not None:
            camera.close()
        if station is not None:
            station.stop()
    summary = {
        **runtime.summary(),
        "autopilot": params.autopilot.value,
        "law": cfg.law,
        "state_source": args.state,
        "map_source": "perceived" if args.map == "perceived" else "given",
        "link_counts": link.counts,
        "command_latency_s": link.command_latency,  # TIMESYNC: half the median round trip (None: none)
        "link": mav.counters.as_dict(),
        "operator_links": [x.counters.as_dict() for x in extra],
    }
    if hasattr(state, "metrics"):
        summary["estimator"] = state.metrics()
    if hasattr(field, "stats"):
        summary["perception"] = field.stats()
    if code == 0 and summary["final_state"] != "landed":
        code = 3
    if log is not None:
        log.close(summary, t=runtime.now)
    if args.out is not None:
        write(args.out, summary, runtime.series())
    print(json.dumps({k: summary[k] for k in ("final_state", "teleop_steps", "takeoff_s", "landing_s")}))
    return code


def _mission_log(args: argparse.Namespace, trajectory: Any, cfg: Any, scenario: Any, duration: Any) -> Any:
    """The MCAP mission log (``--log``, else ``OUT/mission.mcap`` with ``--out``; none with
    ``--no-log``), with the channels of :mod:`hardware.logs`."""
    from hardware import logs

    path = args.log if args.log is not None else (args.out / "mission.mcap" if args.out is not None else None)
    if path is None or args.no_log:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    mission = {
        "name": scenario.name if scenario is not None else str(args.trajectory),
        "kind": "fly",
        "scenario": scenario.name if scenario is not None else None,
        "law": cfg.law,
        "duration": duration,
        "config": cfg.to_dict(),
        "options": {
            k: str(v)
            for k, v in vars(args).items()
            if not k.startswith("_") and not callable(v) and k not in ("gui_token", "signing_key")
        },
    }
    given = args.map is None or str(args.map).startswith("scenario:")  # the scenario's world is the map
    world = scenario.world if scenario is not None and given else None
    return logs.MissionLog(
        path, mission=mission, trajectory=trajectory, world=world, foxglove_port=args.foxglove_port
    )


def _announce(ev: Any, link: Any) -> None:
    """A mission event to stderr and, as STATUSTEXT, to the autopilot's link (the ground station)."""
    text = ev.text()
    print(f"[{ev.time:8.2f}] {text}", file=sys.stderr, flush=True)
    for x in (link.link, *link.operator_links):
        x.send(lambda mav: mav.statustext_encode(6 if ev.accepted else 4, text[:50].encode()))


def write(out: Path, summary: dict[str, Any], series: dict[str, Any]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "fly_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    keys = list(series)
    with (out / "fly_series.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(keys)
        for row in zip(*(series[k] for k in keys), strict=True):
            w.writerow([f"{x:.6g}" for x in row])
