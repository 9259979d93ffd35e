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

import re
from dataclasses import dataclass, field
from pathlib import Path as FsPath

import numpy as np
from numpy.typing import NDArray
from ruckig import InputParameter, Result, Ruckig
from ruckig import Trajectory as RuckigTrajectory

from .errors import ConfigError, TrajectoryError
from .params import ControllerConfig, horizontal_authority, read_text_file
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

    def sample_values(self, index: float) -> list[float]:
        """:meth:`sample` as 9 plain floats (x, y, z, vx, vy, vz, ax, ay, az): the same values."""
        n = len(self.position) - 1
        i = min(max(float(index), 0.0), float(n))
        k = min(int(i), n - 1)
        w = i - k
        a = self._states[k].tolist()
        d = self._slopes[k].tolist()
        return [a[j] + w * d[j] for j in range(9)]

    def position_at(self, index: float) -> tuple[float, float, float]:
        """The position of :meth:`sample` as plain floats, m."""
        n = len(self.position) - 1
        i = min(max(float(index), 0.0), float(n))
        k = min(int(i), n - 1)
        w = i - k
        a, b, c = self._states[k, :3].tolist()
        da, db, dc = self._slopes[k, :3].tolist()
        return a + w * da, b + w * db, c + w * dc

    def arc_length_at(self, index: float) -> float:
        """Path length from the start to a fractional index, m."""
        n = len(self.position) - 1
        i = min(max(float(index), 0.0), float(n))
        k = min(int(i), n - 1)
        a0, a1 = self.arc_length[k : k + 2].tolist()  # the same float64 arithmetic on plain floats
        return a0 + (i - k) * (a1 - a0)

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
        naming the file, the line and the field (cells are echoed shortened). The file must be a
        regular file of at most :data:`MAX_FILE_BYTES`."""
        p = FsPath(path)
        lines = read_text_file(p, "trajectory file", MAX_FILE_BYTES, TrajectoryError).splitlines()
        if not lines or lines[0].strip() != FORMAT_HEADER:
            raise TrajectoryError(f"{p}:1: expected first line '{FORMAT_HEADER}'")
        meta: dict[str, float] = {}
        row = 1
        while row < len(lines) and lines[row].startswith("#"):
            body = lines[row][1:].strip()
            if "=" not in body:
                raise TrajectoryError(f"{p}:{row + 1}: expected 'name = value', got '{_cell(body)}'")
            key, _, value = (x.strip() for x in body.partition("="))
            if key not in HEADER_LIMITS:
                raise TrajectoryError(
                    f"{p}:{row + 1}: unknown header field '{_cell(key)}' (known: {', '.join(HEADER_LIMITS)})"
                )
            if key in meta:
                raise TrajectoryError(f"{p}:{row + 1}: header field '{key}' given twice")
            if len(value) > _MAX_CELL or not _NUMBER.fullmatch(value):
                raise TrajectoryError(f"{p}:{row + 1}: {key} = '{_cell(value)}' is not a number")
            meta[key] = float(value)
            lo, hi = HEADER_LIMITS[key]
            if not lo <= meta[key] <= hi:
                raise TrajectoryError(f"{p}:{row + 1}: {key} = {meta[key]!r}: allowed range is [{lo}, {hi}]")
            row += 1
        for key in HEADER_LIMITS:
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
            nums = []
            for name, c in zip(COLUMNS, cells, strict=True):
                if len(c) > _MAX_CELL or not _NUMBER.fullmatch(c.strip()):
                    raise TrajectoryError(f"{p}:{lineno + 1}: {name} = '{_cell(c)}' is not a number")
                x = float(c)
                if not np.isfinite(x):
                    raise TrajectoryError(f"{p}:{lineno + 1}: {name} is not finite ({x})")
                nums.append(x)
            values.append(nums)
        if len(values) < 2:
            raise TrajectoryError(f"{p}: needs at least 2 samples, got {len(values)}")
        data = np.array(values)
        ts = meta["timestep"]
        expected = np.arange(len(data)) * ts
        # the times must step by t_s to within a thousandth of it (plus the file's 9 digits)
        bad = np.flatnonzero(np.abs(data[:, 0] - expected) > 1e-3 * ts + 1e-8 * np.abs(expected))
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


#: the largest trajectory file read, bytes (a million samples at about 100 bytes each)
MAX_FILE_BYTES = 150_000_000
#: allowed range of each declared value, in the units of :class:`Trajectory`
HEADER_LIMITS: dict[str, tuple[float, float]] = {
    "timestep": (1e-4, 1.0),
    "reference_speed": (1e-3, 10.0),
    "max_acceleration": (1e-3, 30.0),
    "max_jerk": (1e-3, 1000.0),
}
_CELL = 40  # characters of a cell echoed in an error
#: a number as the format writes it: ASCII decimal, optional exponent (and nan/inf, refused later as
#: not finite); Python's float() also takes "1_0" and non-ASCII digits, which the format does not
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:nan|inf|infinity)", re.IGNORECASE)
_MAX_CELL = 40  # characters of a number: a longer cell is not one the format writes (%.9g)


def _cell(text: str) -> str:
    """A cell of the file for an error message: on one line, cut to a few dozen characters."""
    s = " ".join(text.split())
    return s if len(s) <= _CELL else s[: _CELL - 3] + f"... ({len(text)} chars)"


def validate(tr: Trajectory) -> None:
    """Raise :class:`TrajectoryError` if ``tr`` is malformed; the message names the sample and field.

    Checked, each declared limit against the samples themselves, with tolerances that scale with
    the timestep:

    * the declared values are numbers within :data:`HEADER_LIMITS`;
    * shapes (n+1, 3), finite values, at least 2 samples;
    * |v_i| <= v_ref and |a_i| <= a_max (the columns);
    * |v_{i+1} - v_i| / t_s <= a_max (the velocities change no faster than the limit);
    * xi_{i+1} = xi_i + (v_i + v_{i+1}) t_s / 2 to within a_max t_s^2 / 4 + v_ref t_s / 100 (the
      positions agree with the velocities: no jumps, no speed hidden in the positions), and
      |xi_{i+1} - xi_i| / t_s <= v_ref;
    * the positions stay within 1 mm + 1e-4 of the path length of the integrated velocities (no
      slow drift made of steps each under the tolerance).
    """
    for name, (lo, hi) in HEADER_LIMITS.items():
        x = getattr(tr, name)
        if isinstance(x, bool) or not isinstance(x, int | float) or not np.isfinite(x) or x <= 0:
            raise TrajectoryError(f"{name} must be a positive number, got {_cell(repr(x))}")
        if not lo <= x <= hi:
            raise TrajectoryError(f"{name} = {x!r}: allowed range is [{lo}, {hi}]")
    arrays = {}
    for name in ("position", "velocity", "acceleration"):
        try:
            a = np.asarray(getattr(tr, name), dtype=float)
        except (TypeError, ValueError):
            raise TrajectoryError(f"{name}: expected an (n+1, 3) array of numbers") from None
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
    ts, v_ref, a_max = float(tr.timestep), float(tr.reference_speed), float(tr.max_acceleration)
    p, v = arrays["position"], arrays["velocity"]
    speed = np.linalg.norm(v, axis=1)
    _first_over(speed, v_ref * _REL, "speed {x:.4g} m/s exceeds reference_speed " + f"{v_ref} m/s")
    acc = np.linalg.norm(arrays["acceleration"], axis=1)
    _first_over(
        acc, a_max * _REL_ACC, "acceleration {x:.4g} m/s^2 exceeds max_acceleration " + f"{a_max} m/s^2"
    )
    dv = np.linalg.norm(np.diff(v, axis=0), axis=1) / ts
    _first_over(
        dv,
        a_max * _REL_ACC,
        "velocity changes at {x:.4g} m/s^2 from the sample before, over max_acceleration " + f"{a_max} m/s^2",
        offset=1,
    )
    scale = float(np.max(np.abs(p))) + 1.0
    tol = 0.25 * a_max * ts**2 + 0.01 * v_ref * ts + 1e-8 * scale  # the last term: the file's 9 digits
    predicted = p[:-1] + 0.5 * (v[:-1] + v[1:]) * ts
    err = np.linalg.norm(p[1:] - predicted, axis=1)
    _first_over(
        err, tol, "position jumps {x:.4g} m from what the velocities allow " + f"(tolerance {tol:.3g} m)", 1
    )
    # and over the whole trajectory: per-step errors under the tolerance must not add up to a drift
    integrated = np.cumsum(0.5 * (v[:-1] + v[1:]) * ts, axis=0)
    drift = np.linalg.norm(p[1:] - p[0] - integrated, axis=1)
    length = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
    drift_tol = 1e-3 + 1e-4 * length + 1e-8 * scale * np.sqrt(n)
    _first_over(
        drift,
        drift_tol,
        "positions drift {x:.3g} m from the integrated velocities " + f"(tolerance {drift_tol:.3g} m)",
        1,
    )
    moved = np.linalg.norm(np.diff(p, axis=0), axis=1)
    _first_over(
        (moved - 1e-8 * scale) / ts,
        v_ref * _REL,
        "positions move at {x:.4g} m/s from the sample before, over reference_speed " + f"{v_ref} m/s",
        offset=1,
    )


_REL = 1.001  # relative tolerance on the speed bound
_REL_ACC = 1.02  # on the acceleration bound (sampling a jerk-limited profile)


def _first_over(values: FloatArray, bound: float, message: str, offset: int = 0) -> None:
    over = np.flatnonzero(values > bound)
    if over.size:
        k = int(over[0])
        raise TrajectoryError(f"sample {k + offset}: " + message.format(x=float(values[k])))


def check_flyable(trajectory: Trajectory, config: ControllerConfig) -> None:
    """Raise :class:`ConfigError` unless the controller can fly ``trajectory`` within its limits:
    the same timestep, a reference speed no higher than the configuration's (the time multiplier
    of eq. (3) scales the trajectory's velocities by v_f / v_ref, so a faster trajectory would be
    flown faster than ``max_speed``), and a feedforward acceleration at ``max_speed`` within what
    the vehicle can give."""
    sp = config.speed
    if abs(trajectory.timestep - config.timestep) > 1e-9:
        raise ConfigError(
            f"trajectory timestep {trajectory.timestep} s differs from the control timestep "
            f"{config.timestep} s",
            field="timestep",
        )
    if trajectory.reference_speed > sp.reference_speed * (1.0 + 1e-9):
        fastest = sp.max_speed * trajectory.reference_speed / sp.reference_speed
        raise ConfigError(
            f"trajectory reference_speed {trajectory.reference_speed} m/s is above speed.reference_speed "
            f"{sp.reference_speed} m/s: it would be flown at up to {fastest:.3g} m/s, over speed.max_speed "
            f"{sp.max_speed} m/s (re-time the trajectory or raise speed.reference_speed)",
            field="speed.reference_speed",
        )
    authority, bound = horizontal_authority(config.guidance, config.vehicle)
    feedforward = trajectory.max_acceleration * (sp.max_speed / sp.reference_speed) ** 2
    if feedforward > authority:
        raise ConfigError(
            f"trajectory max_acceleration {trajectory.max_acceleration} m/s^2 becomes {feedforward:.3g} m/s^2 "
            f"at speed.max_speed {sp.max_speed} m/s, more than {bound} allows ({authority:.3g} m/s^2)",
            field="speed.max_speed",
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
