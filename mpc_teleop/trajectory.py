"""Reference trajectory T = {xi_i, v_i, a_i}, i = 0..n, at a fixed timestep (eq. 1).

Made from a :class:`~mpc_teleop.path.Path` by putting a time-optimal jerk-limited speed profile on
each leg between rests (ruckig, position interface, rest to rest), so the speed ramps at the start,
at the end and around each turnaround respect the maximum acceleration and jerk. Corner arcs are sized
so that lateral plus tangential acceleration stays within the limit.

Progress along the trajectory is a *fractional index* ``i`` in [0, n]: the reference at ``i`` is the
linear interpolation of the two neighbouring samples. The trajectory time is ``i * timestep``.

File format (CSV, UTF-8)::

    # mpc-teleop trajectory v1
    # timestep = 0.01
    # reference_speed = 1.0
    # max_acceleration = 0.5
    # max_jerk = 1.0
    t,x,y,z,vx,vy,vz,ax,ay,az
    0.00,0.0,0.0,1.5,0.0,0.0,0.0,0.0,0.0,0.0
    ...

Units: s, m, m/s, m/s^2, world frame ENU. ``t`` must equal ``k * timestep`` on row ``k``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path as FsPath

import numpy as np
from numpy.typing import NDArray
from ruckig import InputParameter, Result, Ruckig
from ruckig import Trajectory as RuckigTrajectory

from .errors import TrajectoryError
from .path import Path

FloatArray = NDArray[np.float64]

FORMAT_HEADER = "# mpc-teleop trajectory v1"
COLUMNS = ("t", "x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az")
#: share of the acceleration limit given to each of the tangential ramp and the lateral (corner) part;
#: their vector sum then stays within the limit (0.7^2 + 0.7^2 < 1)
_SPLIT = 0.7


@dataclass(frozen=True)
class Trajectory:
    """Sampled reference trajectory, eq. (1).

    Attributes:
        timestep: t_s, time between samples, s.
        position: (n+1, 3) xi_i, m.
        velocity: (n+1, 3) v_i, m/s.
        acceleration: (n+1, 3) a_i, m/s^2.
        reference_speed: v_ref, cruise speed the trajectory was sampled at, m/s.
        max_acceleration: bound on |a_i| it was made with, m/s^2.
        max_jerk: bound on the tangential jerk it was made with, m/s^3.
    """

    timestep: float
    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    reference_speed: float
    max_acceleration: float
    max_jerk: float

    def __post_init__(self) -> None:
        validate(self)
        seg = np.linalg.norm(np.diff(self.position, axis=0), axis=1)
        object.__setattr__(self, "arc_length", np.concatenate([[0.0], np.cumsum(seg)]))
        # (position, velocity, acceleration) per sample and their differences: one lerp per sample()
        states = np.hstack([self.position, self.velocity, self.acceleration])
        object.__setattr__(self, "_states", states)
        object.__setattr__(self, "_slopes", np.diff(states, axis=0))

    arc_length: FloatArray = None  # type: ignore[assignment]  # (n+1,) path length up to each sample, m
    _states: FloatArray = field(init=False, repr=False, compare=False)
    _slopes: FloatArray = field(init=False, repr=False, compare=False)

    @property
    def n(self) -> int:
        """Index of the last sample."""
        return len(self.position) - 1

    @property
    def duration(self) -> float:
        """Trajectory time at the last sample, s."""
        return self.n * self.timestep

    @property
    def length(self) -> float:
        """Total path length, m."""
        return float(self.arc_length[-1])

    def sample(self, index: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Reference (position, velocity, acceleration) at a fractional index, eq. (4)."""
        n = len(self.position) - 1
        i = min(max(float(index), 0.0), float(n))
        k = min(int(i), n - 1)
        row = self._states[k] + (i - k) * self._slopes[k]
        return row[0:3], row[3:6], row[6:9]

    def arc_length_at(self, index: float) -> float:
        """Path length from the start to a fractional index, m."""
        i = min(max(float(index), 0.0), float(self.n))
        k = min(int(i), self.n - 1)
        return float(self.arc_length[k] + (i - k) * (self.arc_length[k + 1] - self.arc_length[k]))

    def index_at_arc_length(self, s: FloatArray | float) -> FloatArray:
        """Fractional index of the first sample at arc length ``s`` (inverse of :meth:`arc_length_at`)."""
        s_arr = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        # arc_length is non-decreasing (flat where the trajectory rests); take the first index reaching s
        k = np.searchsorted(self.arc_length, s_arr, side="left")
        k = np.clip(k, 1, self.n)
        s0 = self.arc_length[k - 1]
        s1 = self.arc_length[k]
        ds = np.where(s1 - s0 > 1e-12, s1 - s0, 1.0)
        w = np.clip((s_arr - s0) / ds, 0.0, 1.0)
        out = np.where(s_arr <= 0.0, 0.0, k - 1 + w)
        return np.asarray(out, dtype=float)

    # ----------------------------------------------------------------------------------------- io
    def save(self, path: str | FsPath) -> None:
        """Write the documented CSV format."""
        t = np.arange(self.n + 1) * self.timestep
        data = np.column_stack([t, self.position, self.velocity, self.acceleration])
        header = "\n".join(
            [
                FORMAT_HEADER[2:],
                f"timestep = {self.timestep!r}",
                f"reference_speed = {self.reference_speed!r}",
                f"max_acceleration = {self.max_acceleration!r}",
                f"max_jerk = {self.max_jerk!r}",
                ",".join(COLUMNS),
            ]
        )
        np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.9g")
        # np.savetxt cannot prefix only some header lines with '#': do it here
        p = FsPath(path)
        lines = p.read_text().splitlines()
        lines[:5] = ["# " + line for line in lines[:5]]
        p.write_text("\n".join(lines) + "\n")

    @classmethod
    def load(cls, path: str | FsPath) -> Trajectory:
        """Read the documented CSV format; anything malformed raises :class:`TrajectoryError`
        naming the line or field."""
        p = FsPath(path)
        try:
            lines = p.read_text().splitlines()
        except FileNotFoundError:
            raise TrajectoryError(f"trajectory file not found: {p}") from None
        except UnicodeDecodeError:
            raise TrajectoryError(f"{p}: not a text file") from None
        if not lines or lines[0].strip() != FORMAT_HEADER:
            raise TrajectoryError(f"{p}:1: expected first line '{FORMAT_HEADER}'")
        meta: dict[str, float] = {}
        row = 1
        while row < len(lines) and lines[row].startswith("#"):
            body = lines[row][1:].strip()
            if "=" not in body:
                raise TrajectoryError(f"{p}:{row + 1}: expected 'name = value', got '{body}'")
            key, _, value = (x.strip() for x in body.partition("="))
            try:
                meta[key] = float(value)
            except ValueError:
                raise TrajectoryError(f"{p}:{row + 1}: {key} = '{value}' is not a number") from None
            row += 1
        for key in ("timestep", "reference_speed", "max_acceleration", "max_jerk"):
            if key not in meta:
                raise TrajectoryError(f"{p}: missing header field '# {key} = ...'")
        if row >= len(lines) or [c.strip() for c in lines[row].split(",")] != list(COLUMNS):
            raise TrajectoryError(f"{p}:{row + 1}: expected column header '{','.join(COLUMNS)}'")
        values = []
        for lineno in range(row + 1, len(lines)):
            text = lines[lineno].strip()
            if not text:
                continue
            cells = text.split(",")
            if len(cells) != len(COLUMNS):
                raise TrajectoryError(f"{p}:{lineno + 1}: expected {len(COLUMNS)} values, got {len(cells)}")
            try:
                nums = [float(c) for c in cells]
            except ValueError:
                raise TrajectoryError(f"{p}:{lineno + 1}: not a number in '{text}'") from None
            for name, x in zip(COLUMNS, nums, strict=True):
                if not np.isfinite(x):
                    raise TrajectoryError(f"{p}:{lineno + 1}: {name} is not finite ({x})")
            values.append(nums)
        if len(values) < 2:
            raise TrajectoryError(f"{p}: needs at least 2 samples, got {len(values)}")
        data = np.array(values)
        ts = meta["timestep"]
        expected = np.arange(len(data)) * ts
        bad = np.flatnonzero(np.abs(data[:, 0] - expected) > max(1e-6, 1e-3 * ts))
        if bad.size:
            k = int(bad[0])
            raise TrajectoryError(
                f"{p}:{row + 2 + k}: t = {data[k, 0]} but timestep {ts} gives {expected[k]:.6g} "
                "(inconsistent timestep)"
            )
        try:
            return cls(
                timestep=ts,
                position=data[:, 1:4],
                velocity=data[:, 4:7],
                acceleration=data[:, 7:10],
                reference_speed=meta["reference_speed"],
                max_acceleration=meta["max_acceleration"],
                max_jerk=meta["max_jerk"],
            )
        except TrajectoryError as exc:
            raise TrajectoryError(f"{p}: {exc}") from None


