"""What a simulated mission leaves behind: summary.json, the time series (CSV) and the plots of
Figs. 6-8 (speed, obstacle distance, yaw, top and side views)."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from ..mavlink.mission import STATE_CODES, State
from .evaluator import episodes as _episodes
from .runner import SimResult


def write_series(path: Path, series: dict[str, np.ndarray]) -> None:
    keys = list(series)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(keys)
        for row in zip(*(series[k] for k in keys), strict=True):
            w.writerow([f"{x:.6g}" for x in row])


def _json_default(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x))


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    path.write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")


def _shade(ax, t: np.ndarray, mask: np.ndarray, color: str = "0.85", label: str | None = None) -> None:
    first = True
    for a, b in _episodes(mask):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color=color, lw=0, label=label if first else None)
        first = False


def _shade_phases(axes: Any, t: np.ndarray, state: np.ndarray) -> None:
    """Shade take-off and landing on every axis."""
    for k, a in enumerate(axes):
        for code, color, label in (
            (STATE_CODES[State.TAKEOFF], "#cfe3f5", "take-off"),
            (STATE_CODES[State.LANDING], "#f5dfc7", "landing"),
        ):
            _shade(a, t, state == code, color=color, label=label if k == 0 else None)


def plot(result: SimResult, out: Path) -> list[Path]:
    """Write the mission's figures as PNG into ``out``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result.series
    av = result.config.avoidance
    t = s["t"]
    active = s["avoidance_active"] > 0
    name = f"{result.scenario.name} - {result.config.law} law"
    paths = []

    phases = "mission_state" in s and bool(np.any(s["mission_state"] != STATE_CODES[State.TELEOP]))
    fig, ax = plt.subplots(3 if phases else 2, 1, figsize=(10, 9.5 if phases else 7), sharex=True)
    if phases:
        _shade_phases(ax, t, s["mission_state"])
    _shade(ax[0], t, active, label="avoidance active")
    ax[0].plot(t, s["operator_speed"], "k--", lw=1, label="operator $v_{des}$")
    ax[0].plot(t, s["commanded_speed"], "C1", lw=1.2, label="filtered $v_f$")
    ax[0].plot(t, s["path_speed"], "C0", lw=1.2, label="MAV along path")
    ax[0].set_ylabel("speed [m/s]")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[0].set_title(f"{name}: speed (Fig. 6b)")
    _shade(ax[1], t, active)
    ax[1].plot(t, s["clearance_true"], "C0", lw=1.2, label="closest obstacle (true)")
    md = np.where(np.isfinite(s["mav_distance"]), s["mav_distance"], np.nan)
    ax[1].plot(t, md, "C2", lw=1, alpha=0.8, label="$d^{mav}_{obs}$ (map, along path)")
    for d, lab, c in (
        (av.activation_distance, "$d_{act}$", "C2"),
        (av.desired_distance, "$d_{des}$", "C1"),
        (av.safety_distance, "$d_{safe}$", "C3"),
    ):
        ax[1].axhline(d, color=c, ls=":", lw=1.2, label=lab)
    top = max(av.activation_distance * 1.6, 1.0)
    ax[1].set_ylim(0, top)
    ax[1].set_ylabel("distance [m]")
    ax[-1].set_xlabel("time [s]")
    ax[1].legend(loc="upper right", fontsize=8)
    ax[1].set_title("distance to the closest obstacle (Fig. 6c)")
    if phases:
        ax[2].plot(t, s["z"], "C0", lw=1.2, label="height z (true)")
        ax[2].plot(t, s["height"], "C1", lw=1, alpha=0.8, label="height above the floor (on board)")
        ax[2].set_ylabel("height [m]")
        ax[2].legend(loc="upper right", fontsize=8)
        ax[2].set_title("take-off and landing on the downward telemeter")
    fig.tight_layout()
    p = out / "speed_distance.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, ax = plt.subplots(figsize=(10, 4))
    _shade(ax, t, s["yaw_relative"] > 0, color="0.9", label="relative mode")
    ax.plot(t, np.degrees(np.unwrap(s["yaw"])), "C0", label="yaw (real)")
    ax.plot(t, np.degrees(np.unwrap(s["yaw_reference"])), "C1--", label="yaw reference $\\psi_r$")
    ax.plot(t, np.degrees(np.unwrap(s["yaw_desired"])), "k:", lw=1, label="operator $\\psi_{des}$")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("yaw [deg]")
    ax.set_title(f"{name}: yaw (Figs. 7b, 8c)")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    p = out / "yaw.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    tr = result.scenario.trajectory
    lf = result.last_feasible_point
    fig, ax = plt.subplots(1, 2, figsize=(13, 6), gridspec_kw={"width_ratios": [1.4, 1]})
    lo = np.minimum(tr.position.min(axis=0), np.c_[s["x"], s["y"], s["z"]].min(axis=0)) - 4
    hi = np.maximum(tr.position.max(axis=0), np.c_[s["x"], s["y"], s["z"]].max(axis=0)) + 4
    _draw_world(ax[0], result, (0, 1), lo, hi)
    _draw_world(ax[1], result, (0, 2), lo, hi)
    for a, (i, j), names in ((ax[0], (0, 1), ("x [m]", "y [m]")), (ax[1], (0, 2), ("x [m]", "z [m]"))):
        a.plot(tr.position[:, i], tr.position[:, j], "g-", lw=1.5, label="reference")
        a.plot(s["x" if i == 0 else "y"], s["xyz"[j]], "r-", lw=1, label="flown")
        a.plot(lf[i], lf[j], "o", color="limegreen", ms=12, mec="k", label="last feasible point")
        a.plot(tr.position[0, i], tr.position[0, j], "k^", label="start")
        a.set_xlabel(names[0])
        a.set_ylabel(names[1])
        a.set_aspect("equal")
        a.set_xlim(lo[i], hi[i])
        a.set_ylim(lo[j] if j != 2 else 0, hi[j])
    ax[0].set_title(f"{name}: top view (Fig. 6a)")
    ax[1].set_title("side view")
    ax[0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    p = out / "trajectory.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def _draw_world(ax, result: SimResult, axes: tuple[int, int], lo, hi) -> None:
    from matplotlib.patches import Circle, Rectangle

    from .world import Box, Cylinder

    i, j = axes
    (wlo, whi) = result.scenario.world.bounds
    ax.add_patch(Rectangle((wlo[i], wlo[j]), whi[i] - wlo[i], whi[j] - wlo[j], fill=False, ec="k", lw=1.5))
    for o in result.scenario.world.obstacles:
        if o.name in HALL_PARTS:
            continue  # the hall's own floor, ceiling and walls: drawn as its outline
        unforeseen = o.name in result.scenario.world.unforeseen
        color = "tab:orange" if unforeseen else "0.55"
        if isinstance(o, Box):
            ax.add_patch(
                Rectangle(
                    (o.lo[i], o.lo[j]),
                    o.hi[i] - o.lo[i],
                    o.hi[j] - o.lo[j],
                    color=color,
                    alpha=0.7 if unforeseen else 0.5,
                    lw=0,
                )
            )
        elif isinstance(o, Cylinder):
            if j == 1:
                ax.add_patch(Circle((o.x, o.y), o.radius, color=color, alpha=0.6))
            else:
                ax.add_patch(
                    Rectangle((o.x - o.radius, o.z0), 2 * o.radius, o.z1 - o.z0, color=color, alpha=0.5)
                )


HALL_PARTS = ("floor", "ceiling", "wall_west", "wall_east", "wall_south", "wall_north")


def format_summary(summary: dict[str, Any]) -> str:
    """The summary as an aligned two-column table."""
    width = max(len(k) for k in summary)
    lines = []
    for k, v in summary.items():
        if isinstance(v, float):
            text = f"{v:.3f}"
        elif isinstance(v, list):
            text = "[" + ", ".join(f"{x:.3f}" if isinstance(x, float) else str(x) for x in v) + "]"
        else:
            text = str(v)
        lines.append(f"{k:<{width}}  {text}")
    return "\n".join(lines)
