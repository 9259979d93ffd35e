"""``mpc-teleop sitl --world SCENARIO``: a PX4-style simulated autopilot on UDP (see
:mod:`hardware.mavlink.sitl`), so ``mpc-teleop fly`` runs against it unchanged."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hardware.camera_transport import FrameServer
    from hardware.mavlink.sensor_stream import SensorStream
    from hardware.sim.world import World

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
        "--lockstep-timeout",
        type=number(0.0, 60.0, lo_open=True, unit=" s"),
        default=0.1,
        help="in lockstep, free-run in real time after this long without a setpoint, wall s (default 0.1; "
        "raise it when the runner is slow, e.g. the full stack, so that every step waits for its setpoint)",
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
        "--timesync-hz",
        type=number(0.0, 100.0, unit=" Hz"),
        default=0.0,
        help="TIMESYNC requests per second on the onboard link, as ArduPilot sends them (default 0: none)",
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
    p.add_argument(
        "--seed", type=integer(0, 2**32 - 1), default=0, help="seed of the plant and the sensors (default 0)"
    )
    p.add_argument(
        "--sensors",
        action="store_true",
        help="publish the simulated IMU (HIGHRES_IMU), its attitude estimate (ATTITUDE_QUATERNION) and the "
        "downward telemeter (DISTANCE_SENSOR)",
    )
    p.add_argument(
        "--camera-port",
        type=integer(0, 65535),
        default=None,
        help="serve the simulated stereo camera on 127.0.0.1:PORT (fly --camera sim://127.0.0.1:PORT); "
        "implies --sensors",
    )
    p.add_argument(
        "--camera-rates",
        default="10,15",
        help="frame rates of the camera's consumers, Hz: the camera runs at the fastest, each consumer "
        "taking the first frame of each of its periods (default 10,15: the perceived map's and the estimator's)",
    )
    p.add_argument(
        "--camera-outage",
        default=None,
        help="START,END: no frames in this window of the autopilot's clock, s (the odometry loses track)",
    )
    p.add_argument(
        "--image-scale",
        type=number(1.0, 16.0),
        default=1.0,
        help="images this many times smaller per side than 640x480",
    )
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
            timesync_hz=args.timesync_hz,
            lockstep=args.lockstep,
            lockstep_timeout=args.lockstep_timeout,
        )
        onboard = Link(args.onboard, 1, 1, signing)
        gcs = None if args.gcs == "none" else Link(args.gcs, 1, 1, signing)
    except MavlinkError as exc:
        print(f"mpc-teleop sitl: error: {exc}", file=sys.stderr)
        return 2
    from hardware.links import Floor

    floor = Floor()  # the body origin stands on the landing gear, as in the in-process simulator
    start = scenario.trajectory.position[0].copy()
    start[2] = floor.height + floor.gear
    sensors, frames = None, None
    if args.sensors or args.camera_port is not None:
        sensors, frames = _sensors(args, scenario.world)
    ap = SimulatedAutopilot(
        scenario.world, start, scenario.start_yaw, onboard, gcs, params, seed=args.seed,
        ground=float(start[2]), sensors=sensors,
    )  # fmt: skip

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
        if frames is not None:
            frames.close()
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


def _sensors(args: argparse.Namespace, world: World) -> tuple[SensorStream, FrameServer | None]:
    """The simulated IMU, telemeter and (with ``--camera-port``) stereo camera and its server, seeded
    as the in-process simulator seeds them (IMU seed + 1, telemeter seed + 2, camera seed)."""
    from hardware.cli import UsageError
    from hardware.mavlink.sensor_stream import SensorStream  # noqa: F811 - the runtime import
    from hardware.sim.imu import Imu
    from hardware.sim.rangefinder import Rangefinder

    camera = server = None
    if args.camera_port is not None:
        from hardware.camera_transport import FrameServer
        from hardware.sim.camera import StereoCamera, StereoRig
        from hardware.sim.sensors import SimulatedCamera

        try:
            rates = [float(x) for x in args.camera_rates.split(",") if x.strip()]
        except ValueError:
            raise UsageError(f"--camera-rates {args.camera_rates!r}: comma-separated rates in Hz") from None
        if not rates or not all(0 < r <= 100 for r in rates) or not args.image_scale >= 1.0:
            raise UsageError("--camera-rates: rates in (0, 100] Hz; --image-scale: 1 or more")
        rig = StereoRig() if args.image_scale == 1.0 else StereoRig().scaled(args.image_scale)
        camera = SimulatedCamera(StereoCamera(world, rig, seed=args.seed), rates)
        server = FrameServer("127.0.0.1", args.camera_port, camera.calibration, camera.mount)
        print(f"sitl: stereo camera on sim://127.0.0.1:{server.port}", file=sys.stderr, flush=True)
    outages: tuple[tuple[float, float], ...] = ()
    if args.camera_outage is not None:
        try:
            a, b = (float(x) for x in args.camera_outage.split(","))
        except ValueError:
            raise UsageError(f"--camera-outage {args.camera_outage!r}: START,END in s") from None
        if not a < b:
            raise UsageError(f"--camera-outage {args.camera_outage!r}: START must be before END")
        outages = ((a, b),)
    stream = SensorStream(
        Imu(seed=args.seed + 1), Rangefinder(world, seed=args.seed + 2), camera, server, outages
    )
    return stream, server
