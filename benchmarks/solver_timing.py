"""Whole control step of the MPC law for each QP solver and horizon, and of the analytic law, on 2
cores and on 1.

For each CPU count (each in its own process: affinity and BLAS/OpenMP thread variables are set
before the solvers load), the wall mission is flown in closed loop once with the analytic law (row
``analytic``) and once per solver and horizon N with the MPC law, and every ``Controller.step`` is
timed, in wall-clock and in the thread's CPU time: the whole step (path scan, law, supervisor,
reference, guidance, yaw, diagnostics). For the
MPC rows also the QP call alone (``solve``), the solver's iterations, and the first input's error
against the exact solution: quadprog (Goldfarb-Idnani dual active set, exact at its final active
set) fed the same law inputs, in a second flight of the same mission that is not timed. Every solver solves the same condensed,
strictly convex QP. ``p99_vs_analytic`` is the step p99 over the analytic row's, in the same process.

With ``--replays R`` each flight's controller inputs are also replayed R times into fresh
controllers, and each step's least CPU time over the replays is reported (``replay_cpu_*``): on a
loaded machine the slowest steps of one flight are not the same steps in the next, and the least
over a few replays is what each step itself costs. The inputs are recorded in another, untimed
flight of the same mission (keeping them in the timed one would grow its heap step by step).

Every timed step's situation is kept with its CPU time (read after the step, outside the timed
part): an obstacle ahead in the path scan, the scan reused (the index and direction unchanged),
the law's status, a fallback, the solver's iterations, a garbage collection inside the step (a
``gc.callbacks`` hook), the first two steps. The second table (``tail``) compares the slowest 1 %
of each row's steps (CPU time at or above its p99) with all of them: which situations make the p99.

    python -m benchmarks.solver_timing --out DIR [--quick] [--cpus 2,1] [--horizons 25] [--solvers daqp,osqp] [--replays 5]
"""

from __future__ import annotations

import gc
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks.common import (
    base_parser,
    markdown_table,
    percentiles,
    restrict_cpus,
    write_json,
    write_markdown,
)

NAME = "solver_timing"
HORIZONS = (15, 25, 40)
QUICK_HORIZONS = (25,)
QUICK_SOLVERS = ("daqp", "osqp")
EXACT = "quadprog"


def _fly(scenario: Any, cfg: Any, law: Any, exact: Any = None, replays: int = 0) -> dict[str, Any]:
    """Fly ``scenario`` with ``law``; time every controller step. With ``exact`` (an MPC law with an
    exact solver), each step's law input also goes to it after the step's timing has stopped (the
    same inputs in the same order), and the first inputs are compared (the benchmark times a
    flight without it and compares in another). Only the step's own law
    input is held until then: a heap grown by the benchmark would lengthen the garbage collector's
    passes inside the timed steps."""
    from hardware.sim.runner import SimOptions, Simulation

    sim = Simulation(scenario, cfg, SimOptions())
    controller = sim.controller
    controller.law = law
    law.reset()
    steps: list[float] = []
    cpu: list[float] = []
    errors: list[float] = []
    solves: list[float] = []
    iters: list[int] = []
    pending: list[Any] = []  # this step's (law input, decision), for the exact solution after it
    situations: list[tuple[Any, ...]] = []  # per step: see _tail
    collections = [0]  # garbage collections begun so far
    previous: list[Any] = [None]  # the last step's index and direction

    def collected(phase: str, info: Any) -> None:
        if phase == "start":
            collections[0] += 1

    calls: list[Any] = []  # with replays: each step's inputs, the field's stamp, the command sent
    run_law, run_step = law.step, controller.step

    def law_step(inp: Any) -> Any:  # only with ``exact``: the timed flight runs the law as it is
        d = run_law(inp)
        pending.append((inp, d))
        return d

    def step(*args: Any, **kwargs: Any) -> Any:
        g, solved = collections[0], len(iters)
        c = time.thread_time()
        t = time.perf_counter()
        out = run_step(*args, **kwargs)
        steps.append(time.perf_counter() - t)
        cpu.append(time.thread_time() - c)
        # the solve's record, read after the step's timing (the MPC builds it when asked)
        last = getattr(law, "last", None)
        if last is not None:
            solves.append(last.solve_time)
            iters.append(last.iterations)
        diag = out.diagnostics
        situations.append(
            (
                diag.obstacle_ahead,
                (diag.index, diag.direction) == previous[0],  # the last step's scan reused
                diag.status.value,
                diag.fallback,
                iters[-1] if len(iters) > solved else -1,
                collections[0] - g,
            )
        )
        while pending:  # outside the timed part
            inp, d = pending.pop(0)
            e = exact.step(inp)
            if not d.fallback and not e.fallback:
                errors.append(abs(d.acceleration - e.acceleration))
        previous[0] = (diag.index, diag.direction)
        if replays:
            calls.append((args, kwargs, args[2].stamp, out.command.thrust))
        return out

    if exact is not None:
        law.step = law_step
    controller.step = step  # type: ignore[method-assign]
    gc.callbacks.append(collected)
    try:
        res = sim.run()
    finally:
        gc.callbacks.remove(collected)
    flown = {
        "steps": steps,
        "cpu": cpu,
        "errors": errors,
        "solves": solves,
        "iters": iters,
        "fallbacks": int(res.summary["fallbacks"]),
        "tail": _tail(cpu, situations),
    }
    if replays:
        flown.update(_replay(scenario, cfg, calls, replays, controller.command_latency))
    return flown


def _replayed(scenario: Any, cfg: Any, law: Any, replays: int) -> dict[str, Any]:
    """The replay columns from a second, untimed flight of the same (deterministic) mission that
    keeps every step's inputs: kept in the timed flight, they would grow its heap step by step,
    which the onboard loop does not do (and the steps would take the first-touch page faults)."""
    flown = _fly(scenario, cfg, law, replays=replays)
    return {k: flown[k] for k in ("replay_cpu", "replay_same")}


def _tail(cpu: list[float], situations: list[tuple[Any, ...]]) -> dict[str, Any]:
    """The slowest 1 % of the steps (CPU time at or above the p99) against all of them: the share
    of each situation in both (``tail_*`` and ``all_*``), and the tail's CPU time per situation."""
    import numpy as np

    a = np.asarray(cpu)
    if not len(a):
        return {}
    slow = a >= np.percentile(a, 99)
    found, reused, status, fallback, iters, gcs = (np.asarray(col) for col in zip(*situations, strict=True))
    first = np.arange(len(a)) < 2
    kinds = {
        "obstacle_ahead": found.astype(bool),
        "scan_reused": reused.astype(bool),
        "braking": status == "braking",
        "hold": status == "hold",
        "fallback": fallback.astype(bool),
        "iterations_4_or_more": iters >= 4,
        "gc_in_step": gcs > 0,
        "first_two_steps": first,
    }
    out: dict[str, Any] = {"tail_steps": int(slow.sum()), "steps": len(a)}
    for name, mask in kinds.items():
        out[f"tail_{name}"] = float(mask[slow].mean())
        out[f"all_{name}"] = float(mask.mean())
    out["gc_collections_in_steps"] = int(gcs.sum())
    return out


def _replay(scenario: Any, cfg: Any, calls: list[Any], replays: int, latency: float) -> dict[str, Any]:
    """The flight's controller inputs fed ``replays`` times to fresh controllers, one step after the
    other without the simulator in between; per step the least CPU time over the replays. Under
    load the slowest steps of a flight are not the same steps from one run to the next (the
    scheduler's preemptions and the cache refills after them land anywhere): the least over a few
    replays is what each step itself costs. ``same``: every replay sent the flight's commands."""
    import numpy as np

    from mpc_teleop.controller import Controller

    best = np.full(len(calls), np.inf)
    same = True
    for _ in range(replays):
        controller = Controller(scenario.trajectory, cfg, initial_state=calls[0][0][0])
        controller.set_command_latency(latency)
        for k, (args, kwargs, stamp, thrust) in enumerate(calls):
            args[2].stamp = stamp
            c = time.thread_time()
            out = controller.step(*args, **kwargs)
            best[k] = min(best[k], time.thread_time() - c)
            same = same and out.command.thrust == thrust
    return {"replay_cpu": best.tolist(), "replay_same": same}


