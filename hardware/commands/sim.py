"""``mpc-teleop sim SCENARIO``: fly a mission in the built-in simulator, faster than real time."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hardware.arguments import input_file, integer, output_dir, output_file
from mpc_teleop.laws import available_laws
from mpc_teleop.params import ControllerConfig
from mpc_teleop.trajectory import Trajectory

NAME = "sim"
HELP = "fly a simulated inspection mission (wall, pillar, aisles) and write plots and a summary"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from hardware.sim.scenarios import SCENARIOS

    p.add_argument("scenario", help=f"mission: {', '.join(SCENARIOS)}")
    p.add_argument(
        "--law", default=None, help="speed law: mpc or analytic (default: the configuration's, 'mpc')"
    )
    p.add_argument("--out", type=Path, default=None, help="output directory (default: runs/SCENARIO-LAW)")
    p.add_argument(
        "--seed", type=integer(0, 2**32 - 1), default=0, help="seed of every random draw (default 0)"
    )
    p.add_argument("--config", type=input_file, default=None, help="controller configuration (TOML)")
    p.add_argument(
        "--trajectory",
        type=input_file,
        default=None,
        help="fly this trajectory file (CSV, see mpc_teleop.trajectory) instead of the mission's own",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--map",
        choices=("truth", "perceived"),
        default="truth",
        help="distance field: the world's own geometry, or the map built online by the stereo chain",
    )
    p.add_argument(
        "--state",
        choices=("truth", "estimated"),
        default="truth",
        help="state: the plant's (noisy) truth, or the on-board estimator (IMU + stereo VO + Kalman filter)",
    )
    p.add_argument(
        "--rig",
        choices=("recommended", "inspection"),
        default="recommended",
        help="the stereo pairs (with --map perceived): 'recommended', the inspection pair and an "
        "obstacle pair facing the mission's direction of travel, with the stereo speckle window the "
        "obstacle pair needs (hardware.sim.rig), or 'inspection', the inspection pair alone with the "
        "mapping's defaults (default recommended)",
    )
    p.add_argument(
        "--start",
        choices=("ground", "air"),
        default="ground",
        help="ground: take off from the floor under the trajectory start and land at the end, as a "
        "real mission (default); air: start in the air at the trajectory start and end in the air",
    )
    from hardware.gui.session import add_sim_arguments

    add_sim_arguments(p)  # --gui, --realtime, --duration, --log, --foxglove-port


def load_config(path: Path | None, law: str | None) -> ControllerConfig:
    cfg = ControllerConfig.from_toml(path) if path is not None else ControllerConfig()
    if law is not None:
        if law not in available_laws():
            from mpc_teleop.errors import ConfigError

            raise ConfigError(f"unknown speed law '{law}' (available: {', '.join(sorted(available_laws()))})")
        cfg = cfg.replace(law=law)
    return cfg


def run(args: argparse.Namespace) -> int:
    from hardware.sim import report, rig, scenarios
    from hardware.sim.runner import SimOptions, Simulation

    scenario = scenarios.get(args.scenario)
    cfg = load_config(args.config, args.law)
    if args.trajectory is not None:
        scenario = scenarios.with_trajectory(scenario, Trajectory.load(args.trajectory))
    out = output_dir(args.out or Path("runs") / f"{scenario.name}-{cfg.law}")
    if getattr(args, "log", None) is not None:
        output_file(args.log, "--log")
    out.mkdir(parents=True, exist_ok=True)
    from hardware.gui.session import SimSession

    session = SimSession(args, scenario, cfg, out)
    recommended_rig = args.map == "perceived" and args.rig == "recommended"
    sim = Simulation(
        session.scenario,
        cfg,
        SimOptions(
            seed=args.seed,
            progress=not args.quiet and sys.stderr.isatty(),
            start_on_ground=args.start == "ground",
            land=args.start == "ground",
            map=args.map,
            state="estimated" if args.state == "estimated" else "truth",
            # paced to the wall clock, the camera's frames are rendered and mapped off the loop
            frame_worker=bool(args.realtime),
            rig=rig.recommended(scenario, max_yaw_rate=cfg.speed.max_yaw_rate) if recommended_rig else None,
            perception=rig.recommended_perception() if recommended_rig else None,
        ),
        sinks=session.sinks,
        operator=session.operator,
        listeners=[session.log.event] if session.log is not None else [],
        observers=[session.log.observe] if session.log is not None else [],
        pacer=session.pace,
    )
    result = None
    try:
        result = sim.run()
        session.add_figures(result.summary)
    finally:
        session.close(result)
    report.write_summary(out / "summary.json", result.summary)
    report.write_series(out / "series.csv", result.series)
    if "perception" in result.summary:
        report.write_summary(out / "perception.json", result.summary["perception"])
    figures = [] if args.no_plots else report.plot(result, out)
    if sim.perceived is not None and not args.no_plots:
        figures += sim.perceived.plot(result, out)
    if sim.estimator is not None and not args.no_plots:
        from perception import estimation_plots

        est = sim.estimator
        figures += estimation_plots.plot(
            result.series, result.summary, out, f"{scenario.name} ({cfg.law})", est.params, est.kalman_params
        )
    print(report.format_summary(result.summary))
    print(f"\nwrote {out / 'summary.json'}, {out / 'series.csv'}" + "".join(f", {p}" for p in figures))
    if session.log_path is not None:
        print(f"mission log: {session.log_path}")
    return 0
