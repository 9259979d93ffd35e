"""3-D view of the map built online with the reference and flown trajectories (Figs. 6a and 8a)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .occupancy import OccupancyMap


def plot_map_3d(
    occupancy: OccupancyMap,
    reference: NDArray[np.float64],
    flown: NDArray[np.float64],
    path: str | Path,
    *,
    last_feasible: NDArray[np.float64] | None = None,
    title: str = "map built online",
    max_voxels: int = 40_000,
    hide_below: float = 0.15,
) -> Path:
    """Write a PNG: occupied voxels coloured by height (the floor, below ``hide_below`` m, left out
    as in the paper's figures), the reference trajectory (green), the flown one (red) and the last
    feasible point (green sphere)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = occupancy.centres(occupancy.occupied())
    pts = pts[pts[:, 2] > hide_below]
    if len(pts) > max_voxels:
        pts = pts[np.random.default_rng(0).choice(len(pts), max_voxels, replace=False)]
    fig = plt.figure(figsize=(10, 8))
    ax = fig.add_subplot(projection="3d")
    if len(pts):
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], c=pts[:, 2], cmap="viridis", s=4, alpha=0.8, linewidths=0)
    ax.plot(reference[:, 0], reference[:, 1], reference[:, 2], "g-", lw=2, label="reference")
    ax.plot(flown[:, 0], flown[:, 1], flown[:, 2], "r-", lw=1.5, label="flown")
    if last_feasible is not None and np.all(np.isfinite(last_feasible)):
        ax.scatter(*last_feasible, s=200, c="limegreen", edgecolors="k", label="last feasible point")
    allp = np.vstack([reference, flown] + ([pts] if len(pts) else []))
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    span = float(np.max(hi - lo)) / 2
    mid = (lo + hi) / 2
    ax.set_xlim(mid[0] - span, mid[0] + span)
    ax.set_ylim(mid[1] - span, mid[1] + span)
    ax.set_zlim(0, max(hi[2], 1.0))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
