"""Per-step time of the MPC speed law for each QP solver and horizon, on 2 cores and on 1.

For each CPU count (each in its own process: affinity and BLAS/OpenMP thread variables are set
before the solvers load), each solver and each horizon N, the wall mission is flown in closed loop
with the MPC law and every law step is timed (the whole step: boundary refinement from the scan,
vector updates, solve, supervisor). Reported: build time, per-step p50/p99/max, solver iterations,
the first input's error against daqp (exact active set) fed the same inputs, fallbacks, and p99 as
a share of the 10 ms control period.

    python -m benchmarks.solver_timing --out DIR [--quick]
"""

from __future__ import annotations

import json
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


def _worker(cpus: int, quick: bool) -> dict[str, Any]:
    restricted = restrict_cpus(cpus)
    import numpy as np

    from hardware.sim import scenarios
    from hardware.sim.runner import SimOptions, Simulation
    from mpc_teleop.laws.mpc import MpcLaw
    from mpc_teleop.laws.solvers import installed_solvers
    from mpc_teleop.params import ControllerConfig

    base = scenarios.get("wall")
    duration = 16.0 if quick else base.duration
    scenario = type(base)(**{**base.__dict__, "duration": duration})
    solvers = ["osqp", "daqp"] if quick else installed_solvers()
    rows = []
    for horizon in QUICK_HORIZONS if quick else HORIZONS:
        interval = 2.4 / (horizon - 1)  # the same 2.41 s horizon, finer or coarser
        for solver in solvers:
            mpc = {"solver": solver, "horizon": horizon, "interval": interval, "time_budget": 1.0}
            cfg = ControllerConfig(law="mpc", mpc=mpc)
            t0 = time.perf_counter()
            law = MpcLaw(cfg, scenario.trajectory)
            build = time.perf_counter() - t0
            exact = MpcLaw(cfg.replace(mpc={**mpc, "solver": "daqp"}), scenario.trajectory)
            sim = Simulation(scenario, cfg, SimOptions())
            sim.controller.law = law
            steps: list[float] = []
            iters: list[int] = []
            errors: list[float] = []

            def timed(inp, law=law, run=law.step, exact=exact, steps=steps, iters=iters, errors=errors):
                t = time.perf_counter()
                d = run(inp)
                steps.append(time.perf_counter() - t)
                iters.append(law.last.iterations if law.last is not None else 0)
                e = exact.step(inp)
                if not d.fallback and not e.fallback:
                    errors.append(abs(d.acceleration - e.acceleration))
                return d

            law_step = timed
            sim.controller.law.step = law_step  # type: ignore[method-assign]
            res = sim.run()
            step = percentiles(steps, 1e3)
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
                    "iter_p50": float(np.percentile(iters, 50)),
                    "iter_p99": float(np.percentile(iters, 99)),
                    "first_input_err_p99": float(np.percentile(errors, 99)) if errors else float("nan"),
                    "first_input_err_max": float(np.max(errors)) if errors else float("nan"),
                    "fallbacks": int(res.summary["fallbacks"]),
                    "p99_over_period": step["p99"] / (cfg.timestep * 1e3),
                    "steps": step["n"],
                }
            )
    return {"restriction": restricted, "rows": rows}


def main(argv: list[str] | None = None) -> int:
    p = base_parser(NAME, __doc__ or "")
    p.add_argument("--cpus", default="2,1", help="CPU counts to run on, each in its own process")
    p.add_argument("--worker", type=int, default=None, help=argparse_hidden())
    args = p.parse_args(argv)
    if args.worker is not None:
        print(json.dumps(_worker(args.worker, args.quick)))
        return 0
    runs = []
    for n in (int(x) for x in args.cpus.split(",")):
        cmd = [sys.executable, "-m", f"benchmarks.{NAME}", "--worker", str(n)] + (
            ["--quick"] if args.quick else []
        )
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
        "iter_p50",
        "iter_p99",
        "first_input_err_p99",
        "first_input_err_max",
        "fallbacks",
        "p99_over_period",
    ]
    lines = [
        f"# MPC per-step time, wall mission ({'quick' if args.quick else 'full'})",
        "",
        "Each CPU count ran in its own process: "
        + "; ".join(
            f"{len(r['restriction']['cpus'])} core(s) {r['restriction']['cpus']}, "
            f"{', '.join(f'{k}={v}' for k, v in r['restriction']['threads_env'].items())}"
            for r in runs
        ),
        "The machine is shared: timings are noisy. first_input_err: |u_0 - u_0(daqp)|, m/s^2.",
        "",
        markdown_table(rows, cols),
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


def argparse_hidden() -> str:
    import argparse

    return argparse.SUPPRESS


def _plot(rows: list[dict[str, Any]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    labels = [f"{r['solver']}\nN={r['horizon']}\n{r['cpus']}c" for r in rows]
    x = range(len(rows))
    ax.bar([i - 0.2 for i in x], [r["step_p50_ms"] for r in rows], 0.4, label="p50")
    ax.bar([i + 0.2 for i in x], [r["step_p99_ms"] for r in rows], 0.4, label="p99")
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="1 ms")
    ax.set_xticks(list(x), labels, fontsize=6)
    ax.set_ylabel("MPC step, ms")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / f"{NAME}.png", dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