def validate(tr: Trajectory) -> None:
    """Raise :class:`TrajectoryError` if ``tr`` is malformed; the message names the sample and field.

    Checked: shapes, finite values, at least 2 samples, positive limits, speeds within v_ref,
    accelerations within the limit, and no jumps (each step consistent with the velocities).
    """
    for name in ("timestep", "reference_speed", "max_acceleration", "max_jerk"):
        x = getattr(tr, name)
        if not (isinstance(x, int | float) and np.isfinite(x) and x > 0):
            raise TrajectoryError(f"{name} must be a positive number, got {x!r}")
    arrays = {}
    for name in ("position", "velocity", "acceleration"):
        a = np.asarray(getattr(tr, name), dtype=float)
        if a.ndim != 2 or a.shape[1] != 3:
            raise TrajectoryError(f"{name}: expected shape (n+1, 3), got {a.shape}")
        bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
        if bad.size:
            raise TrajectoryError(f"{name}: sample {int(bad[0])} is not finite")
        arrays[name] = a
        object.__setattr__(tr, name, a)
    n = len(arrays["position"])
    if n < 2:
        raise TrajectoryError(f"needs at least 2 samples, got {n}")
    if any(len(a) != n for a in arrays.values()):
        raise TrajectoryError("position, velocity and acceleration must have the same number of samples")
    speed = np.linalg.norm(arrays["velocity"], axis=1)
    over = np.flatnonzero(speed > tr.reference_speed * 1.001 + 1e-6)
    if over.size:
        k = int(over[0])
        raise TrajectoryError(
            f"sample {k}: speed {speed[k]:.4g} m/s exceeds reference_speed {tr.reference_speed} m/s"
        )
    acc = np.linalg.norm(arrays["acceleration"], axis=1)
    over = np.flatnonzero(acc > tr.max_acceleration * 1.02 + 1e-3)
    if over.size:
        k = int(over[0])
        raise TrajectoryError(
            f"sample {k}: acceleration {acc[k]:.4g} m/s^2 exceeds max_acceleration "
            f"{tr.max_acceleration} m/s^2"
        )
    ts = tr.timestep
    p, v = arrays["position"], arrays["velocity"]
    predicted = p[:-1] + 0.5 * (v[:-1] + v[1:]) * ts
    err = np.linalg.norm(p[1:] - predicted, axis=1)
    tol = 0.25 * tr.reference_speed * ts + 1e-3
    jump = np.flatnonzero(err > tol)
    if jump.size:
        k = int(jump[0])
        raise TrajectoryError(
            f"sample {k + 1}: position jumps {err[k]:.4g} m from what the velocities allow (tolerance "
            f"{tol:.3g} m)"
        )


