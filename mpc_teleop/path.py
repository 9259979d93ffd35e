"""Geometric paths that reference trajectories are made from.

A path is a dense sequence of points sampled every ``spacing`` metres of arc length, with the arc
lengths at which the vehicle must come to rest (turnarounds: the path doubles back on itself, so it
cannot be flown through at speed). Polyline corners are rounded with circular arcs whose radius keeps
the lateral acceleration ``v^2 / r`` within the trajectory's limit; :mod:`mpc_teleop.trajectory` then
puts a jerk-limited speed profile on it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import TrajectoryError

FloatArray = NDArray[np.float64]

#: a turn sharper than this (between consecutive segments) is a turnaround: the path stops there, rad
TURNAROUND_ANGLE = np.deg2rad(150.0)


@dataclass(frozen=True)
class Path:
    """A path sampled by arc length.

    Attributes:
        points: (M, 3) positions in the world frame (ENU), m.
        arc_length: (M,) arc length of each point from the start, m, strictly increasing.
        stops: arc lengths where the vehicle must be at rest (turnarounds), m, excluding both ends.
        corner_radius: (M,) radius of the arc a point lies on (inf on straight parts), m.
    """

    points: FloatArray
    arc_length: FloatArray
    stops: tuple[float, ...]
    corner_radius: FloatArray

    @property
    def length(self) -> float:
        """Total length, m."""
        return float(self.arc_length[-1])

    def at(self, s: ArrayLike) -> FloatArray:
        """Positions at arc lengths ``s`` (linear interpolation), m."""
        q = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        return np.stack([np.interp(q, self.arc_length, self.points[:, k]) for k in range(3)], axis=-1)


def _as_points(vertices: ArrayLike, name: str) -> FloatArray:
    v = np.asarray(vertices, dtype=float)
    if v.ndim != 2 or v.shape[1] != 3:
        raise TrajectoryError(f"{name}: expected a list of [x, y, z] vertices, got shape {v.shape}")
    if len(v) < 2:
        raise TrajectoryError(f"{name}: needs at least 2 vertices, got {len(v)}")
    if not np.all(np.isfinite(v)):
        raise TrajectoryError(f"{name}: vertices must be finite")
    seg = np.linalg.norm(np.diff(v, axis=0), axis=1)
    if np.any(seg < 1e-6):
        k = int(np.argmin(seg))
        raise TrajectoryError(f"{name}: vertices {k} and {k + 1} coincide")
    return v


def _sample_segment(a: FloatArray, b: FloatArray, spacing: float) -> FloatArray:
    n = max(int(np.ceil(np.linalg.norm(b - a) / spacing)), 1)
    t = np.linspace(0.0, 1.0, n + 1)[:, None]
    return a + (b - a) * t


def polyline(
    vertices: ArrayLike, *, corner_radius: float, spacing: float = 0.01, name: str = "polyline"
) -> Path:
    """A polyline with its corners rounded by circular arcs.

    Args:
        vertices: (K, 3) corner points, m.
        corner_radius: wanted radius of the rounding arcs, m. Where two segments are too short for it,
            the arc shrinks to fit (the trajectory then slows down there). A turn sharper than
            ``TURNAROUND_ANGLE`` is not rounded: the path stops at the vertex and doubles back.
        spacing: arc-length spacing of the samples, m.
        name: what error messages call this path.
    """
    v = _as_points(vertices, name)
    if not corner_radius > 0:
        raise TrajectoryError(f"{name}: corner_radius must be positive, got {corner_radius}")
    k = len(v)
    d = np.diff(v, axis=0)
    seg_len = np.linalg.norm(d, axis=1)
    u = d / seg_len[:, None]
    # tangent length (how far before/after the vertex the arc starts) per inner vertex
    cut = np.zeros(k)
    radius = np.full(k, np.inf)
    turn = np.zeros(k)
    for j in range(1, k - 1):
        cosang = float(np.clip(u[j - 1] @ u[j], -1.0, 1.0))
        turn[j] = np.arccos(cosang)
    for j in range(1, k - 1):
        if turn[j] < 1e-6 or turn[j] >= TURNAROUND_ANGLE:
            continue
        want = corner_radius * np.tan(turn[j] / 2)
        # each segment may give at most half of its length to each of its two corners
        avail = min(seg_len[j - 1] * (0.5 if j > 1 else 1.0), seg_len[j] * (0.5 if j < k - 2 else 1.0))
        cut[j] = min(want, 0.999 * avail)
        radius[j] = cut[j] / np.tan(turn[j] / 2)

    pieces: list[FloatArray] = []
    radii: list[FloatArray] = []
    stops_idx: list[int] = []
    start = v[0]
    total = 0
    for j in range(1, k):
        end = v[j] - u[j - 1] * cut[j] if j < k - 1 else v[j]
        seg = _sample_segment(start, end, spacing)
        pieces.append(seg if not pieces else seg[1:])
        radii.append(np.full(len(pieces[-1]), np.inf))
        total += len(pieces[-1])
        if j == k - 1:
            break
        if cut[j] > 0:
            # arc from `end` to v[j] + u[j] * cut[j], centre on the bisector
            a_dir = u[j - 1]
            b_dir = u[j]
            # centre lies perpendicular to the incoming segment, on the side the path turns to
            normal = b_dir - (b_dir @ a_dir) * a_dir
            normal /= np.linalg.norm(normal)
            centre = end + normal * radius[j]
            r0 = end - centre
            r1 = v[j] + b_dir * cut[j] - centre
            ang = turn[j]  # the arc's angle equals the turn angle
            n = max(int(np.ceil(radius[j] * ang / spacing)), 2)
            t = np.linspace(0.0, 1.0, n + 1)[1:]
            # spherical interpolation between r0 and r1 (both of length radius)
            arc = (np.sin((1 - t) * ang)[:, None] * r0 + np.sin(t * ang)[:, None] * r1) / np.sin(ang)
            pieces.append(centre + arc)
            radii.append(np.full(n, radius[j]))
            total += n
            start = v[j] + b_dir * cut[j]
        else:
            if turn[j] >= TURNAROUND_ANGLE:
                stops_idx.append(total - 1)
            start = v[j]
    pts = np.concatenate(pieces)
    rad = np.concatenate(radii)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(s) > 1e-9])
    idx_map = np.cumsum(keep) - 1
    pts, rad, s = pts[keep], rad[keep], s[keep]
    stops = tuple(float(s[idx_map[i]]) for i in stops_idx)
    return Path(points=pts, arc_length=s, stops=stops, corner_radius=rad)


def helix(
    centre: ArrayLike,
    radius: float,
    pitch: float,
    turns: float,
    *,
    start_angle: float = 0.0,
    clockwise: bool = False,
    spacing: float = 0.01,
) -> Path:
    """A helix around a vertical axis.

    Args:
        centre: [x, y, z] of the axis at the start height, m.
        radius: horizontal radius, m.
        pitch: climb per turn (negative descends), m.
        turns: number of turns.
        start_angle: angle of the first point around the axis from +x, rad.
        clockwise: seen from above.
        spacing: arc-length spacing of the samples, m.
    """
    c = np.asarray(centre, dtype=float)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise TrajectoryError(f"helix: centre must be [x, y, z], got {centre!r}")
    if not radius > 0 or not turns > 0 or not np.isfinite(pitch):
        raise TrajectoryError(f"helix: need radius > 0 and turns > 0, got radius={radius}, turns={turns}")
    length = turns * np.hypot(2 * np.pi * radius, pitch)
    n = max(int(np.ceil(length / spacing)), 2)
    th = np.linspace(0.0, 2 * np.pi * turns, n + 1)
    sign = -1.0 if clockwise else 1.0
    pts = np.stack(
        [
            c[0] + radius * np.cos(start_angle + sign * th),
            c[1] + radius * np.sin(start_angle + sign * th),
            c[2] + pitch * th / (2 * np.pi),
        ],
        axis=1,
    )
    s = np.linspace(0.0, length, n + 1)
    curv_radius = (radius**2 + (pitch / (2 * np.pi)) ** 2) / radius
    return Path(points=pts, arc_length=s, stops=(), corner_radius=np.full(n + 1, curv_radius))


def concatenate(paths: Sequence[Path], *, spacing: float = 0.01) -> Path:
    """Join paths end to start, with a straight link where one ends away from where the next begins."""
    if not paths:
        raise TrajectoryError("concatenate: no paths")
    pts = [paths[0].points]
    rad = [paths[0].corner_radius]
    stops = list(paths[0].stops)
    offset = paths[0].length
    for p in paths[1:]:
        gap = p.points[0] - pts[-1][-1]
        if np.linalg.norm(gap) > 1e-9:
            link = _sample_segment(pts[-1][-1], p.points[0], spacing)[1:]
            pts.append(link)
            rad.append(np.full(len(link), np.inf))
            offset += float(np.linalg.norm(gap))
        stops.extend(offset + s for s in p.stops)
        pts.append(p.points[1:])
        rad.append(p.corner_radius[1:])
        offset += p.length
    allp = np.concatenate(pts)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(allp, axis=0), axis=1))])
    return Path(points=allp, arc_length=s, stops=tuple(stops), corner_radius=np.concatenate(rad))