def _worker(
    cpus: int,
    quick: bool,
    horizons: list[int] | None = None,
    only: list[str] | None = None,
    replays: int = 0,
) -> dict[str, Any]:
    restricted = restrict_cpus(cpus)
    import numpy as np

    from hardware.sim import scenarios
    from mpc_teleop.laws.analytic import AnalyticLaw
    from mpc_teleop.laws.mpc import MpcLaw
    from mpc_teleop.laws.solvers import installed_solvers
    from mpc_teleop.params import ControllerConfig, MpcParams

    base = scenarios.get("wall")
    duration = 16.0 if quick else base.duration
    scenario = type(base)(**{**base.__dict__, "duration": duration})
    installed = installed_solvers()
    solvers = [s for s in QUICK_SOLVERS if s in installed] if quick else installed
    if only:
        solvers = [s for s in only if s in installed]
    exact_name = EXACT if EXACT in installed else "daqp"
    cfg0 = ControllerConfig(law="analytic")
    flown = _fly(scenario, cfg0, AnalyticLaw(cfg0, scenario.trajectory))
    if replays:
        flown.update(_replayed(scenario, cfg0, AnalyticLaw(cfg0, scenario.trajectory), replays))
    analytic = percentiles(flown["steps"], 1e3)
    analytic_cpu = percentiles(flown["cpu"], 1e3)
    rows = [
        {
            "cpus": cpus,
            "solver": "analytic",
            "horizon": 0,
            "step_p50_ms": analytic["p50"],
            "step_p99_ms": analytic["p99"],
            "step_max_ms": analytic["max"],
            "p99_vs_analytic": 1.0,
            "cpu_p50_ms": analytic_cpu["p50"],
            "cpu_p99_ms": analytic_cpu["p99"],
            "cpu_p99_vs_analytic": 1.0,
            "fallbacks": 0,
            "p99_over_period": analytic["p99"] / (cfg0.timestep * 1e3),
            "steps": analytic["n"],
            "tail": flown["tail"],
            **_replay_columns(flown),
        }
    ]
    for horizon in horizons or (QUICK_HORIZONS if quick else HORIZONS):
        interval = 2.4 / (horizon - 1)  # the same 2.41 s horizon, finer or coarser
        for solver in solvers:
            mpc = MpcParams(solver=solver, horizon=horizon, interval=interval, time_budget=1.0)
            cfg = ControllerConfig(law="mpc", mpc=mpc)
            t0 = time.perf_counter()
            law = MpcLaw(cfg, scenario.trajectory)
            build = time.perf_counter() - t0
            # the exact solution of the same problems: the same law inputs, in the same order
            flown = _fly(scenario, cfg, law)
            if replays:
                flown.update(_replayed(scenario, cfg, MpcLaw(cfg, scenario.trajectory), replays))
            # the exact solution of the same problems in a second, untimed flight (the same law
            # inputs in the same order: the flight is deterministic), so that its solves' cache
            # traffic between the steps does not land in the timed ones
            exact = MpcLaw(cfg.replace(mpc=mpc.replace(solver=exact_name)), scenario.trajectory)
            checked = _fly(scenario, cfg, MpcLaw(cfg, scenario.trajectory), exact)
            errors = checked["errors"]
            step = percentiles(flown["steps"], 1e3)
            step_cpu = percentiles(flown["cpu"], 1e3)
            solve = percentiles(flown["solves"], 1e3)
            rows.append(
                {
                    "cpus": cpus,
                    "solver": solver,
                    "horizon": horizon,
                    "interval_s": interval,
                    "build_ms": build * 1e3,
                    "step_p50_ms": step["p50"],
                    "step_p99_ms": step["p99"],
                    "step_max_ms": step["max"],
                    "p99_vs_analytic": step["p99"] / analytic["p99"],
                    "cpu_p50_ms": step_cpu["p50"],
                    "cpu_p99_ms": step_cpu["p99"],
                    "cpu_p99_vs_analytic": step_cpu["p99"] / analytic_cpu["p99"],
                    "solve_p50_ms": solve["p50"],
                    "solve_p99_ms": solve["p99"],
                    "iter_p50": float(np.percentile(flown["iters"], 50)),
                    "iter_p99": float(np.percentile(flown["iters"], 99)),
                    "first_input_err_p99": float(np.percentile(errors, 99)) if errors else float("nan"),
                    "first_input_err_max": float(np.max(errors)) if errors else float("nan"),
                    "fallbacks": flown["fallbacks"],
                    "p99_over_period": step["p99"] / (cfg.timestep * 1e3),
                    "steps": step["n"],
                    "tail": flown["tail"],
                    **_replay_columns(flown),
                }
            )
    load = os.getloadavg()
    return {"restriction": restricted, "rows": rows, "exact": exact_name, "load_average": load}


def _replay_columns(flown: dict[str, Any]) -> dict[str, Any]:
    """The replays' per-step least CPU time, p50 and p99, ms (nothing without replays)."""
    if "replay_cpu" not in flown:
        return {}
    least = percentiles(flown["replay_cpu"], 1e3)
    return {
        "replay_cpu_p50_ms": least["p50"],
        "replay_cpu_p99_ms": least["p99"],
        "replay_same": flown["replay_same"],
    }


