"""``mpc-teleop replay LOG --law LAW``: re-fly a simulated mission's recorded operator inputs with
another speed law, in the same world, trajectory, configuration and seed, and plot both flights
side by side."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from hardware.arguments import MAX_DURATION, MIN_DURATION, input_file, output_dir

NAME = "replay"
HELP = "re-fly the operator inputs of a mission log (MCAP) with another law and compare both flights"

_COMPARED = (
    ("min_obstacle_distance_m", "min obstacle distance, m"),
    ("safety_breaches", "steps under d_safe"),
    ("collisions", "collisions"),
    ("stop_distances_m", "stop distances, m"),
    ("max_speed_mps", "max speed, m/s"),
    ("tracking_rmse_m", "tracking RMSE, m"),
    ("avoidance_active_s", "avoidance active, s"),
    ("fallbacks", "fallback steps"),
    ("final_progress", "final progress"),
    ("step_time_p50_ms", "step time p50, ms"),
    ("step_time_p99_ms", "step time p99, ms"),
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", type=input_file, help="mission log written by 'mpc-teleop sim' (OUT/mission.mcap)")
    p.add_argument("--law", required=True, help="speed law to re-fly with (analytic, mpc when installed)")
    p.add_argument("--scenario", default=None, help="world to fly in (default: the log's scenario)")
    p.add_argument("--out", type=Path, default=None, help="output directory (default: next to the log)")
    p.add_argument("--no-plots", action="store_true", help="skip the figure")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def compare_table(recorded: dict[str, Any], replayed: dict[str, Any], laws: tuple[str, str]) -> str:
    """A Markdown table of both summaries."""
    lines = [f"| | recorded ({laws[0]}) | replayed ({laws[1]}) |", "|---|---|---|"]
    for key, label in _COMPARED:
        lines.append(f"| {label} | {_fmt(recorded.get(key, '-'))} | {_fmt(replayed.get(key, '-'))} |")
    return "\n".join(lines)


def replay(
    log_path: Path,
    law: str,
    scenario_name: str | None = None,
    progress: bool = False,
    field_provider: Any = None,
) -> tuple[Any, Any]:
    """Re-fly a log with ``law``; returns (the log read back, the new flight's SimResult).

    ``field_provider`` replaces the distance field (default: the kind the mission flew on,
    ground truth or the perceived map)."""
    from hardware.logs import LogError, read_log
    from hardware.sim import scenarios
    from hardware.sim.runner import SimOptions, Simulation
    from mpc_teleop.errors import ConfigError
    from mpc_teleop.laws import available_laws
    from mpc_teleop.params import ControllerConfig

    data = read_log(log_path)
    m = data.mission
    name = scenario_name or m.get("scenario")
    if not name:
        raise LogError(f"{log_path}: the log names no simulated world; pass --scenario NAME")
    if not isinstance(name, str):
        raise LogError(f"{log_path}: /mission scenario is not a name")
    if not isinstance(m.get("options", {}), dict):
        raise LogError(f"{log_path}: /mission options is not a table")
    if not data.operator:
        raise LogError(f"{log_path}: no operator input recorded (/operator is empty)")
    if law not in available_laws():
        raise ConfigError(f"unknown speed law '{law}' (available: {', '.join(sorted(available_laws()))})")
    cfg = ControllerConfig.from_dict(m.get("config") or {}, source=f"{log_path} /mission").replace(law=law)
    scenario = scenarios.get(name)
    trajectory = data.rebuild_trajectory()
    if trajectory is not None:
        scenario = scenarios.with_trajectory(scenario, trajectory)
    duration = _recorded_number(log_path, m, "duration", scenario.duration)
    if not MIN_DURATION <= duration <= MAX_DURATION:
        raise LogError(
            f"{log_path}: /mission duration = {duration!r} s: allowed range is [{MIN_DURATION}, {MAX_DURATION}]"
        )
    import dataclasses

    scenario = dataclasses.replace(scenario, duration=duration)
    recorded_seed = _recorded_number(log_path, m, "seed", 0)
    if recorded_seed != int(recorded_seed) or not 0 <= recorded_seed < 2**32:
        raise LogError(f"{log_path}: /mission seed = {recorded_seed!r}: expected an integer in [0, 2^32)")
    seed = int(recorded_seed)
    options = m.get("options") or {}
    sim = Simulation(
        scenario,
        cfg,
        SimOptions(
            seed=seed,
            progress=progress,
            map="perceived" if field_provider is None and options.get("map") == "perceived" else "truth",
            start_on_ground=options.get("start", "air") == "ground",
            land=options.get("start", "air") == "ground",
        ),
        operator=data.operator_source(),
        field_provider=field_provider,
    )
    return data, sim.run()


def _recorded_number(log_path: Path, mission: dict[str, Any], key: str, default: float) -> float:
    """A number of the /mission record (``default`` when absent); anything else is a LogError."""
    from hardware.logs import LogError

    value = mission.get(key)
    if value is None:
        return float(default)
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        value = float("inf")
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(float(value)):
        raise LogError(f"{log_path}: /mission {key} = {str(value)[:40]!r}: expected a finite number")
    return float(value)


def plot(data: Any, result: Any, out: Path) -> Path:
    """Both flights side by side: speeds, distance to the closest obstacle, top view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    av = result.config.avoidance
    s = result.series
    rec_law = data.mission.get("law", "?")
    t_rec = data.series("t")
    flights = [
        (
            f"recorded ({rec_law})",
            t_rec,
            data.series("speed_operator"),
            data.series("speed_filtered"),
            data.series("speed_real"),
            data.series("clearance"),
            data.series("avoidance_active"),
            data.positions(),
        ),
        (
            f"replayed ({result.config.law})",
            s["t"],
            s["operator_speed"],
            s["commanded_speed"],
            s["path_speed"],
            s["clearance_map"],
            s["avoidance_active"],
            np.column_stack([s["x"], s["y"], s["z"]]),
        ),
    ]
    fig, axes = plt.subplots(3, 2, figsize=(13, 11), sharex="row", sharey="row")
    path = result.scenario.trajectory.position
    for col, (title, t, op, filt, real, clear, active, pos) in enumerate(flights):
        ax = axes[0, col]
        on = np.nan_to_num(active) > 0
        ax.fill_between(
            t, 0, 1, where=on, color="0.88", transform=ax.get_xaxis_transform(), lw=0, label="avoidance"
        )
        ax.plot(t, op, "k--", lw=1, label="operator $v_{des}$")
        ax.plot(t, filt, color="tab:orange", lw=1.5, label="filtered $v_f$")
        ax.plot(t, real, color="tab:blue", lw=1, label="real (along path)")
        ax.set_title(title)
        ax.set_ylabel("speed, m/s")
        ax.legend(loc="lower left", fontsize=8)
        ax = axes[1, col]
        ax.plot(t, clear, color="k", lw=1.2, label="closest obstacle (map)")
        for d, name, c in (
            (av.activation_distance, "$d_{act}$", "tab:green"),
            (av.desired_distance, "$d_{des}$", "tab:orange"),
            (av.safety_distance, "$d_{safe}$", "tab:red"),
        ):
            ax.axhline(d, color=c, ls=":", lw=1, label=name)
        ax.set_ylim(0, max(2 * av.activation_distance, 1.0))
        ax.set_ylabel("distance, m")
        ax.set_xlabel("t, s")
        ax.legend(loc="upper right", fontsize=8)
        ax = axes[2, col]
        ax.plot(path[:, 0], path[:, 1], color="tab:green", lw=2, label="reference")
        ax.plot(pos[:, 0], pos[:, 1], color="tab:red", lw=1, label="flown")
        for ob in result.scenario.world.obstacles:
            if getattr(ob, "name", "") in ("floor", "ceiling"):
                continue
            if hasattr(ob, "radius"):
                ax.add_patch(plt.Circle((ob.x, ob.y), ob.radius, color="0.6"))
            else:
                ax.add_patch(
                    plt.Rectangle((ob.lo[0], ob.lo[1]), ob.hi[0] - ob.lo[0], ob.hi[1] - ob.lo[1], color="0.6")
                )
        lo, hi = path.min(axis=0) - 3, path.max(axis=0) + 3
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel("x (east), m")
        ax.set_ylabel("y (north), m")
        ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"{result.scenario.name}: the same operator inputs, {rec_law} vs {result.config.law} law")
    fig.tight_layout()
    target = out / "replay.png"
    fig.savefig(target, dpi=110)
    plt.close(fig)
    return target


def run(args: argparse.Namespace) -> int:
    import sys

    from hardware.sim import report

    out = output_dir(args.out or args.log.parent / f"replay-{args.law}")  # before the flight
    data, result = replay(args.log, args.law, args.scenario, progress=not args.quiet and sys.stderr.isatty())
    out.mkdir(parents=True, exist_ok=True)
    recorded = (data.summary or {}).get("summary") or {}
    both = {"log": str(args.log), "recorded": recorded, "replayed": result.summary}
    (out / "replay.json").write_text(json.dumps(both, indent=2, default=report._json_default) + "\n")
    report.write_series(out / "series.csv", result.series)
    figure = None if args.no_plots else plot(data, result, out)
    print(compare_table(recorded, result.summary, (data.mission.get("law", "?"), result.config.law)))
    print(f"\nwrote {out / 'replay.json'}, {out / 'series.csv'}" + (f", {figure}" if figure else ""))
    return 0