def _ruckig_rest_to_rest(length: float, v_max: float, a_max: float, j_max: float) -> RuckigTrajectory:
    otg = Ruckig(1)
    inp = InputParameter(1)
    inp.current_position = [0.0]
    inp.current_velocity = [0.0]
    inp.current_acceleration = [0.0]
    inp.target_position = [length]
    inp.target_velocity = [0.0]
    inp.target_acceleration = [0.0]
    inp.max_velocity = [v_max]
    inp.max_acceleration = [a_max]
    inp.max_jerk = [j_max]
    out = RuckigTrajectory(1)
    result = otg.calculate(inp, out)
    if result not in (Result.Working, Result.Finished):
        raise TrajectoryError(f"ruckig could not time a leg of {length:.3f} m: {result}")
    return out


def _leg_geometry(points: FloatArray, s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unit tangent and its derivative along arc length (curvature vector) on one leg."""
    tangent = np.gradient(points, s, axis=0, edge_order=1)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    dtangent = np.gradient(tangent, s, axis=0, edge_order=1)
    return tangent, dtangent


def from_path(
    path: Path,
    *,
    reference_speed: float = 1.0,
    max_acceleration: float = 0.5,
    max_jerk: float = 1.0,
    timestep: float = 0.01,
) -> Trajectory:
    """Time a path: jerk-limited rest-to-rest profiles (ruckig) on each leg between turnarounds.

    Each leg's cruise speed is capped by its tightest corner: ``v <= sqrt(a_lat * r)`` with ``a_lat``
    the lateral share of ``max_acceleration``.

    Args:
        path: geometry, m.
        reference_speed: v_ref, cruise speed, m/s.
        max_acceleration: bound on |a_i|, m/s^2.
        max_jerk: bound on the tangential jerk, m/s^3.
        timestep: t_s, s.
    """
    for name, x in (
        ("reference_speed", reference_speed),
        ("max_acceleration", max_acceleration),
        ("max_jerk", max_jerk),
        ("timestep", timestep),
    ):
        if not (np.isfinite(x) and x > 0):
            raise TrajectoryError(f"{name} must be positive, got {x}")
    a_tan = _SPLIT * max_acceleration
    a_lat = _SPLIT * max_acceleration
    bounds = [0.0, *path.stops, path.length]
    legs = []
    for s0, s1 in zip(bounds[:-1], bounds[1:], strict=True):
        if s1 - s0 < 1e-6:
            continue
        mask = (path.arc_length >= s0 - 1e-9) & (path.arc_length <= s1 + 1e-9)
        s = path.arc_length[mask]
        pts = path.points[mask]
        r_min = float(np.min(path.corner_radius[mask]))
        v_leg = min(reference_speed, float(np.sqrt(a_lat * r_min)) if np.isfinite(r_min) else np.inf)
        tangent, dtangent = _leg_geometry(pts, s)
        legs.append((s0, s, pts, tangent, dtangent, _ruckig_rest_to_rest(s1 - s0, v_leg, a_tan, max_jerk)))
    if not legs:
        raise TrajectoryError("path has zero length")
    durations = np.array([leg[5].duration for leg in legs])
    starts = np.concatenate([[0.0], np.cumsum(durations)])
    total = float(starts[-1])
    n = max(int(np.ceil(total / timestep - 1e-9)), 1)
    times = np.minimum(np.arange(n + 1) * timestep, total)
    pos = np.empty((n + 1, 3))
    vel = np.empty((n + 1, 3))
    acc = np.empty((n + 1, 3))
    which = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(legs) - 1)
    for j, (s0, s, pts, tangent, dtangent, rk) in enumerate(legs):
        idx = np.flatnonzero(which == j)
        for k in idx:
            local = min(max(times[k] - starts[j], 0.0), rk.duration)
            q, qd, qdd = rk.at_time(local)
            sq = s0 + q[0]
            pos[k] = [np.interp(sq, s, pts[:, a]) for a in range(3)]
            t_vec = np.array([np.interp(sq, s, tangent[:, a]) for a in range(3)])
            t_vec /= max(np.linalg.norm(t_vec), 1e-12)
            dt_vec = np.array([np.interp(sq, s, dtangent[:, a]) for a in range(3)])
            vel[k] = t_vec * qd[0]
            acc[k] = t_vec * qdd[0] + dt_vec * qd[0] ** 2
    return Trajectory(
        timestep=timestep,
        position=pos,
        velocity=vel,
        acceleration=acc,
        reference_speed=reference_speed,
        max_acceleration=max_acceleration,
        max_jerk=max_jerk,
    )
