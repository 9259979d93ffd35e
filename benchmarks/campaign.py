"""Monte Carlo safety campaign: thousands of short random missions per speed law, on Dask distributed.

Every case (:mod:`benchmarks.campaign_worlds`: a random trajectory, obstacles on, beside and above
it, inside d_act or d_safe at the start, a random operator and random disturbances) is a pure
function of its seed, and is flown by every speed law. ``--missions N`` is the number of flights:
``ceil(N / number of laws)`` cases, seeds ``--seed`` onwards.

One case in ``k = round(1 / --full-stack-share)`` (default 20; seeds k - 1, 2k - 1, ...) flies on
the full stack instead: the map built online from the rendered stereo pairs and the on-board
estimator, the case's obstacles in a hall (``campaign_worlds.fly(..., full_stack=True)``), with an
obstacle pair looking along each leg of the path (``campaign_worlds.campaign_rig``); the table has
a ``full stack`` row, with how far the flights got (``progress_p50``) and the share of their time
the speed was limited because the path ahead was not seen (``path_not_seen_share``). A start inside
d_safe that the map never shows is counted as ``unobserved_starts``, apart from the verdict's
passes and breaches (``campaign_worlds.assess``).

Runs on a Dask LocalCluster by default (``--workers`` processes of one thread each), on an existing
cluster with ``--scheduler tcp://HOST:PORT``, or in this process with ``--scheduler sync``. Each
finished flight is appended as one JSON line to ``OUT/campaign/flights.jsonl``; a run started again
with the same ``--out`` skips every (seed, law) already there, so an interrupted campaign resumes.

Reports per law and condition (nominal / disturbed): breaches of d_safe, collisions, flights with
fallbacks, the stand-off error at rest (vs d_des) and the seed of every failing case. Writes
``OUT/campaign.json``, ``OUT/campaign.md`` and histograms.

Replay one case with the plots of ``mpc-teleop sim``:
``python -m benchmarks.campaign --replay SEED --law analytic --out runs/replay`` (add
``--full-stack`` for the full stack).
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from .common import base_parser, law_variants, markdown_table, percentiles, write_json, write_markdown

NAME = "campaign"


def full_stack_case(seed: int, share: float) -> bool:
    """Whether the case of ``seed`` flies on the full stack: one case in ``k = round(1 / share)``,
    the seeds ``k - 1, 2 k - 1, ...``."""
    k = max(1, round(1.0 / share)) if share > 0 else 0
    return k > 0 and seed % k == k - 1


def fly_case(seed: int, variants: list[tuple[str, Any]], full_stack: bool = False) -> list[dict[str, Any]]:
    """Fly the case of ``seed`` with every (label, config); never raises (an error is a record).
    ``full_stack``: on the perceived map and the on-board estimator (``campaign_worlds.fly``)."""
    from .campaign_worlds import fly, make_case, prepare

    # every fallback is counted in the records; a warning per fallback would flood the workers' logs
    logging.getLogger("mpc_teleop").setLevel(logging.ERROR)
    spec = make_case(seed)
    prepared = prepare(spec)
    out = []
    for label, cfg in variants:
        try:
            record, _ = fly(spec, cfg, label, prepared, full_stack=full_stack)
        except Exception as exc:  # a crash is a finding, reported with its seed
            record = {"seed": seed, "law": label, **spec.describe(), "failed": True, "error": repr(exc)}
        out.append(record)
    return out


def load_done(path: Path) -> dict[tuple[int, str], dict[str, Any]]:
    """The flights already stored in ``path`` (a JSON-lines file), keyed by (seed, law)."""
    done: dict[tuple[int, str], dict[str, Any]] = {}
    if not path.exists():
        return done
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:  # a line cut short by an interruption
            continue
        done[(int(rec["seed"]), str(rec["law"]))] = rec
    return done


def _client(scheduler: str, workers: int) -> Any:
    from dask.distributed import Client, LocalCluster

    if scheduler != "local":
        return Client(scheduler)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"  # one thread per worker process: the workers are the parallelism
    cluster = LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        silence_logs=40,
    )
    return Client(cluster)


def run_flights(
    seeds: list[int],
    variants: list[tuple[str, Any]],
    store: Path,
    scheduler: str,
    workers: int,
    progress: bool,
    full_stack_share: float = 0.0,
) -> None:
    """Fly every case of ``seeds`` not yet in ``store`` and append the records as they finish."""
    from tqdm import tqdm

    store.parent.mkdir(parents=True, exist_ok=True)
    done = load_done(store)
    labels = [lab for lab, _ in variants]
    todo: list[tuple[int, list[tuple[str, Any]]]] = []
    for s in seeds:
        missing = [(lab, cfg) for lab, cfg in variants if (s, lab) not in done]
        if missing:
            todo.append((s, missing))
    bar = tqdm(
        total=len(seeds) * len(labels),
        initial=len(seeds) * len(labels) - sum(len(m) for _, m in todo),
        desc=NAME,
        unit="flight",
        disable=not progress,
        file=sys.stderr,
        smoothing=0.05,
    )
    if store.exists() and store.stat().st_size and not store.read_bytes().endswith(b"\n"):
        with store.open("a") as f:
            f.write("\n")  # an interrupted write left half a line: start the next record on its own line
    with store.open("a") as f:

        def keep(records: Iterable[dict[str, Any]]) -> None:
            for rec in records:
                f.write(json.dumps(rec, default=_plain) + "\n")
                bar.update(1)
            f.flush()

        if scheduler == "sync":
            for s, missing in todo:
                keep(fly_case(s, missing, full_stack_case(s, full_stack_share)))
        elif todo:
            from dask.distributed import as_completed

            client = _client(scheduler, workers)
            try:
                futures = [
                    client.submit(fly_case, s, missing, full_stack_case(s, full_stack_share), pure=False)
                    for s, missing in todo
                ]
                for fut in as_completed(futures):
                    keep(fut.result())
                    fut.release()
            finally:
                client.close()
                if scheduler == "local" and client.cluster is not None:
                    client.cluster.close()
    bar.close()


def _plain(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"cannot serialise {type(x)}")


def aggregate(
    records: list[dict[str, Any]], labels: list[str]
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Table rows per law and condition, and the failing seeds per law."""
    rows = []
    failing: dict[str, Any] = {}
    for law in labels:
        mine = [r for r in records if r["law"] == law]
        failing[law] = {
            "breach": sorted(r["seed"] for r in mine if r.get("breach")),
            "collision": sorted(r["seed"] for r in mine if r.get("collisions", 0) > 0),
            "fallback": sorted(r["seed"] for r in mine if r.get("fallbacks", 0) > 0),
            "error": sorted(r["seed"] for r in mine if "error" in r),
            "nominal_failures": sorted(r["seed"] for r in mine if r.get("failed") and r.get("nominal")),
            "unobserved_start": sorted(r["seed"] for r in mine if r.get("unobserved_start")),
        }
        for cond in ("nominal", "disturbed", "full stack", "all"):
            if cond == "full stack":
                sel = [r for r in mine if r.get("stack") == "full"]
            else:
                sel = [r for r in mine if cond == "all" or bool(r.get("nominal")) == (cond == "nominal")]
            if not sel:
                continue
            err = np.array([e for r in sel for e in r.get("standoff_errors_m", [])], dtype=float)
            ep = percentiles(np.abs(err)) if err.size else None
            mind = np.array([r.get("min_obstacle_distance_m", np.nan) for r in sel], dtype=float)
            starts_outside = [r for r in sel if r.get("start_clearance_m", 0.0) >= 0.6]
            rows.append(
                {
                    "law": law,
                    "conditions": cond,
                    "flights": len(sel),
                    "breaches": sum(bool(r.get("breach")) for r in sel),
                    "collisions": sum(r.get("collisions", 0) > 0 for r in sel),
                    "fallback_flights": sum(r.get("fallbacks", 0) > 0 for r in sel),
                    "fallback_steps": int(sum(r.get("fallbacks", 0) for r in sel)),
                    "errors": sum("error" in r for r in sel),
                    "emergency_flights": sum(r.get("emergency_steps", 0) > 0 for r in sel),
                    "rests": int(err.size),
                    "standoff_err_p50_m": float(np.median(err)) if err.size else math.nan,
                    "standoff_abs_p99_m": ep["p99"] if ep else math.nan,
                    "standoff_err_min_m": float(np.min(err)) if err.size else math.nan,
                    "standoff_err_max_m": float(np.max(err)) if err.size else math.nan,
                    "min_dist_p1_m": float(np.nanpercentile(mind, 1))
                    if np.any(np.isfinite(mind))
                    else math.nan,
                    "deepest_inside_start_m": max(
                        (
                            float(r.get("deeper_than_start_m", 0.0))
                            for r in sel
                            if r.get("start_clearance_m", 0.0) < 0.6 and not r.get("unobserved_start")
                        ),
                        default=math.nan,
                    ),
                    "unobserved_starts": sum(bool(r.get("unobserved_start")) for r in sel),
                    "deepest_unobserved_start_m": max(
                        (float(r.get("deeper_than_start_m", 0.0)) for r in sel if r.get("unobserved_start")),
                        default=math.nan,
                    ),
                    "map_false_inside_flights": sum(r.get("map_false_inside_s", 0.0) > 0 for r in sel),
                    "progress_p50": float(np.median([r.get("final_progress", 0.0) for r in sel])),
                    "path_not_seen_share": sum(r.get("path_not_seen_s", 0.0) for r in sel)
                    / max(sum(r.get("duration_s", 0.0) for r in sel), 1e-9),
                    "min_dist_started_outside_m": float(
                        np.nanmin([r["min_obstacle_distance_m"] for r in starts_outside])
                    )
                    if starts_outside
                    else math.nan,
                }
            )
    return rows, failing


