"""``mpc-teleop trajectory``: write a mission's reference trajectory to a file, or check a file."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from hardware.arguments import output_file

NAME = "trajectory"
HELP = "export a mission's reference trajectory (CSV) or check a trajectory file"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    e = sub.add_parser("export", help="write SCENARIO's trajectory to FILE")
    e.add_argument("scenario")
    e.add_argument("file", type=Path)
    c = sub.add_parser("check", help="load FILE and print what it holds, or the first problem found")
    c.add_argument("file", type=Path)


def run(args: argparse.Namespace) -> int:
    from hardware.sim import scenarios
    from mpc_teleop.trajectory import Trajectory

    if args.action == "export":
        tr = scenarios.get(args.scenario).trajectory
        output_file(args.file, "FILE")
        tr.save(args.file)
        print(f"wrote {args.file}: {tr.n + 1} samples, {tr.duration:.2f} s, {tr.length:.2f} m")
        return 0
    tr = Trajectory.load(args.file)
    speed = np.linalg.norm(tr.velocity, axis=1)
    acc = np.linalg.norm(tr.acceleration, axis=1)
    print(
        f"{args.file}: ok, {tr.n + 1} samples at {tr.timestep} s ({tr.duration:.2f} s), {tr.length:.2f} m, "
        f"max speed {speed.max():.3f} m/s (v_ref {tr.reference_speed}), "
        f"max acceleration {acc.max():.3f} m/s^2 (limit {tr.max_acceleration})"
    )
    return 0
