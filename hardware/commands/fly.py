"""``mpc-teleop fly``: the onboard runner, the controller flying a PX4 or ArduPilot autopilot over
MAVLink (see :mod:`hardware.mavlink.runner`).

The distance field: ``--map scenario:NAME`` loads a scenario's ground-truth map (the simulated
autopilot); a real flight takes the on-board perceived map of the perception pipeline.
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
        "--map", default=None, help="distance field: scenario:NAME (default: the trajectory's scenario)"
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
    p.add_argument("--pose-timeout", type=_TIMEOUT, default=0.3, help="pose lost: hold, s (default 0.3)")
    p.add_argument("--pose-hold-time", type=_TIMEOUT, default=2.0, help="then land after, s (default 2)")
    p.add_argument(
        "--system", type=integer(1, 255), default=1, help="the vehicle's MAVLink system id (default 1)"
    )
    p.add_argument("--out", type=Path, default=None, help="write fly_summary.json and fly_series.csv here")
    from hardware import gui

    gui.add_arguments(p)


class GroundTruthMap:
    """A scenario's world as a voxel map and its EDT, built once; always fresh."""

    def __init__(self, name: str, trajectory: Any) -> None:
        from hardware.sim import scenarios

        world = scenarios.get(name).world
        self.field = world.distance_field(0.1, scenarios.field_region(trajectory, world))

    def update(self, now: float) -> Any:
        self.field.stamp = now
        return self.field


def load_trajectory(spec: str) -> tuple[Any, Any]:
    """(trajectory, scenario or None) of ``scenario:NAME`` or a CSV file."""
    from hardware.sim import scenarios
    from mpc_teleop.trajectory import Trajectory

    if spec.startswith("scenario:"):
        sc = scenarios.get(spec.split(":", 1)[1])
        return sc.trajectory, sc
    return Trajectory.load(spec), None


def load_map(spec: str | None, trajectory: Any, scenario: Any) -> Any:
    from hardware.cli import UsageError

    if spec is None:
        if scenario is None:
            raise UsageError(
                "--map is needed with a trajectory file: scenario:NAME for a simulated autopilot "
                "(a real flight takes the on-board perceived map)"
            )
        spec = f"scenario:{scenario.name}"
    if spec.startswith("scenario:"):
        return GroundTruthMap(spec.split(":", 1)[1], trajectory)
    raise UsageError(f"unknown map '{spec}' (known: scenario:NAME)")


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


def run(args: argparse.Namespace) -> int:
    from hardware.commands.sim import load_config
    from hardware.mavlink.connection import Link
    from hardware.mavlink.errors import MavlinkError
    from hardware.mavlink.failsafe import FailsafeParams
    from hardware.mavlink.runner import MavlinkOperator, OnboardRunner, RunnerParams, ScriptOperator
    from hardware.mavlink.signing import SigningConfig, load_key
    from hardware.sim import scenarios

    if args.out is not None:
        output_dir(args.out)  # before the flight, not after it
    cfg = load_config(args.config, args.law)
    trajectory, scenario = load_trajectory(args.trajectory)
    cmap = load_channel_map(args.channel_map)
    if args.operator.startswith("script:"):
        operator: Any = ScriptOperator(scenarios.get(args.operator.split(":", 1)[1]).operator)
    else:
        operator = MavlinkOperator(args.operator, cmap, cfg.speed.max_speed, cfg.speed.max_yaw_rate)
    duration = args.duration
    if duration is None and args.operator.startswith("script:"):
        duration = scenarios.get(args.operator.split(":", 1)[1]).duration
    field = load_map(args.map, trajectory, scenario)
    try:
        params = RunnerParams(
            autopilot=args.autopilot,
            hover_thrust=args.hover_thrust,
            request_mode=args.request_mode,
            mode_timeout=args.mode_timeout,
            duration=duration,
            lockstep=args.lockstep,
            ardupilot_rates=args.ardupilot_rates,
            target_system=args.system,
            failsafe=FailsafeParams(
                args.operator_timeout, args.heartbeat_timeout, args.pose_timeout, args.pose_hold_time
            ),
        )
        signing = SigningConfig(load_key(args.signing_key), link_id=1) if args.signing_key else None
        link = Link(args.connect, args.system, 191, signing)
        extra = (Link(args.operator_link, args.system, 191, signing),) if args.operator_link else ()
    except MavlinkError as exc:
        print(f"mpc-teleop fly: error: {exc}", file=sys.stderr)
        return 2
    from hardware import gui

    station = gui.start(args, trajectory, cfg, name="fly")
    runner = OnboardRunner(
        link,
        trajectory,
        cfg,
        field,
        operator,
        params,
        operator_links=extra,
        sinks=(station.sink,) if station is not None else (),
    )

    def stop(_sig: int, _frame: object) -> None:
        if runner.stop_requested:
            raise KeyboardInterrupt
        runner.stop_requested = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    code = 0
    try:
        summary = runner.run()
    except MavlinkError as exc:
        print(f"mpc-teleop fly: refused to start: {exc}", file=sys.stderr)
        summary, code = runner.summary(), 2
    finally:
        link.close()
        for x in extra:
            x.close()
        if station is not None:
            station.stop()
    if code == 0 and summary["final_state"] != "landed":
        code = 3
    if args.out is not None:
        write(args.out, summary, runner.series())
    print(json.dumps({k: summary[k] for k in ("final_state", "teleop_steps", "final_progress")}))
    return code


def write(out: Path, summary: dict[str, Any], series: dict[str, Any]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "fly_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    keys = list(series)
    with (out / "fly_series.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(keys)
        for row in zip(*(series[k] for k in keys), strict=True):
            w.writerow([f"{x:.6g}" for x in row])