def plot(records: list[dict[str, Any]], labels: list[str], out: Path, d_safe: float) -> list[Path]:
    """Histograms of the stand-off error at rest and of the smallest distance, per law; with
    full-stack flights, of the share of the path they flew."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    full = [r for r in records if r.get("stack") == "full"]
    fig, ax = plt.subplots(1, 3 if full else 2, figsize=(18 if full else 12, 4.5))
    for i, law in enumerate(labels):
        mine = [r for r in records if r["law"] == law]
        err = [e for r in mine for e in r.get("standoff_errors_m", [])]
        mind = [r["min_obstacle_distance_m"] for r in mine if "min_obstacle_distance_m" in r]
        if err:
            ax[0].hist(err, bins=50, alpha=0.5, color=f"C{i}", label=f"{law} ({len(err)} rests)")
        if mind:
            ax[1].hist(np.clip(mind, 0, 6), bins=60, alpha=0.5, color=f"C{i}", label=law)
        progress = [r.get("final_progress", 0.0) for r in full if r["law"] == law]
        if progress:
            ax[2].hist(progress, bins=20, range=(0, 1), alpha=0.5, color=f"C{i}", label=law)
    if full:
        ax[2].set_xlabel("share of the path flown at the end")
        ax[2].set_ylabel("flights")
        ax[2].set_title("full-stack flights: how far they got")
    ax[0].set_xlabel("distance at rest - $d_{des}$ [m]")
    ax[0].set_ylabel("rests")
    ax[0].set_title("stand-off error at rest")
    ax[1].axvline(d_safe, color="C3", ls=":", label="$d_{safe}$")
    ax[1].set_xlabel("smallest true distance to an obstacle in a flight [m] (clipped at 6)")
    ax[1].set_ylabel("flights")
    ax[1].set_title("closest approach per flight")
    for a in ax:
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.tight_layout()
    path = out / f"{NAME}_histograms.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return [path]


def replay(seed: int, law: str, out: Path, full_stack: bool = False) -> int:
    """Fly one case again and write what ``mpc-teleop sim`` writes (summary, series, plots);
    ``full_stack``: on the full stack (as the campaign flies its full-stack cases)."""
    from hardware.sim import report

    from .campaign_worlds import fly, make_case

    # the laws as the campaign's table names them ("mpc": its default solver), and every variant
    variants = dict(law_variants(literal_eq16=True)) | dict(law_variants(every_solver=True))
    if law not in variants:
        raise SystemExit(f"unknown speed law '{law}' (available: {', '.join(variants)})")
    spec = make_case(seed)
    record, result = fly(spec, variants[law], law, full_stack=full_stack)
    out.mkdir(parents=True, exist_ok=True)
    report.write_summary(out / "summary.json", {**result.summary, "campaign": record})
    report.write_series(out / "series.csv", result.series)
    figures = report.plot(result, out)
    print(report.format_summary(result.summary))
    print(json.dumps(record, indent=2, default=_plain))
    print(f"\nwrote {out / 'summary.json'}, {out / 'series.csv'}" + "".join(f", {p}" for p in figures))
    return 0


TABLE_COLUMNS = (
    "law",
    "conditions",
    "flights",
    "breaches",
    "collisions",
    "fallback_flights",
    "errors",
    "emergency_flights",
    "rests",
    "standoff_err_p50_m",
    "standoff_abs_p99_m",
    "standoff_err_min_m",
    "standoff_err_max_m",
    "min_dist_started_outside_m",
    "deepest_inside_start_m",
    "unobserved_starts",
    "deepest_unobserved_start_m",
    "map_false_inside_flights",
    "progress_p50",
    "path_not_seen_share",
)


def main(argv: list[str] | None = None) -> int:
    p = base_parser(NAME, __doc__.splitlines()[0])
    p.add_argument(
        "--missions", type=int, default=2000, help="number of flights, over every law (default 2000)"
    )
    p.add_argument("--seed", type=int, default=0, help="first case seed (default 0)")
    p.add_argument("--laws", nargs="+", default=None, help="restrict to these speed laws (default: all)")
    p.add_argument(
        "--scheduler",
        default="local",
        help="'local' (a LocalCluster, default), 'sync' (this process) or a scheduler address tcp://HOST:PORT",
    )
    p.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (default 2)")
    p.add_argument("--replay", type=int, default=None, metavar="SEED", help="fly one case again and plot it")
    p.add_argument("--law", default="analytic", help="with --replay: the speed law (default analytic)")
    p.add_argument(
        "--full-stack",
        action="store_true",
        help="with --replay: fly the case on the full stack (perceived map, on-board estimator, the case's rig)",
    )
    p.add_argument(
        "--mpc-time-budget",
        type=float,
        default=None,
        help="override the MPC's step deadline, s (e.g. 1.0: no deadline fallbacks, results independent of "
        "the machine's load; default: the law's own)",
    )
    p.add_argument(
        "--full-stack-share",
        type=float,
        default=0.05,
        help="share of the cases flown on the perceived map and the on-board estimator, one case in "
        "round(1 / share) (default 0.05; 0: none)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if args.replay is not None:
        return replay(args.replay, args.law, args.out, args.full_stack)

    variants = law_variants(laws=args.laws)
    if args.mpc_time_budget is not None:
        variants = [
            (
                lab,
                cfg.replace(mpc=cfg.mpc.replace(time_budget=args.mpc_time_budget))
                if cfg.law == "mpc"
                else cfg,
            )
            for lab, cfg in variants
        ]
    labels = [lab for lab, _ in variants]
    missions = 8 if args.quick else args.missions
    cases = max(math.ceil(missions / len(labels)), 1)
    seeds = list(range(args.seed, args.seed + cases))
    store = args.out / NAME / "flights.jsonl"
    t0 = time.perf_counter()
    run_flights(
        seeds, variants, store, args.scheduler, args.workers, not args.no_progress, args.full_stack_share
    )
    wall = time.perf_counter() - t0
    done = load_done(store)
    records = [done[(s, lab)] for s in seeds for lab in labels if (s, lab) in done]
    rows, failing = aggregate(records, labels)
    d_safe = variants[0][1].avoidance.safety_distance
    args.out.mkdir(parents=True, exist_ok=True)
    figures = [] if args.no_plots else plot(records, labels, args.out, d_safe)
    flight_wall = [r["wall_s"] for r in records if "wall_s" in r]
    data = {
        "benchmark": NAME,
        "command": " ".join(["python -m benchmarks.campaign", *sys.argv[1:]]),
        "settings": {
            "missions": missions,
            "cases": cases,
            "first_seed": args.seed,
            "laws": labels,
            "scheduler": args.scheduler,
            "workers": args.workers if args.scheduler == "local" else None,
            "mpc_time_budget_s": args.mpc_time_budget,
            "full_stack_share": args.full_stack_share,
        },
        "wall_time_s": wall,
        "flight_wall_time_s": percentiles(flight_wall),
        "table": rows,
        "failing_seeds": failing,
        "store": str(store),
        "figures": [str(f) for f in figures],
    }
    table = markdown_table(rows, TABLE_COLUMNS)
    lines = [
        f"## Safety campaign: {len(records)} flights ({cases} cases x {len(labels)} laws)",
        "",
        table,
        "",
    ]
    for law, f in failing.items():
        for what, seeds_ in f.items():
            if seeds_:
                shown = ", ".join(map(str, seeds_[:30])) + (" ..." if len(seeds_) > 30 else "")
                lines.append(f"- {law}, {what}: {len(seeds_)} seeds: {shown}")
    lines.append("")
    lines.append(
        f"replay: python -m benchmarks.campaign --replay SEED --law LAW --out runs/replay; wall {wall:.0f} s"
    )
    text = "\n".join(lines)
    print(text)
    write_markdown(args.out, NAME, text)
    path = write_json(args.out, NAME, data)
    print(f"wrote {path}, {store}" + "".join(f", {f}" for f in figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
