"""What every benchmark script shares: CPU restriction, percentiles, Markdown tables, JSON output.

Benchmarks measure and compare; they are not tests. Each prints a Markdown table, writes
``OUT/NAME.json`` and its plots, and quotes medians and p99 side by side in one run, because a shared
2-core machine is noisy.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def restrict_cpus(n: int) -> dict[str, Any]:
    """Pin this process to ``n`` CPUs and cap BLAS/OpenMP threads at ``n``.

    Call before importing numerical libraries where possible (thread pools read the environment when
    they start); threadpoolctl, when installed, also limits pools that are already running. Returns
    what was set, for the benchmark's output.
    """
    cpus = sorted(os.sched_getaffinity(0))
    chosen = cpus[:n]
    os.sched_setaffinity(0, chosen)
    for var in THREAD_VARS:
        os.environ[var] = str(n)
    limited = False
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(n)
        limited = True
    except ImportError:
        pass
    return {"cpus": chosen, "threads_env": {v: str(n) for v in THREAD_VARS}, "threadpoolctl": limited}


def percentiles(samples: Sequence[float] | np.ndarray, scale: float = 1.0) -> dict[str, float]:
    """p50, p99, max and mean of ``samples`` multiplied by ``scale`` (e.g. 1e3 for s -> ms)."""
    a = np.asarray(samples, dtype=float) * scale
    if a.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "mean": float("nan"), "n": 0}
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(np.max(a)),
        "mean": float(np.mean(a)),
        "n": int(a.size),
    }


def markdown_table(
    rows: Iterable[dict[str, Any]], columns: Sequence[str] | None = None, digits: int = 3
) -> str:
    """A Markdown table of dict rows (floats rounded to ``digits`` significant places)."""
    rows = list(rows)
    if not rows:
        return "(no rows)"
    cols = list(columns) if columns is not None else list(rows[0])

    def fmt(x: Any) -> str:
        if isinstance(x, float | np.floating):
            if not np.isfinite(x):
                return str(x)
            return f"{x:.{digits}g}" if abs(x) < 10 ** (digits + 2) else f"{x:.0f}"
        return str(x)

    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(fmt(r.get(c, "")) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def machine() -> dict[str, Any]:
    """Where and when a benchmark ran."""
    return {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpus_available": len(os.sched_getaffinity(0)),
        "cpu_count": os.cpu_count(),
    }


def write_json(out: Path, name: str, data: dict[str, Any]) -> Path:
    """Write ``out/name.json`` (numpy values converted) and return its path."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.json"

    def default(x: Any) -> Any:
        if isinstance(x, np.generic):
            return x.item()
        if isinstance(x, np.ndarray):
            return x.tolist()
        raise TypeError(f"cannot serialise {type(x)}")

    path.write_text(json.dumps({"machine": machine(), **data}, indent=2, default=default) + "\n")
    return path


def write_markdown(out: Path, name: str, text: str) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.md"
    path.write_text(text + "\n")
    return path


def base_parser(name: str, description: str) -> argparse.ArgumentParser:
    """An argument parser with the options every benchmark takes."""
    p = argparse.ArgumentParser(prog=f"python -m benchmarks.{name}", description=description)
    p.add_argument("--out", type=Path, default=Path("runs/benchmarks"), help="output directory")
    p.add_argument("--quick", action="store_true", help="a short run (for tests and smoke checks)")
    return p


# --- speed-law variants shared by the braking, mission and campaign benchmarks ---------------------


def mpc_solvers() -> list[str]:
    """Names of the QP solvers the MPC law can use here (empty when the MPC law is not available).

    Read from :mod:`mpc_teleop.laws.mpc` (its list of installed solvers); when that module offers no
    list, only its default solver is returned.
    """
    from mpc_teleop.laws import available_laws

    if "mpc" not in available_laws():
        return []
    from mpc_teleop.laws import mpc

    try:
        from mpc_teleop.laws.solvers import installed_solvers

        return [str(s) for s in installed_solvers()]
    except ImportError:
        pass
    for attr in ("installed_solvers", "available_solvers", "solvers"):
        fn = getattr(mpc, attr, None)
        if callable(fn):
            return [str(s) for s in fn()]
        if isinstance(fn, list | tuple | dict):
            return [str(s) for s in fn]
    return [str(getattr(mpc, "DEFAULT_SOLVER", "osqp"))]


def law_variants(
    base: Any = None,
    *,
    every_solver: bool = False,
    literal_eq16: bool = False,
    laws: Sequence[str] | None = None,
) -> list[tuple[str, Any]]:
    """(label, ControllerConfig) for every speed law that can be built here.

    Args:
        base: the configuration the variants start from (default ``ControllerConfig()``).
        every_solver: one MPC variant per installed QP solver ("mpc/osqp", "mpc/daqp", ...) instead of
            one MPC variant with its default solver.
        literal_eq16: add the analytic law with eq. (16) as printed ("analytic/literal").
        laws: restrict to these law names (default: every available law).
    """
    from mpc_teleop.laws import available_laws
    from mpc_teleop.params import ControllerConfig

    cfg = base if base is not None else ControllerConfig()
    names = sorted(available_laws())
    if laws is not None:
        unknown = [n for n in laws if n not in available_laws()]
        if unknown:
            raise SystemExit(f"unknown speed law(s) {unknown} (available: {', '.join(names)})")
        names = [n for n in names if n in laws]
    out: list[tuple[str, Any]] = []
    for name in names:
        if name == "mpc" and every_solver:
            for solver in mpc_solvers():
                out.append((f"mpc/{solver}", cfg.replace(law="mpc", mpc=cfg.mpc.replace(solver=solver))))
            continue
        out.append((name, cfg.replace(law=name)))
        if name == "analytic" and literal_eq16:
            av = dataclasses.replace(cfg.avoidance, literal_eq16=True)
            out.append(("analytic/literal", cfg.replace(law="analytic", avoidance=av)))
    return out