def main(argv: list[str] | None = None) -> int:
    p = base_parser(NAME, __doc__ or "")
    p.add_argument("--cpus", default="2,1", help="CPU counts to run on, each in its own process")
    p.add_argument("--horizons", default="", help="horizons N to run, comma-separated (default 15,25,40)")
    p.add_argument(
        "--solvers", default="", help="solvers to run, comma-separated (default: every installed one)"
    )
    p.add_argument(
        "--replays",
        type=int,
        default=0,
        help="replay each flight's controller inputs this many times; report each step's least CPU time",
    )
    p.add_argument("--worker", type=int, default=None, help=argparse_hidden())
    args = p.parse_args(argv)
    horizons = [int(x) for x in args.horizons.split(",") if x]
    only = [x for x in args.solvers.split(",") if x]
    if args.worker is not None:
        print(json.dumps(_worker(args.worker, args.quick, horizons, only, args.replays)))
        return 0
    runs = []
    for n in (int(x) for x in args.cpus.split(",")):
        cmd = [sys.executable, "-m", f"benchmarks.{NAME}", "--worker", str(n)] + (
            ["--quick"] if args.quick else []
        )
        cmd += ["--horizons", args.horizons, "--solvers", args.solvers, "--replays", str(args.replays)]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        runs.append(json.loads(out.strip().splitlines()[-1]))
    rows = [r for run in runs for r in run["rows"]]
    cols = [
        "cpus",
        "solver",
        "horizon",
        "build_ms",
        "step_p50_ms",
        "step_p99_ms",
        "step_max_ms",
        "p99_vs_analytic",
        "cpu_p50_ms",
        "cpu_p99_ms",
        "cpu_p99_vs_analytic",
        "solve_p50_ms",
        "solve_p99_ms",
        "iter_p50",
        "iter_p99",
        "first_input_err_p99",
        "first_input_err_max",
        "fallbacks",
        "p99_over_period",
    ]
    if args.replays:
        cols += ["replay_cpu_p50_ms", "replay_cpu_p99_ms", "replay_same"]
    lines = [
        f"# Whole control step per law and QP solver, wall mission ({'quick' if args.quick else 'full'})",
        "",
        "Each CPU count ran in its own process: "
        + "; ".join(
            f"{len(r['restriction']['cpus'])} core(s) {r['restriction']['cpus']}, "
            f"{', '.join(f'{k}={v}' for k, v in r['restriction']['threads_env'].items())}"
            for r in runs
        ),
        "Load average (1, 5, 15 min) at the end of each process: "
        + "; ".join(
            f"{len(r['restriction']['cpus'])} core(s): {', '.join(f'{x:.1f}' for x in r['load_average'])}"
            for r in runs
        )
        + ". The machine is shared: timings are noisy.",
        f"first_input_err: |u_0 - u_0({runs[0]['exact']})|, the exact solution of the same QP, m/s^2. "
        "step: the whole Controller.step, wall clock; cpu: the same step in the thread's CPU time "
        "(what the step itself costs, without the time the scheduler gave other processes); solve: the QP call alone."
        + (
            f" replay_cpu: per step, the least CPU time over {args.replays} replays of the flight's controller inputs "
            "into fresh controllers (replay_same: they sent the flight's commands)."
            if args.replays
            else ""
        ),
        "",
        markdown_table(rows, cols),
        "",
        "The slowest 1 % of each row's steps (CPU time at or above its p99) against all its steps: the "
        "share of the steps with an obstacle ahead in the path scan, the last scan reused (the index "
        "and direction unchanged), braking, holding, a fallback, 4 or more solver iterations, a garbage "
        "collection inside the step, and the first two steps (tail / all).",
        "",
        markdown_table(_tail_rows(rows), None),
    ]
    text = "\n".join(lines)
    print(text)
    write_json(args.out, NAME, {"runs": runs, "rows": rows, "quick": args.quick})
    write_markdown(args.out, NAME, text)
    try:
        _plot(rows, Path(args.out))
    except ImportError:
        pass
    return 0


def _tail_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One table row per benchmark row: each situation's share of the tail and of all the steps."""
    out = []
    for r in rows:
        t = r.get("tail") or {}
        row: dict[str, Any] = {"cpus": r["cpus"], "solver": r["solver"], "horizon": r["horizon"]}
        row["tail_steps"] = t.get("tail_steps", 0)
        for kind in (k.removeprefix("all_") for k in t if k.startswith("all_")):
            row[kind] = f"{t['tail_' + kind]:.2f} / {t['all_' + kind]:.2f}"
        row["gc_in_steps"] = t.get("gc_collections_in_steps", 0)
        out.append(row)
    return out


def argparse_hidden() -> str:
    import argparse

    return argparse.SUPPRESS


def _plot(rows: list[dict[str, Any]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    labels = [
        f"{r['solver']}\nN={r['horizon']}\n{r['cpus']}c" if r["horizon"] else f"{r['solver']}\n{r['cpus']}c"
        for r in rows
    ]
    x = range(len(rows))
    ax.bar([i - 0.2 for i in x], [r["step_p50_ms"] for r in rows], 0.4, label="p50")
    ax.bar([i + 0.2 for i in x], [r["step_p99_ms"] for r in rows], 0.4, label="p99")
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="1 ms")
    ax.set_xticks(list(x), labels, fontsize=6)
    ax.set_ylabel("control step, ms")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / f"{NAME}.png", dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
