"""Truth-based figures of a simulated flight, outside the loop.

The on-board runtime (:mod:`hardware.runtime`) sees the vehicle only through its link and sensors;
the :class:`Evaluator` is an observer of its steps that alone reads the plant's true state: the
true pose and speed, the true distance to the closest obstacle, collisions, the speed along the
path, and, when the state is estimated on board, the estimate's true error (ATE, drift, NEES).
:func:`summarize` turns the runtime's series and these into ``summary.json``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mpc_teleop.laws.base import STATUS_CODES, Status
from mpc_teleop.params import ControllerConfig
from mpc_teleop.progress import path_tangent
from mpc_teleop.trajectory import Trajectory

from ..runtime import FloatRows, StepRecord
from .plant import QuadrotorPlant
from .world import World

FloatArray = NDArray[np.float64]

TRUTH_SERIES = (
    "x", "y", "z", "vx", "vy", "vz", "speed", "yaw", "roll", "pitch", "clearance_true", "path_speed",
)  # fmt: skip
"""The evaluator's columns: the true position (m), velocity (m/s), speed, attitude (rad), the true
distance to the closest surface (m) and the true speed along the path (m/s; nan outside
tele-operation)."""

ESTIMATION_SERIES = ("est_std_x", "est_std_y", "est_std_z", "nees")
"""With an on-board estimator: its position std per axis (m) and the NEES of its true error."""


class Evaluator:
    """Watches the runtime's steps and records the truth beside them.

    Args:
        plant: the simulated vehicle.
        world: the exact geometry.
        trajectory: the reference (for the speed along the path).
        estimator: the on-board estimator when the state is estimated (its ``position_covariance``
            is read to score the estimate), else None.
    """

    def __init__(
        self, plant: QuadrotorPlant, world: World, trajectory: Trajectory, estimator: Any = None
    ) -> None:
        self.plant = plant
        self.world = world
        self.trajectory = trajectory
        self.estimator = estimator
        self.keys = TRUTH_SERIES + (ESTIMATION_SERIES if estimator is not None else ())
        # one per step, every key but clearance_true
        self._rows = FloatRows(len([k for k in self.keys if k != "clearance_true"]))

    def observe(self, record: StepRecord) -> None:
        plant = self.plant
        p, v = plant.position, plant.velocity
        px, py, pz = float(p[0]), float(p[1]), float(p[2])
        vx, vy, vz = float(v[0]), float(v[1]), float(v[2])
        d = record.diagnostics
        path_speed = (
            float(v @ path_tangent(self.trajectory.sample(d.index)[1])) if d is not None else math.nan
        )
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        row: tuple[float, ...] = (
            px, py, pz, vx, vy, vz, speed, float(plant.yaw), float(plant.roll), float(plant.pitch),
            path_speed,
        )  # fmt: skip
        if self.estimator is not None:
            cov = np.asarray(self.estimator.position_covariance, dtype=float)
            est = record.vehicle
            if est is None:
                row += (math.nan,) * 4
            else:
                err = np.asarray(est.position, dtype=float) - np.array([px, py, pz])
                try:
                    nees = float(err @ np.linalg.solve(cov, err))
                except np.linalg.LinAlgError:
                    nees = math.nan
                sx, sy, sz = np.sqrt(np.maximum(np.diag(cov), 0.0))
                row += (float(sx), float(sy), float(sz), nees)
        self._rows.append(row)

    def series(self, chunk: int = 4096) -> dict[str, FloatArray]:
        """The columns of :data:`TRUTH_SERIES` (and :data:`ESTIMATION_SERIES`), one row per step.

        The true distance to the closest surface is computed here, for all the steps' true
        positions at once (:meth:`World.signed_distance` is exact and per point, so this is what
        a call per step gives, at a fraction of its cost), ``chunk`` points at a time."""
        others = [k for k in self.keys if k != "clearance_true"]
        a = self._rows.array()
        out = {k: a[:, i].copy() for i, k in enumerate(others)}
        pts = a[:, 0:3]
        clear = np.empty(len(a))
        for i in range(0, len(a), chunk):
            clear[i : i + chunk] = self.world.signed_distance(pts[i : i + chunk])
        out["clearance_true"] = clear
        return {k: out[k] for k in self.keys}

    def estimation_metrics(self, series: dict[str, FloatArray], estimator: Any) -> dict[str, Any]:
        """Figures of the estimate against the truth, for ``summary.json``.

        ``ate_rmse_m``: RMS of the position error over the flight (no alignment: the estimate is
        in the mission's frame). ``drift_percent``: final position error over the distance flown,
        in %. Also the largest and final errors, the distance flown, the yaw error, and how honest
        the filter's covariance is: ``within_3sigma_percent`` (share of per-axis errors inside +-3
        std, 99.7 for a consistent filter) and ``nees_mean`` (3 for a consistent filter; much
        larger is overconfident). The estimator's own counts (:meth:`Estimator.metrics`) are added.
        """
        s = series
        if len(s["t"]) == 0:
            return {"ate_rmse_m": math.nan, "drift_percent": math.nan}
        est = np.column_stack([s["est_x"], s["est_y"], s["est_z"]])
        true = np.column_stack([s["x"], s["y"], s["z"]])
        ok = np.all(np.isfinite(est), axis=1)
        est, true = est[ok], true[ok]
        err = np.linalg.norm(est - true, axis=1)
        flown = float(np.sum(np.linalg.norm(np.diff(true, axis=0), axis=1)))
        yaw_err = np.abs(np.remainder(s["est_yaw"][ok] - s["yaw"][ok] + np.pi, 2 * np.pi) - np.pi)
        std = np.column_stack([s["est_std_x"], s["est_std_y"], s["est_std_z"]])[ok]
        out: dict[str, Any] = {
            "ate_rmse_m": float(np.sqrt(np.mean(err**2))),
            "drift_percent": float(100.0 * err[-1] / flown) if flown > 1e-6 else 0.0,
            "position_error_max_m": float(np.max(err)),
            "position_error_final_m": float(err[-1]),
            "distance_flown_m": flown,
            "yaw_error_rms_deg": float(np.degrees(np.sqrt(np.mean(yaw_err**2)))),
            "within_3sigma_percent": float(100.0 * np.mean(np.abs(est - true) <= 3.0 * std)),
            "nees_mean": float(np.nanmean(s["nees"][ok])),
        }
        out.update(estimator.metrics())
        return out


def episodes(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """(start, end) index pairs of the runs of True in ``mask`` (end exclusive)."""
    m = np.concatenate([[False], mask, [False]]).astype(int)
    edges = np.diff(m)
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def stop_distances(series: dict[str, FloatArray], ts: float, min_rest: float = 0.5) -> list[float]:
    """For each time the avoidance brought the MAV to rest while the operator still pushed on:
    the median true distance to the obstacle over that rest, m."""
    with np.errstate(invalid="ignore"):
        rest = (
            (series["avoidance_active"] > 0)
            & (series["speed"] < 0.05)
            & (np.abs(series["operator_speed"]) > 0.05)
            & (series["status_code"] >= STATUS_CODES[Status.HOLD])
        )
    out = []
    for a, b in episodes(rest):
        if (b - a) * ts >= min_rest:
            out.append(float(np.median(series["clearance_true"][a:b])))
    return out


def summarize(
    name: str,
    cfg: ControllerConfig,
    s: dict[str, FloatArray],
    seed: int,
    collision_radius: float,
    world: World | None = None,
) -> dict[str, Any]:
    """The fields of ``summary.json`` (documented in ``docs/missions.md``). The safety figures are
    those of tele-operation, the controller's part; take-off and landing, which end and start on
    the floor, are judged by their closest approach to anything but the floor
    (``takeoff_landing_clearance_m``, needs ``world``)."""
    av = cfg.avoidance
    ts = cfg.timestep
    teleop = np.isfinite(s["teleop_time"]) if "teleop_time" in s else np.ones(len(s["t"]), bool)
    tel = {k: v[teleop] for k, v in s.items()}
    clear = tel["clearance_true"]
    err = np.sqrt(
        (tel["x"] - tel["ref_x"]) ** 2 + (tel["y"] - tel["ref_y"]) ** 2 + (tel["z"] - tel["ref_z"]) ** 2
    )
    step_ms = tel["step_time"] * 1e3
    n = len(clear)
    out: dict[str, Any] = {
        "scenario": name,
        "law": cfg.law,
        "seed": seed,
        "duration_s": float(n * ts),
        "mission_duration_s": float(len(s["t"]) * ts),
        "d_act_m": av.activation_distance,
        "d_des_m": av.desired_distance,
        "d_safe_m": av.safety_distance,
        "min_obstacle_distance_m": float(np.min(clear)) if n else math.inf,
        "safety_breaches": int(np.sum(clear < av.safety_distance)),
        "collisions": len(episodes(clear < collision_radius)),
        "stop_distances_m": stop_distances(tel, ts),
        "max_speed_mps": float(np.max(tel["speed"])) if n else 0.0,
        "tracking_rmse_m": float(np.sqrt(np.mean(err**2))) if n else 0.0,
        "avoidance_active_s": float(np.sum(tel["avoidance_active"] > 0) * ts),
        "emergency_steps": int(np.sum(tel["emergency"] > 0)),
        "fallbacks": int(np.sum(tel["fallback"] > 0)),
        "final_progress": float(tel["progress"][-1]) if n else 0.0,
        "step_time_p50_ms": float(np.percentile(step_ms, 50)) if n else 0.0,
        "step_time_p99_ms": float(np.percentile(step_ms, 99)) if n else 0.0,
    }
    outside = ~teleop
    if world is not None and np.any(outside):
        pts = np.column_stack([s["x"][outside], s["y"][outside], s["z"][outside]])
        out["takeoff_landing_clearance_m"] = float(np.min(world.without("floor").signed_distance(pts)))
        after = np.arange(len(s["t"])) > int(np.flatnonzero(teleop)[-1]) if np.any(teleop) else outside
        if np.any(after):
            out["landing_max_sink_mps"] = float(max(-np.min(s["vz"][after]), 0.0))  # largest sink rate
    return out
