"""``mpc-teleop sitl --world SCENARIO``: a PX4-style simulated autopilot on UDP (see
:mod:`hardware.mavlink.sitl`), so ``mpc-teleop fly`` runs against it unchanged."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from hardware.arguments import duration, input_file, integer, number, output_dir

NAME = "sitl"
HELP = "run a PX4-style simulated autopilot (the simulator's plant) behind MAVLink on UDP"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from hardware.sim.scenarios import SCENARIOS

    p.add_argument(
        "--world", default="wall", help=f"scenario whose world and start to use: {', '.join(SCENARIOS)}"
    )
    p.add_argument(
        "--onboard",
        default="udpout:127.0.0.1:14540",
        help="link to the onboard runner or offboard SDK; as PX4, it sends to 14540 (default %(default)s)",
    )
    p.add_argument(
        "--gcs",
        default="udpout:127.0.0.1:14550",
        help="link to the ground station, as PX4 sends to 14550 ('none': off; default %(default)s)",
    )
    p.add_argument(
        "--lockstep", action="store_true", help="one plant step per setpoint (faster than real time)"
    )
    p.add_argument(
        "--hover-thrust",
        type=number(0.0, 1.0, lo_open=True),
        default=0.5,
        help="normalised hover thrust (default 0.5)",
    )
    p.add_argument(
        "--attitude-hz",
        type=number(1.0, 1000.0, unit=" Hz"),
        default=100.0,
        help="ATTITUDE_QUATERNION rate (default 100)",
    )
    p.add_argument(
        "--position-hz",
        type=number(1.0, 1000.0, unit=" Hz"),
        default=50.0,
        help="LOCAL_POSITION_NED rate (default 50)",
    )
    p.add_argument(
        "--offboard-loss", choices=("hold", "land", "rtl"), default="hold", help="after COM_OF_LOSS_T"
    )
    p.add_argument(
        "--offboard-loss-timeout",
        type=number(0.0, 60.0, lo_open=True, unit=" s"),
        default=1.0,
        help="COM_OF_LOSS_T, s (default 1)",
    )
    p.add_argument("--duration", type=duration, default=None, help="stop after this simulated time, s")
    p.add_argument(
        "--exit-after-landing", action="store_true", help="stop once landed and disarmed after a flight"
    )
    p.add_argument(
        "--signing-key", type=input_file, default=None, help="MAVLink 2 signing key file (64 hex digits)"
    )
    p.add_argument("--seed", type=integer(0, 2**32 - 1), default=0, help="seed of the plant (default 0)")
    p.add_argument("--out", type=Path, default=None, help="write sitl_summary.json and sitl_series.csv here")


def run(args: argparse.Namespace) -> int:
    from hardware.mavlink.connection import Link
    from hardware.mavlink.errors import MavlinkError
    from hardware.mavlink.signing import SigningConfig, load_key
    from hardware.mavlink.sitl import SimulatedAutopilot, SitlParams
    from hardware.sim import scenarios

    if args.out is not None:
        output_dir(args.out)
    scenario = scenarios.get(args.world)
    try:
        signing = SigningConfig(load_key(args.signing_key)) if args.signing_key else None
        params = SitlParams(
            hover_thrust=args.hover_thrust,
            attitude_hz=args.attitude_hz,
            position_hz=args.position_hz,
            offboard_loss_action=args.offboard_loss,
            offboard_loss_timeout=args.offboard_loss_timeout,
            lockstep=args.lockstep,
        )
        onboard = Link(args.onboard, 1, 1, signing)
        gcs = None if args.gcs == "none" else Link(args.gcs, 1, 1, signing)
    except MavlinkError as exc:
        print(f"mpc-teleop sitl: error: {exc}", file=sys.stderr)
        return 2
    start = scenario.trajectory.position[0].copy()
    start[2] = 0.0
    ap = SimulatedAutopilot(scenario.world, start, scenario.start_yaw, onboard, gcs, params, seed=args.seed)

    def stop(_sig: int, _frame: object) -> None:
        ap.stop = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(
        f"sitl: {scenario.name} world, onboard {args.onboard}, gcs {args.gcs}"
        + (", lockstep" if args.lockstep else ", real time"),
        file=sys.stderr,
        flush=True,
    )
    try:
        ap.run(duration=args.duration, exit_after_landing=args.exit_after_landing)
    finally:
        if args.out is not None:
            ap.write(args.out)
        onboard.close()
        if gcs is not None:
            gcs.close()
    s = ap.summary()
    print(
        f"sitl: done at t = {s['duration_s']:.2f} s, min clearance {s['min_obstacle_distance_m']:.3f} m, "
        f"collisions {s['collisions']}",
        file=sys.stderr,
    )
    return 0
