"""The paper's three inspection missions (section V) flown by every speed law, side by side.

Each mission (``wall``, ``pillar``, ``aisles`` of :mod:`hardware.sim.scenarios`) is flown by every
available speed law with the same seed; the table holds the ``summary.json`` fields of
``mpc-teleop sim`` (documented in docs/missions.md), one row per mission and law, and the times at
which the flight reached the path's turnarounds (``turnarounds_s``; the paper's aisles flight: 96 s
and 186 s). Writes
``OUT/missions.json``, ``OUT/missions.md``, one overlay figure per mission (speed and distance to
the closest obstacle against time, laws overlaid) and, per flight, the figures of ``mpc-teleop sim``
under ``OUT/missions/MISSION-LAW/``.

Run: ``python -m benchmarks.missions --out runs/benchmarks``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

from .common import base_parser, law_variants, markdown_table, write_json, write_markdown

NAME = "missions"

#: the summary fields shown in the table (every field is in the JSON)
TABLE_COLUMNS = (
    "scenario",
    "law",
    "collisions",
    "safety_breaches",
    "fallbacks",
    "min_obstacle_distance_m",
    "stop_distances_m",
    "max_speed_mps",
    "tracking_rmse_m",
    "avoidance_active_s",
    "emergency_steps",
    "final_progress",
    "turnarounds_s",
    "step_time_p50_ms",
    "step_time_p99_ms",
)


def fly(scenario_name: str, label: str, config: Any, seed: int, duration: float | None) -> Any:
    """One mission with one law; ``duration`` shortens the mission (s, None: the mission's own)."""
    from hardware.sim import scenarios
    from hardware.sim.runner import SimOptions, Simulation

    scenario = scenarios.get(scenario_name)
    if duration is not None:
        scenario = dataclasses.replace(scenario, duration=min(duration, scenario.duration))
    return Simulation(scenario, config, SimOptions(seed=seed)).run()


def overlay(name: str, flights: list[tuple[str, Any]], out: Path) -> Path:
    """Speed along the path and true distance to the closest obstacle, laws overlaid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    av = flights[0][1].config.avoidance
    first = flights[0][1].series
    ax[0].plot(first["t"], first["operator_speed"], "k--", lw=1, label="operator $v_{des}$")
    for i, (label, result) in enumerate(flights):
        s = result.series
        ax[0].plot(s["t"], s["path_speed"], f"C{i}", lw=1.2, label=f"{label}: MAV along path")
        ax[1].plot(s["t"], s["clearance_true"], f"C{i}", lw=1.2, label=label)
    for d, lab, c in (
        (av.activation_distance, "$d_{act}$", "C2"),
        (av.desired_distance, "$d_{des}$", "C1"),
        (av.safety_distance, "$d_{safe}$", "C3"),
    ):
        ax[1].axhline(d, color=c, ls=":", lw=1.2, label=lab)
    ax[1].set_ylim(0, max(av.activation_distance * 1.6, 1.0))
    ax[0].set_ylabel("speed [m/s]")
    ax[1].set_ylabel("closest obstacle (true) [m]")
    ax[1].set_xlabel("time [s]")
    ax[0].set_title(f"{name}: every speed law")
    ax[0].legend(fontsize=8, loc="upper right")
    ax[1].legend(fontsize=8, loc="upper right")
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    path = out / f"{NAME}_{name}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _cell(value: Any) -> Any:
    if isinstance(value, list):
        return "[" + ", ".join(f"{x:.3f}" for x in value) + "]" if value else ""
    return value


def run(args: argparse.Namespace) -> dict[str, Any]:
    from tqdm import tqdm

    from hardware.sim import report, scenarios
    from hardware.sim.scenarios import SCENARIOS

    names = list(args.missions or SCENARIOS)
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise SystemExit(f"unknown mission(s) {unknown} (available: {', '.join(SCENARIOS)})")
    variants = law_variants(laws=args.laws)
    duration = args.duration if args.duration is not None else (6.0 if args.quick else None)
    args.out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    figures: list[Path] = []
    bar = tqdm(
        total=len(names) * len(variants), desc=NAME, unit="mission", disable=args.no_progress, file=sys.stderr
    )
    for name in names:
        flights = []
        for label, cfg in variants:
            bar.set_postfix_str(f"{name} {label}")
            result = fly(name, label, cfg, args.seed, duration)
            reached = scenarios.turnaround_times(result.scenario.trajectory, result.series)
            summary = {**result.summary, "law": label, "turnarounds_s": reached}
            rows.append(summary)
            flights.append((label, result))
            if not args.no_plots:
                sub = args.out / NAME / f"{name}-{label.replace('/', '_')}"
                sub.mkdir(parents=True, exist_ok=True)
                report.write_summary(sub / "summary.json", summary)
                figures += report.plot(result, sub)
            bar.update(1)
        if not args.no_plots:
            figures.append(overlay(name, flights, args.out))
    bar.close()
    return {
        "benchmark": NAME,
        "command": " ".join(["python -m benchmarks.missions", *sys.argv[1:]]),
        "settings": {"seed": args.seed, "duration_s": duration, "laws": [lab for lab, _ in variants]},
        "missions": rows,
        "figures": [str(p) for p in figures],
    }


def main(argv: list[str] | None = None) -> int:
    p = base_parser(NAME, __doc__.splitlines()[0])
    p.add_argument("--missions", nargs="+", default=None, help="missions to fly (default: all three)")
    p.add_argument("--laws", nargs="+", default=None, help="restrict to these speed laws (default: all)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    p.add_argument(
        "--duration", type=float, default=None, help="cut every mission to this long, s (--quick: 6 s)"
    )
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    data = run(args)
    table = markdown_table(
        [{k: _cell(r.get(k, "")) for k in TABLE_COLUMNS} for r in data["missions"]], TABLE_COLUMNS
    )
    text = f"## Missions, every speed law\n\n{table}\n"
    print(text)
    write_markdown(args.out, NAME, text)
    path = write_json(args.out, NAME, data)
    print(f"wrote {path}, {args.out / (NAME + '.md')}" + "".join(f", {f}" for f in data["figures"][-3:]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
