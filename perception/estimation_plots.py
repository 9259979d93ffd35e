"""Figures of a flight on the estimator: estimated against true trajectory, and the error over time
with the filter's own uncertainty and the odometry's events."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .estimator import VO_STATUS_CODES, EstimatorParams
from .kalman import KalmanParams


def _shade(ax: Any, t: np.ndarray, mask: np.ndarray, color: str, label: str) -> None:
    m = np.concatenate([[False], mask, [False]]).astype(int)
    edges = np.diff(m)
    first = True
    for a, b in zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color=color, lw=0, label=label if first else None)
        first = False


def plot(
    series: dict[str, np.ndarray],
    metrics: dict[str, Any],
    out: Path,
    title: str = "",
    params: EstimatorParams | None = None,
    kalman: KalmanParams | None = None,
) -> list[Path]:
    """Write ``estimation_trajectory.png`` and ``estimation_error.png`` into ``out``; their paths.

    ``series``: per control period, the estimate (``est_*``), the truth (``x``, ``vx``, ``yaw``...),
    the estimator's own log (std per axis, covariance traces, VO status, Mahalanobis distances),
    as the simulator's result gives them; ``metrics``: the summary's estimation figures; ``params``
    and ``kalman``: the estimator's thresholds (health, outlier gate) to draw."""
    params = params or EstimatorParams()
    kalman = kalman or KalmanParams()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = series
    if len(s["t"]) == 0:
        return []
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t = s["t"]
    m = metrics
    head = f"{title} - " if title else ""
    paths = []

    fig, ax = plt.subplots(1, 2, figsize=(12, 5.5))
    for a, (i, j, names) in zip(ax, ((0, 1, "xy"), (0, 2, "xz")), strict=True):
        keys = ("x", "y", "z")
        a.plot(s[keys[i]], s[keys[j]], "k-", lw=1.5, label="true")
        a.plot(s["est_" + keys[i]], s["est_" + keys[j]], "r--", lw=1.0, label="estimated")
        kf = s["vo_status"] == VO_STATUS_CODES["new keyframe"]
        a.plot(s["est_" + keys[i]][kf], s["est_" + keys[j]][kf], "b.", ms=4, label="new keyframe")
        a.set_xlabel(f"{names[0]} [m]")
        a.set_ylabel(f"{names[1]} [m]")
        a.set_aspect("equal", adjustable="datalim")
        a.grid(alpha=0.3)
    ax[0].legend(loc="best")
    fig.suptitle(
        f"{head}estimated vs true trajectory: ATE RMSE {m['ate_rmse_m']:.3f} m, "
        f"drift {m['drift_percent']:.2f} % of {m['distance_flown_m']:.1f} m"
    )
    fig.tight_layout()
    p = out / "estimation_trajectory.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, ax = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    unhealthy = s["healthy"] < 0.5
    for a in ax:
        _shade(a, t, unhealthy, "mistyrose", "estimate unhealthy (controller stops)")
    for key, colour in (("x", "C0"), ("y", "C1"), ("z", "C2")):
        ax[0].plot(t, s["est_" + key] - s[key], colour, lw=1, label=f"{key} error")
        for sign in (-3, 3):
            ax[0].plot(t, sign * s["std_" + key], colour, ls="--", lw=0.8, alpha=0.7)
    ax[0].plot([], [], color="grey", ls="--", lw=0.8, label="+-3 std of the filter (per axis, same colour)")
    ax[0].set_title(
        f"{m['within_3sigma_percent']:.1f} % of errors inside +-3 std, mean NEES {m['nees_mean']:.2f} "
        "(consistent: 99.7 %, 3)",
        fontsize=9,
    )
    ax[0].set_ylabel("position error [m]")
    ax[0].legend(loc="upper left", fontsize=8, ncol=3)
    verr = np.sqrt(sum((s["est_v" + k] - s["v" + k]) ** 2 for k in ("x", "y", "z")))
    ax[1].plot(t, verr, "C3", lw=1, label="|velocity error| [m/s]")
    yaw_err = np.degrees(np.remainder(s["est_yaw"] - s["yaw"] + np.pi, 2 * np.pi) - np.pi)
    ax[1].plot(t, yaw_err / 10, "C4", lw=1, label="yaw error / 10 [deg]")
    ax[1].legend(loc="upper left", fontsize=8)
    ax[1].grid(alpha=0.3)
    lost = s["vo_status"] == VO_STATUS_CODES["lost"]
    ax[2].semilogy(t, np.maximum(s["covariance_trace"], 1e-9), "k", lw=1, label="trace P_pos, absolute [m^2]")
    local = np.maximum(s["local_covariance_trace"], 1e-9)
    ax[2].semilogy(t, local, "C1", lw=1, label="trace, in the odometry's frame [m^2]")
    ax[2].axhline(params.max_position_variance, color="r", ls="--", lw=1, label="unhealthy above (local)")
    if np.any(lost):
        ax[2].plot(t[lost], local[lost], "rx", label="VO lost")
    d2 = s["mahalanobis2"]
    ok = np.isfinite(d2)
    ax2 = ax[2].twinx()
    ax2.semilogy(t[ok], np.maximum(d2[ok], 1e-4), "C0.", ms=2, alpha=0.5)
    ax2.axhline(kalman.gate, color="C0", ls=":", lw=1)
    ax2.set_ylim(1e-4, 1e3)
    ax2.set_ylabel("innovation y'S^-1 y (dots), gate (dotted)", fontsize=8)
    ax[2].set_ylabel("covariance")
    ax[2].set_xlabel("t [s]")
    ax[2].legend(loc="lower left", fontsize=8)
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle(f"{head}estimation error over time")
    fig.tight_layout()
    p = out / "estimation_error.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths
