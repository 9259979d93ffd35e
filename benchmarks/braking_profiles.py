"""Braking profiles: straight approaches to a wall across the trajectory, per speed law.

Each case flies a straight trajectory at 1.5 m height that runs through a wall: the operator pushes
at a constant speed ``v0`` (0.25 m/s up to v_max) until the MAV has rested ``--hold`` seconds in
front of the wall, then reverses at ``v0`` (the release). Cases vary ``v0`` and the activation
distance d_act; every speed law flies every case (the analytic law of eqs. (15)-(16), the same law
with eq. (16) as printed, the MPC with each installed QP solver, and the MPC with the early-braking
zone of d_act, ``mpc/d_act``). The wall is
in the map from the start, and the supervisor's hard stop for obstacles found late is switched off,
so the profiles are the laws' own (the printed eq. (16) arrives at d_des fast enough to set it off).

Per case and law:

* ``standoff_err_m``: median true distance to the wall while at rest, minus d_des, m;
* ``min_dist_m``: smallest true distance to the wall, m;
* ``peak_decel_mps2``, ``peak_jerk_mps3``: largest deceleration and jerk of the MAV along the path
  between activation and release (central differences of the flown speed, the acceleration smoothed
  over 50 ms before differentiating again); ``cmd_*`` the same for the commanded speed v_f;
* ``t_rest_s``: time from activation (the MAV crosses d_act) to rest (speed under 0.05 m/s, the
  stabilisation threshold of section II-B);
* ``ratio_opt``: ``t_rest_s`` over the time-optimal jerk-limited stop from the speed at activation
  within the same distance budget (activation point to d_des), computed with ruckig;
* ``overshoot_mps``: after release, the largest speed away from the wall above the operator's v0.

The "limit" row of each case is that ruckig stop itself. Writes ``OUT/braking_profiles.json``,
``OUT/braking_profiles.md`` and one figure per d_act (speed vs time and vs distance, laws overlaid).

Run: ``python -m benchmarks.braking_profiles --out runs/benchmarks``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .common import base_parser, law_variants, markdown_table, write_json, write_markdown

if TYPE_CHECKING:
    from mpc_teleop.stopping import StopProfile

FloatArray = NDArray[np.float64]

NAME = "braking_profiles"
NO_LATE_STOP = 100.0  # m/s: a late_stop_speed no flight reaches
#: speed under which the MAV counts as at rest (the stabilisation threshold of section II-B), m/s
REST_SPEED = 0.05
#: straight run before the activation zone, long enough to reach the cruise speed, m
RUN_UP = 3.5
#: height of the approach, m
HEIGHT = 1.5
#: voxel edge of the wall's distance field (the wall face lies on a voxel boundary), m
RESOLUTION = 0.05


@dataclass(frozen=True)
class StopLimit:
    """The physical limit: ruckig's time-optimal jerk-limited stop.

    Attributes:
        feasible: the stop fits in the distance budget under the limits.
        duration: time to rest, s.
        time_to_rest_speed: first time the speed is under :data:`REST_SPEED`, s.
        distance: distance travelled until rest, m.
        t, position, velocity, acceleration: the profile sampled every ``timestep``.
    """

    feasible: bool
    duration: float
    time_to_rest_speed: float
    distance: float
    t: FloatArray
    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray


def time_optimal_stop(
    speed: float,
    budget: float,
    max_acceleration: float,
    max_jerk: float,
    acceleration: float = 0.0,
    timestep: float = 0.01,
) -> StopLimit:
    """Time-optimal jerk-limited stop from ``speed`` within ``budget`` metres (ruckig).

    Within the budget the fastest way to rest keeps the speed as long as possible, then brakes at
    the limits (ruckig's position interface, never faster than ``speed``). When even the hardest
    stop (ruckig's velocity interface, target speed 0) needs more than the budget, the stop is
    infeasible and that hardest stop is returned. Uses :func:`mpc_teleop.stopping.stop_within`
    (the controller's own definition of the limit) when it is available.

    Args:
        speed: speed at activation, m/s (> 0).
        budget: distance available until rest (activation point to d_des), m.
        max_acceleration: a_stop, m/s^2.
        max_jerk: jerk bound, m/s^3.
        acceleration: acceleration at activation along the motion, m/s^2.
        timestep: sampling of the returned profile, s.
    """
    t_max = None
    stop_within: Callable[..., StopProfile] | None
    try:
        from mpc_teleop.stopping import stop_within
    except ImportError:
        stop_within = None
    if stop_within is not None:
        prof = stop_within(budget, speed, max_acceleration, max_jerk, acceleration=acceleration)
        feasible, t_max = prof.feasible, prof.duration
        t = np.arange(0.0, t_max + timestep, timestep)
        pos, vel, acc = prof.at(t)
    else:
        feasible, t_max, t, pos, vel, acc = _ruckig_stop(
            speed, budget, max_acceleration, max_jerk, acceleration, timestep
        )
    slow = np.flatnonzero(vel < REST_SPEED)
    return StopLimit(
        feasible=feasible,
        duration=float(t_max),
        time_to_rest_speed=float(t[slow[0]]) if slow.size else float(t_max),
        distance=float(pos[-1]),
        t=t,
        position=pos,
        velocity=vel,
        acceleration=acc,
    )


def _ruckig_stop(
    speed: float,
    budget: float,
    max_acceleration: float,
    max_jerk: float,
    acceleration: float,
    timestep: float,
) -> tuple[bool, float, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The same stop computed with ruckig directly (when :mod:`mpc_teleop.stopping` is absent)."""
    from ruckig import ControlInterface, InputParameter, Result, Ruckig, Trajectory

    def solve(position_target: float | None) -> Any:
        inp = InputParameter(1)
        inp.current_position = [0.0]
        inp.current_velocity = [speed]
        inp.current_acceleration = [float(np.clip(acceleration, -max_acceleration, max_acceleration))]
        inp.target_velocity = [0.0]
        inp.target_acceleration = [0.0]
        inp.max_velocity = [max(speed, 1e-6)]
        inp.max_acceleration = [max_acceleration]
        inp.max_jerk = [max_jerk]
        if position_target is None:
            inp.control_interface = ControlInterface.Velocity
        else:
            inp.target_position = [position_target]
        traj = Trajectory(1)
        result = Ruckig(1).calculate(inp, traj)
        if result not in (Result.Working, Result.Finished):
            raise RuntimeError(f"ruckig failed: {result}")
        return traj

    hardest = solve(None)
    feasible = float(hardest.at_time(hardest.duration)[0][0]) <= budget + 1e-9
    traj = solve(budget) if feasible else hardest
    t = np.arange(0.0, traj.duration + timestep, timestep)
    samples = [traj.at_time(min(x, traj.duration)) for x in t]
    pos = np.array([s[0][0] for s in samples])
    vel = np.array([s[1][0] for s in samples])
    acc = np.array([s[2][0] for s in samples])
    return feasible, float(traj.duration), t, pos, vel, acc


class ReleaseOperator:
    """Pushes toward the wall at ``speed``; once the MAV has rested ``hold`` s with the avoidance
    active, reverses at ``speed`` (the release). Also a telemetry sink: it reacts to what it sees,
    one step late, like a person watching the vehicle."""

    def __init__(self, speed: float, hold: float, start: float = 0.5) -> None:
        self.speed = speed
        self.hold = hold
        self.start = start
        self.rest_since: float | None = None
        self.release_time: float | None = None

    def __call__(self, t: float) -> Any:
        from mpc_teleop.operator import OperatorInput

        if t < self.start:
            return OperatorInput(0.0)
        if self.release_time is not None and t >= self.release_time:
            return OperatorInput(-self.speed)
        return OperatorInput(self.speed)

    def observe(self, t: float, state: Any, diagnostics: Any, command: Any) -> None:
        if self.release_time is not None:
            return
        resting = diagnostics.avoidance_active and float(np.linalg.norm(state.velocity)) < REST_SPEED
        if not resting:
            self.rest_since = None
        elif self.rest_since is None:
            self.rest_since = t
        elif t - self.rest_since >= self.hold:
            self.release_time = t


@dataclass(frozen=True)
class WallCase:
    """One approach: the wall face at ``wall_x`` on a straight trajectory along +x."""

    speed: float  # v0, operator speed, m/s
    activation: float  # d_act, m
    wall_x: float  # x of the wall face, m
    duration: float  # simulated time, s


def wall_setup(activation: float, resolution: float = RESOLUTION) -> tuple[Any, Any, Any]:
    """The trajectory, the world (one wall across it) and its distance field for one d_act."""
    from hardware.sim.world import Box, World
    from mpc_teleop.path import polyline
    from mpc_teleop.trajectory import from_path

    wall_x = round((RUN_UP + activation) / resolution) * resolution
    tr = from_path(
        polyline([[0.0, 0.0, HEIGHT], [wall_x + 2.0, 0.0, HEIGHT]], corner_radius=1.0), reference_speed=1.0
    )
    world = World(
        (Box((wall_x, -3.0, 0.0), (wall_x + 0.4, 3.0, 3.5), "wall"),),
        bounds=((-1.0, -3.0, 0.0), (wall_x + 3.0, 3.0, 3.5)),
        name="wall_ahead",
    )
    region = (np.array([-1.0, -2.0, 0.0]), np.array([wall_x + 1.0, 2.0, 3.0]))
    field = world.distance_field(resolution, region)
    return tr, world, field


class _StaticField:
    """Always the same, always fresh distance field (shared by every case of one d_act)."""

    def __init__(self, field: Any) -> None:
        self.field = field

    def update(self, t: float, plant: Any) -> Any:
        return self.field


def fly(case: WallCase, label: str, config: Any, setup: tuple[Any, Any, Any], hold: float) -> dict[str, Any]:
    """Fly one case with one law; returns the metrics and the profile for the plots."""
    from hardware.sim.operators import ScriptedOperator, Segment
    from hardware.sim.runner import SimOptions, Simulation
    from hardware.sim.scenarios import Scenario

    tr, world, field = setup
    operator = ReleaseOperator(case.speed, hold)
    scenario = Scenario(
        "wall_ahead",
        f"straight approach at {case.speed} m/s, d_act {case.activation} m",
        world,
        tr,
        ScriptedOperator([Segment(operator.start, case.speed)]),
        duration=case.duration,
    )
    sim = Simulation(
        scenario,
        config,
        SimOptions(map_resolution=RESOLUTION),
        field_provider=_StaticField(field),
        sinks=[operator.observe],
        operator=operator,
    )
    result = sim.run()
    return measure(result.series, case, config, operator.release_time, label)


def _smooth(x: FloatArray, n: int) -> FloatArray:
    if n <= 1 or len(x) < n:
        return x
    return np.convolve(x, np.ones(n) / n, mode="same")


def measure(
    s: dict[str, FloatArray], case: WallCase, config: Any, release: float | None, label: str
) -> dict[str, Any]:
    """The metrics of one flight (see the module docstring)."""
    ts = config.timestep
    av = config.avoidance
    t = s["t"]
    dist = s["clearance_true"]
    v = s["path_speed"]
    acc = np.gradient(v, ts)
    jerk = np.gradient(_smooth(acc, 5), ts)
    cmd_acc = np.gradient(s["commanded_speed"], ts)
    cmd_jerk = np.gradient(cmd_acc, ts)
    row: dict[str, Any] = {
        "law": label,
        "v0_mps": case.speed,
        "d_act_m": case.activation,
        "d_des_m": av.desired_distance,
        "min_dist_m": float(np.min(dist)),
        "released": release is not None,
        "fallbacks": int(np.sum(s["fallback"] > 0)),
    }
    act = np.flatnonzero(dist <= case.activation)
    nan = float("nan")
    if act.size == 0:
        row.update(standoff_err_m=nan, t_rest_s=nan, peak_decel_mps2=nan, peak_jerk_mps3=nan)
        return {"row": row, "profile": None}
    k_act = int(act[0])
    k_rel = int(np.searchsorted(t, release)) if release is not None else len(t)
    resting = np.flatnonzero(np.abs(s["speed"][k_act:k_rel]) < REST_SPEED)
    k_rest = k_act + int(resting[0]) if resting.size else None
    window = slice(k_act, k_rel)
    row["v_act_mps"] = float(v[k_act])
    row["peak_decel_mps2"] = float(max(-np.min(acc[window]), 0.0))
    row["peak_jerk_mps3"] = float(np.max(np.abs(jerk[window])))
    row["cmd_peak_decel_mps2"] = float(max(-np.min(cmd_acc[window]), 0.0))
    row["cmd_peak_jerk_mps3"] = float(np.max(np.abs(cmd_jerk[window])))
    if k_rest is not None:
        rest_end = k_rel if release is not None else len(t)
        row["standoff_err_m"] = float(np.median(dist[k_rest:rest_end]) - av.desired_distance)
        row["t_rest_s"] = float(t[k_rest] - t[k_act])
    else:
        row["standoff_err_m"] = nan
        row["t_rest_s"] = nan
    if release is not None:
        after = -v[k_rel:]
        row["overshoot_mps"] = float(max(np.max(after) - case.speed, 0.0)) if after.size else nan
    else:
        row["overshoot_mps"] = nan
    lo = max(k_act - int(1.0 / ts), 0)
    hi = k_rel if release is None else min(k_rel + int(1.5 / ts), len(t))
    profile = {
        "t": (t[lo:hi] - t[k_act]).tolist(),
        "speed": v[lo:hi].tolist(),
        "distance": dist[lo:hi].tolist(),
        "acc_at_activation": float(_smooth(acc, 5)[k_act]),
        "dist_at_activation": float(dist[k_act]),
    }
    return {"row": row, "profile": profile}


def limit_row(case: WallCase, v_act: float, dist_act: float, config: Any, max_jerk: float) -> dict[str, Any]:
    """The ruckig limit for a case, as a table row plus its profile."""
    av = config.avoidance
    budget = dist_act - av.desired_distance
    lim = time_optimal_stop(v_act, budget, av.braking_acceleration, max_jerk, timestep=config.timestep)
    row = {
        "law": "limit (ruckig)",
        "v0_mps": case.speed,
        "d_act_m": case.activation,
        "d_des_m": av.desired_distance,
        "v_act_mps": v_act,
        "feasible": lim.feasible,
        "standoff_err_m": float(budget - lim.distance),
        "min_dist_m": float(dist_act - lim.distance),
        "peak_decel_mps2": float(max(-np.min(lim.acceleration), 0.0)),
        "peak_jerk_mps3": float(max_jerk),
        "t_rest_s": lim.time_to_rest_speed,
        "t_stop_exact_s": lim.duration,
        "ratio_opt": 1.0,
        "overshoot_mps": float("nan"),
    }
    profile = {
        "t": lim.t.tolist(),
        "speed": lim.velocity.tolist(),
        "distance": (dist_act - lim.position).tolist(),
    }
    return {"row": row, "profile": profile, "limit": lim}


def plot(results: list[dict[str, Any]], out: Path, config: Any) -> list[Path]:
    """One figure per d_act: columns are speeds; speed vs time and speed vs distance, laws overlaid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    av = config.avoidance
    paths = []
    labels = list(dict.fromkeys(r["row"]["law"] for r in results))
    colours = {lab: f"C{i}" for i, lab in enumerate(labels)}
    for d_act in sorted({r["row"]["d_act_m"] for r in results}):
        speeds = sorted({r["row"]["v0_mps"] for r in results if r["row"]["d_act_m"] == d_act})
        fig, axes = plt.subplots(2, len(speeds), figsize=(4.2 * len(speeds), 7), squeeze=False)
        for j, v0 in enumerate(speeds):
            top, bottom = axes[0, j], axes[1, j]
            for r in results:
                row, prof = r["row"], r["profile"]
                if prof is None or row["d_act_m"] != d_act or row["v0_mps"] != v0:
                    continue
                style = "k--" if row["law"].startswith("limit") else "-"
                kw = {} if style == "k--" else {"color": colours[row["law"]]}
                top.plot(prof["t"], prof["speed"], style, lw=1.3, label=row["law"], **kw)
                bottom.plot(prof["distance"], prof["speed"], style, lw=1.3, label=row["law"], **kw)
            top.set_title(f"v0 = {v0:.2f} m/s, d_act = {d_act:.1f} m")
            top.set_xlabel("time from activation [s]")
            top.set_ylabel("speed along the path [m/s]")
            for d, lab, c in ((d_act, "$d_{act}$", "C2"), (av.desired_distance, "$d_{des}$", "C1")):
                bottom.axvline(d, color=c, ls=":", lw=1.2, label=lab)
            bottom.axvline(av.safety_distance, color="C3", ls=":", lw=1.2, label="$d_{safe}$")
            bottom.set_xlim(d_act + 0.8, 0.0)
            bottom.set_xlabel("distance to the wall [m]")
            bottom.set_ylabel("speed along the path [m/s]")
            top.grid(alpha=0.3)
            bottom.grid(alpha=0.3)
        axes[0, 0].legend(fontsize=8)
        axes[1, 0].legend(fontsize=8)
        fig.tight_layout()
        p = out / f"{NAME}_dact{d_act:.1f}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths


TABLE_COLUMNS = (
    "law",
    "v0_mps",
    "d_act_m",
    "standoff_err_m",
    "min_dist_m",
    "peak_decel_mps2",
    "peak_jerk_mps3",
    "cmd_peak_jerk_mps3",
    "t_rest_s",
    "ratio_opt",
    "overshoot_mps",
    "fallbacks",
)


def summarize(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per law: median and worst of the headline metrics over every case."""
    out = []
    for law in dict.fromkeys(r["law"] for r in rows):
        mine = [r for r in rows if r["law"] == law]

        def col(key: str, rows_: list[dict[str, Any]] = mine) -> FloatArray:
            return np.array([r.get(key, np.nan) for r in rows_], dtype=float)

        err = np.abs(col("standoff_err_m"))
        out.append(
            {
                "law": law,
                "cases": len(mine),
                "standoff_abs_err_p50_m": float(np.nanmedian(err)) if np.any(np.isfinite(err)) else math.nan,
                "standoff_abs_err_max_m": float(np.nanmax(err)) if np.any(np.isfinite(err)) else math.nan,
                "min_dist_m": float(np.nanmin(col("min_dist_m"))),
                "peak_jerk_p50_mps3": float(np.nanmedian(col("peak_jerk_mps3"))),
                "peak_jerk_max_mps3": float(np.nanmax(col("peak_jerk_mps3"))),
                "ratio_opt_p50": float(np.nanmedian(col("ratio_opt"))),
                "overshoot_max_mps": float(np.nanmax(col("overshoot_mps")))
                if np.any(np.isfinite(col("overshoot_mps")))
                else math.nan,
            }
        )
    return out


def default_max_jerk() -> float:
    """Jerk bound of the physical limit: the MPC's default ``MpcParams.max_jerk`` when the MPC law
    exists (the laws are compared against the limit of the bound they fly with), else the reference
    trajectory's (``mpc_teleop.trajectory.from_path`` default, 1 m/s^3)."""
    try:
        from mpc_teleop.laws.mpc import MpcParams
    except ImportError:
        return 1.0
    return float(MpcParams().max_jerk)


def run(args: argparse.Namespace) -> dict[str, Any]:
    from tqdm import tqdm

    from mpc_teleop.params import ControllerConfig

    base = ControllerConfig()
    v_max = base.speed.max_speed
    if args.quick:
        speeds: list[float] = [0.5, v_max]
        activations: list[float] = [3.0]
    else:
        speeds = [float(x) for x in np.arange(0.25, v_max + 1e-9, 0.25)]
        activations = list(args.activation)
    variants = law_variants(base, every_solver=not args.quick, literal_eq16=True, laws=args.laws)
    if args.solvers is not None:
        variants = [
            (label, c) for label, c in variants if not label.startswith("mpc/") or label[4:] in args.solvers
        ]
    mpc = next((c for lab, c in variants if c.law == "mpc"), None)
    if mpc is not None:  # the MPC with the paper's early-braking zone (MpcParams.early_braking)
        variants.append(("mpc/d_act", mpc.replace(mpc=mpc.mpc.replace(early_braking=True))))
    max_jerk = args.max_jerk if args.max_jerk is not None else default_max_jerk()
    jobs = [(d, v, lab, cfg) for d in activations for v in speeds for lab, cfg in variants]
    results: list[dict[str, Any]] = []
    bar = tqdm(total=len(jobs), desc=NAME, unit="flight", disable=args.no_progress, file=sys.stderr)
    for d_act in activations:
        setup = wall_setup(d_act)
        wall_x = setup[1].obstacles[0].lo[0]
        for v0 in speeds:
            duration = 1.0 + 1.5 * (wall_x - base.avoidance.desired_distance + 0.5) / v0 + args.hold + 3.0
            case = WallCase(v0, d_act, wall_x, duration)
            per_case = []
            for label, cfg in variants:
                # each law's own braking is measured: the supervisor's hard stop for obstacles
                # found late (which the printed eq. (16) would set off) is switched off
                cfg = cfg.replace(
                    avoidance=dataclasses.replace(
                        cfg.avoidance, activation_distance=d_act, late_stop_speed=NO_LATE_STOP
                    )
                )
                bar.set_postfix_str(f"{label} v0={v0:.2f} d_act={d_act:.1f}")
                per_case.append(fly(case, label, cfg, setup, args.hold))
                bar.update(1)
            ref = next((r for r in per_case if r["profile"] is not None), None)
            if ref is not None:
                prof = ref["profile"]
                v_act = max(float(ref["row"]["v_act_mps"]), 1e-3)
                lim = limit_row(case, v_act, prof["dist_at_activation"], variants[0][1], max_jerk)
                for r in per_case:
                    if r["profile"] is not None and math.isfinite(r["row"]["t_rest_s"]):
                        r["row"]["ratio_opt"] = r["row"]["t_rest_s"] / lim["row"]["t_rest_s"]
                    else:
                        r["row"]["ratio_opt"] = float("nan")
                results.append({"row": lim["row"], "profile": lim["profile"]})
            results.extend(per_case)
    bar.close()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = [r["row"] for r in results]
    summary = summarize(rows)
    figures = [] if args.no_plots else plot(results, args.out, base)
    data = {
        "benchmark": NAME,
        "command": " ".join(["python -m benchmarks.braking_profiles", *sys.argv[1:]]),
        "settings": {
            "speeds_mps": speeds,
            "activation_distances_m": activations,
            "hold_s": args.hold,
            "limit_max_jerk_mps3": max_jerk,
            "braking_acceleration_mps2": base.avoidance.braking_acceleration,
            "rest_speed_mps": REST_SPEED,
            "map_resolution_m": RESOLUTION,
            "laws": [lab for lab, _ in variants],
        },
        "summary": summary,
        "cases": rows,
        "figures": [str(p) for p in figures],
    }
    return data


def main(argv: list[str] | None = None) -> int:
    p = base_parser(NAME, __doc__.splitlines()[0])
    p.add_argument(
        "--activation",
        type=float,
        nargs="+",
        default=[2.0, 3.0, 4.0],
        help="activation distances d_act to fly, m (default 2 3 4)",
    )
    p.add_argument("--laws", nargs="+", default=None, help="restrict to these speed laws (default: all)")
    p.add_argument(
        "--solvers",
        nargs="+",
        default=None,
        help="restrict the MPC rows to these QP solvers (default: all installed)",
    )
    p.add_argument("--hold", type=float, default=2.0, help="rest in front of the wall before release, s")
    p.add_argument(
        "--max-jerk",
        type=float,
        default=None,
        help="jerk bound of the time-optimal limit, m/s^3 (default: the MPC's, else 1.0)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    data = run(args)
    table = markdown_table(data["cases"], TABLE_COLUMNS)
    summary = markdown_table(data["summary"])
    text = f"## Braking profiles\n\n{table}\n\n### Per law, over every case\n\n{summary}\n"
    print(text)
    write_markdown(args.out, NAME, text)
    path = write_json(args.out, NAME, data)
    print(f"wrote {path}" + "".join(f", {f}" for f in data["figures"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
