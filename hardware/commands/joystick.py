"""``mpc-teleop joystick --connect URL``: the ground station's remote control, a gamepad or USB radio
through SDL (or the keyboard), sent as MANUAL_CONTROL at 20-50 Hz."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable

from hardware.arguments import MAX_DURATION, input_file, integer, number

NAME = "joystick"
HELP = "send MANUAL_CONTROL from a gamepad, USB radio or the keyboard to the vehicle"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--connect",
        default="udpin:127.0.0.1:14550",
        help="link to the vehicle (pymavlink URL; default %(default)s: a ground station listens where PX4 sends)",
    )
    p.add_argument(
        "--rate",
        type=number(20.0, 50.0, unit=" Hz"),
        default=25.0,
        help="MANUAL_CONTROL rate, Hz, 20-50 (default 25)",
    )
    p.add_argument("--device", type=integer(0, 255), default=0, help="SDL joystick index (default 0)")
    p.add_argument(
        "--speed-axis", type=integer(0, 255), default=1, help="SDL axis of the speed stick (default 1)"
    )
    p.add_argument(
        "--yaw-axis", type=integer(0, 255), default=3, help="SDL axis of the yaw stick (default 3)"
    )
    p.add_argument("--keyboard", action="store_true", help="use the terminal keyboard instead")
    p.add_argument("--target", type=integer(1, 255), default=1, help="the vehicle's system id (default 1)")
    p.add_argument("--signing-key", type=input_file, default=None, help="MAVLink 2 signing key file")
    p.add_argument(
        "--duration",
        type=number(0.0, MAX_DURATION, lo_open=True, unit=" s"),
        default=None,
        help="stop after this long, s",
    )


def _encoded(msg: object) -> Callable[[object], object]:
    """A ``Link.send`` builder of a message already encoded."""
    return lambda _mav: msg


def run(args: argparse.Namespace) -> int:
    from hardware.devices import Gamepad, Keyboard
    from hardware.mavlink.connection import Link
    from hardware.mavlink.errors import MavlinkError
    from hardware.mavlink.signing import SigningConfig, load_key
    from hardware.operator_input import ChannelMap, to_manual_control

    if not 20.0 <= args.rate <= 50.0:
        print("mpc-teleop joystick: error: --rate must be within 20-50 Hz", file=sys.stderr)
        return 2
    try:
        device = Keyboard() if args.keyboard else Gamepad(args.device, args.speed_axis, args.yaw_axis)
    except RuntimeError as exc:
        print(f"mpc-teleop joystick: error: {exc}", file=sys.stderr)
        return 2
    try:
        signing = SigningConfig(load_key(args.signing_key), link_id=2) if args.signing_key else None
        link = Link(args.connect, 255, 190, signing)
    except MavlinkError as exc:
        device.close()
        print(f"mpc-teleop joystick: error: {exc}", file=sys.stderr)
        return 2
    cmap = ChannelMap()
    print(f"joystick: {device.name} -> {args.connect} at {args.rate:.0f} Hz", file=sys.stderr)
    period = 1.0 / args.rate
    t_end = None if args.duration is None else time.monotonic() + args.duration
    last_hb = 0.0
    try:
        while t_end is None or time.monotonic() < t_end:
            now = time.monotonic()
            if now - last_hb > 1.0:
                last_hb = now
                link.send(lambda mav: mav.heartbeat_encode(6, 8, 0, 0, 4))  # MAV_TYPE_GCS
            s = device.read()
            f = to_manual_control(s.speed, s.yaw, s.relative, s.gui, cmap)
            msg = link.mav.manual_control_encode(args.target, f["x"], f["y"], f["z"], f["r"], f["buttons"])
            link.send(_encoded(msg))
            for reply in link.poll(0.0):
                if reply.get_type() == "STATUSTEXT":
                    print(f"vehicle: {reply.text}", file=sys.stderr)
            time.sleep(max(period - (time.monotonic() - now), 0.0))
    except KeyboardInterrupt:
        pass
    finally:
        device.close()
        link.close()
    return 0
