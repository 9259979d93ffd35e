"""Bad input at scale: malformed trajectories, configurations, control-step inputs, mission logs,
perception calls and command lines, seeded, and what came out of each, counted.

Every entry point has a contract (see ``docs/robustness.md``): it accepts valid input, refuses
invalid input with its documented error, and never raises anything else, never hangs and never
commands a non-finite value. This script counts, per entry point, the cases tried, the valid ones
accepted, the invalid ones refused cleanly, and the violations: *invalid accepted*, *undocumented
raises* (tracebacks), *hangs*, *non-finite commands*. The suite runs the same generators with
small counts (``tests/robustness``); this runs them at scale::

    python -m benchmarks.fuzz                     # the full counts (several minutes)
    python -m benchmarks.fuzz --quick             # a tenth
    python -m benchmarks.fuzz --only steps,cli    # some entry points

It prints a table and writes ``OUT/fuzz.json`` and ``OUT/fuzz.md`` (``--out``, default ``runs/benchmarks``).
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

# ------------------------------------------------------------------------------------ control step


def _bad_state(rng: random.Random, t: float, pos: np.ndarray) -> tuple[Any, str]:
    """A state with one thing wrong, and what."""
    from mpc_teleop.state import VehicleState

    kind = rng.choice(
        [
            "nan_position",
            "inf_velocity",
            "huge_velocity",
            "short_position",
            "string_yaw",
            "nan_yaw",
            "none_velocity",
            "healthy_string",
            "nan_time",
            "inf_time",
            "back_time",
            "not_a_state",
            "raising_property",
            "nan_healthy_true",
        ]
    )
    ok: dict[str, Any] = dict(time=t, position=pos.copy(), velocity=np.array([1.0, 0.0, 0.0]))
    if kind == "nan_position" or kind == "nan_healthy_true":
        ok["position"] = np.array([np.nan, 0.0, 2.0])
        return VehicleState(**ok, healthy=True), kind
    if kind == "inf_velocity":
        ok["velocity"] = np.array([np.inf, 0.0, 0.0])
    elif kind == "huge_velocity":
        ok["velocity"] = np.array([1e155, 0.0, 0.0])
    elif kind == "short_position":
        ok["position"] = [0.0, 1.0]
    elif kind == "string_yaw":
        return VehicleState(**ok, yaw="north"), kind  # type: ignore[arg-type]
    elif kind == "nan_yaw":
        return VehicleState(**ok, yaw=float("nan")), kind
    elif kind == "none_velocity":
        ok["velocity"] = None
    elif kind == "healthy_string":
        return VehicleState(**ok, healthy="yes"), kind  # type: ignore[arg-type]
    elif kind == "nan_time":
        ok["time"] = float("nan")
    elif kind == "inf_time":
        ok["time"] = rng.choice([math.inf, -math.inf])
    elif kind == "back_time":
        ok["time"] = t - rng.uniform(1.0, 100.0)
    elif kind == "not_a_state":
        return rng.choice([None, 5, "state", (1, 2, 3), {"time": t}]), kind
    elif kind == "raising_property":
        state = VehicleState(t, pos.copy(), np.zeros(3))
        object.__setattr__(state, "__class__", _raising_state_class())
        return state, kind
    return VehicleState(**ok), kind


@functools.cache
def _raising_state_class() -> type:
    """A VehicleState whose ``position`` raises when read (a driver's property failing)."""
    from mpc_teleop.state import VehicleState

    class Raising(VehicleState):
        @property
        def position(self) -> Any:
            raise RuntimeError("sensor gone")

    return Raising


class _Field:
    """A distance field with a chosen stamp and answer (may be anything)."""

    def __init__(self, stamp: Any, answer: Callable[[int], Any] | None, raise_stamp: bool = False) -> None:
        self._stamp = stamp
        self.answer = answer
        self.raise_stamp = raise_stamp

    @property
    def stamp(self) -> Any:
        if self.raise_stamp:
            raise RuntimeError("stamp unavailable")
        return self._stamp

    def query(self, points: Any) -> Any:
        n = len(np.atleast_2d(points))
        if self.answer is None:
            return np.full(n, np.inf), np.full((n, 3), np.nan)
        return self.answer(n)


def _bad_field(rng: random.Random, t: float) -> tuple[Any, str]:
    kind = rng.choice(
        [
            "stamp_none",
            "stamp_nan",
            "stamp_minus_inf",
            "stamp_string",
            "stamp_raises",
            "stamp_future",
            "stamp_old",
            "zero_nan_nearest",
            "all_nan",
            "negative",
            "wrong_shape",
            "answer_none",
            "query_raises",
            "not_a_field",
        ]
    )
    if kind == "stamp_none":
        return _Field(None, None), kind
    if kind == "stamp_nan":
        return _Field(float("nan"), None), kind
    if kind == "stamp_minus_inf":
        return _Field(-math.inf, None), kind
    if kind == "stamp_string":
        return _Field("now", None), kind
    if kind == "stamp_raises":
        return _Field(t, None, raise_stamp=True), kind
    if kind == "stamp_future":
        return _Field(t + rng.uniform(10.0, 1e9), None), kind
    if kind == "stamp_old":
        return _Field(t - rng.uniform(5.0, 1e6), None), kind
    if kind == "zero_nan_nearest":
        return _Field(t, lambda n: (np.zeros(n), np.full((n, 3), np.nan))), kind
    if kind == "all_nan":
        return _Field(t, lambda n: (np.full(n, np.nan), np.full((n, 3), np.nan))), kind
    if kind == "negative":
        return _Field(t, lambda n: (np.full(n, -0.5), np.zeros((n, 3)))), kind
    if kind == "wrong_shape":
        return _Field(t, lambda n: (np.zeros(max(n - 1, 0)), np.zeros((n, 2)))), kind
    if kind == "answer_none":
        return _Field(t, lambda n: None), kind
    if kind == "query_raises":

        def boom(n: int) -> Any:
            raise MemoryError("map too large")

        return _Field(t, boom), kind
    return rng.choice([None, 3.0, "map", object()]), kind


def _bad_operator(rng: random.Random) -> Any:
    from mpc_teleop.operator import OperatorInput

    return rng.choice(
        [
            OperatorInput(float("nan"), 0.0),
            OperatorInput(math.inf, -math.inf),
            OperatorInput(1e300, 1e300),
            OperatorInput(True, 0.0),
            OperatorInput(0.5, 0.0, "sideways"),  # type: ignore[arg-type]
            None,
            "fast",
        ]
    )


def fuzz_steps(law: str, steps: int, seed: int, trajectory: Any = None) -> dict[str, Any]:
    """``steps`` control steps, about half with one malformed input (state, clock, map stamp, map
    answer) and some with a malformed operator input, the others clean; counts raises, non-finite
    commands, and malformed steps flown "free"."""
    from mpc_teleop.controller import Controller
    from mpc_teleop.field import EmptyField
    from mpc_teleop.operator import OperatorInput, YawMode
    from mpc_teleop.params import ControllerConfig
    from mpc_teleop.path import polyline
    from mpc_teleop.state import VehicleState
    from mpc_teleop.trajectory import from_path

    rng = random.Random(seed)
    if trajectory is None:
        trajectory = from_path(
            polyline([[0.0, 0.0, 2.0], [30.0, 0.0, 2.0], [30.0, 20.0, 2.0]], corner_radius=2.0)
        )
    controller = Controller(trajectory, ControllerConfig(law=law))
    counts: Counter[str] = Counter()
    kinds: Counter[str] = Counter()
    t = 0.0
    pos = trajectory.position[0].copy()
    controller.reset(VehicleState(0.0, pos.copy(), np.zeros(3)))
    examples: list[str] = []
    for k in range(steps):
        t += 0.01
        if k % 3000 == 2999:  # a new tele-operation now and then
            controller.reset(VehicleState(t, trajectory.position[0].copy(), np.zeros(3)))
            pos = trajectory.position[0].copy()
        ref = trajectory.sample(controller.index)[0]
        pos = ref + rng.gauss(0.0, 0.05)
        clean_state = VehicleState(
            t, pos, np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), 0.0]), yaw=rng.uniform(-3, 3)
        )
        mode = rng.choice([YawMode.ABSOLUTE, YawMode.RELATIVE])
        op: Any = OperatorInput(rng.uniform(-1.2, 1.2), rng.uniform(-0.6, 0.6), mode)
        state: Any = clean_state
        field: Any = EmptyField()
        now: Any = None
        bad = None
        roll = rng.random()
        if roll < 0.2:
            state, bad = _bad_state(rng, t, pos)
        elif roll < 0.4:
            field, bad = _bad_field(rng, t)
        elif roll < 0.45 and k % 3000 not in (0, 2999):  # (a clock going back is seen after a first step)
            now = rng.choice([float("nan"), math.inf, "now", t - 50.0])
            bad = "bad_now"
        elif roll < 0.5:
            op = _bad_operator(rng)
            kinds["operator"] += 1
        if bad == "back_time" and k % 3000 in (0, 2999):
            bad = None  # the first step of a tele-operation may start at any time
        if bad:
            kinds[bad] += 1
        try:
            out = controller.step(state, op, field, now)
        except Exception as exc:  # the contract: never
            counts["raises"] += 1
            if len(examples) < 5:
                examples.append(f"{bad}: {type(exc).__name__}: {exc}")
            continue
        c = out.command
        finite = all(math.isfinite(float(x)) for x in (c.thrust, c.roll, c.pitch, c.yaw_rate)) and bool(
            np.all(np.isfinite(np.asarray(c.acceleration, dtype=float)))
        )
        if not finite:
            counts["non_finite_commands"] += 1
            if len(examples) < 5:
                examples.append(f"{bad}: non-finite command {c}")
        if bad and bad not in ("stamp_old",) and str(out.diagnostics.status) == "free":
            counts["bad_input_flown_free"] += 1
            if len(examples) < 5:
                examples.append(f"{bad}: flown free")
        if bad == "stamp_old" and str(out.diagnostics.status) == "free":
            counts["bad_input_flown_free"] += 1
        counts["bad_steps" if bad else "clean_steps"] += 1
    return {
        "law": law,
        "steps": steps,
        "bad_steps": counts["bad_steps"],
        "clean_steps": counts["clean_steps"],
        "raises": counts["raises"],
        "non_finite_commands": counts["non_finite_commands"],
        "bad_input_flown_free": counts["bad_input_flown_free"],
        "kinds": dict(kinds),
        "examples": examples,
    }


# ------------------------------------------------------------------------------------ trajectories


def _trajectory_text(tr: Any) -> list[str]:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "t.csv"
        tr.save(p)
        return p.read_text().splitlines()


def _rows(lines: list[str]) -> tuple[list[str], np.ndarray]:
    head = lines[:6]
    data = np.array([[float(c) for c in line.split(",")] for line in lines[6:] if line.strip()])
    return head, data


def _join(head: list[str], data: np.ndarray) -> str:
    return "\n".join(head + [",".join(f"{x:.9g}" for x in row) for row in data]) + "\n"


def _header(head: list[str], key: str, value: str) -> list[str]:
    return [f"# {key} = {value}" if line.startswith(f"# {key} =") else line for line in head]


def _mutate_trajectory(rng: random.Random, lines: list[str]) -> tuple[bytes, bool, str]:
    """A mutated trajectory file: (content, valid, what)."""
    head, data = _rows(lines)
    n = len(data)
    ts = float(head[1].split("=")[1])
    k = rng.randrange(5, n - 5)
    kind = rng.choice(
        [
            "velocity_step",
            "hidden_speed",
            "position_jump",
            "drift",
            "tiny_timestep",
            "huge_limit",
            "zero_limit",
            "huge_cell",
            "non_finite",
            "not_a_number",
            "columns",
            "first_line",
            "time_skew",
            "duplicate_header",
            "unknown_header",
            "speed_over",
            "acceleration_over",
            "one_sample",
            "garbage",
            "empty",
            "valid_identity",
            "valid_crlf",
            "valid_translated",
            "valid_reversed",
            "valid_blank_lines",
        ]
    )
    d = data.copy()
    if kind == "velocity_step":
        d[k:, 4] += rng.choice([-1, 1]) * rng.uniform(0.05, 0.5)
        return _join(head, d).encode(), False, kind
    if kind == "hidden_speed":
        v = float(head[2].split("=")[1])
        step = v * ts * rng.uniform(1.05, 20.0)
        d[:, 1] = np.arange(n) * step
        d[:, 2:4] = d[0, 2:4]
        d[:, 4:10] = 0.0
        return _join(head, d).encode(), False, kind
    if kind == "position_jump":
        d[k:, 1 + rng.randrange(3)] += rng.choice([-1, 1]) * rng.uniform(0.01, 2.0)
        return _join(head, d).encode(), False, kind
    if kind == "drift":
        d[:, 2] += np.linspace(0.0, rng.uniform(0.05, 1.0), n)
        return _join(head, d).encode(), False, kind
    if kind == "tiny_timestep":
        h = _header(head, "timestep", rng.choice(["1e-12", "0", "-0.01", "1e-5"]))
        d[:, 0] = 0.0
        return _join(h, d).encode(), False, kind
    if kind == "huge_limit":
        key = rng.choice(["reference_speed", "max_acceleration", "max_jerk", "timestep"])
        return _join(_header(head, key, rng.choice(["1e6", "1e300", "inf", "5000"])), d).encode(), False, kind
    if kind == "zero_limit":
        key = rng.choice(["reference_speed", "max_acceleration", "max_jerk"])
        return _join(_header(head, key, rng.choice(["0", "-1", "nan", "-inf"])), d).encode(), False, kind
    if kind == "huge_cell":
        text = _join(head, d).splitlines()
        text[6 + k] = text[6 + k].replace(",", "," + "9" * rng.choice([10_000, 5_000_000]) + "x", 1)
        return ("\n".join(text) + "\n").encode(), False, kind
    if kind == "non_finite":
        d[k, 1 + rng.randrange(9)] = rng.choice([np.nan, np.inf, -np.inf])
        return _join(head, d).encode(), False, kind
    if kind == "not_a_number":
        text = _join(head, d).splitlines()
        cells = text[6 + k].split(",")
        cells[rng.randrange(10)] = rng.choice(["x", "", "1,0", "0x10", "１"])
        text[6 + k] = ",".join(cells)
        return ("\n".join(text) + "\n").encode(), False, kind
    if kind == "columns":
        text = _join(head, d).splitlines()
        text[6 + k] = ",".join(text[6 + k].split(",")[: rng.randrange(1, 10)])
        return ("\n".join(text) + "\n").encode(), False, kind
    if kind == "first_line":
        return _join(["# another format", *head[1:]], d).encode(), False, kind
    if kind == "time_skew":
        d[k, 0] += ts * rng.uniform(0.01, 5.0)
        return _join(head, d).encode(), False, kind
    if kind == "duplicate_header":
        return _join([*head[:2], head[1], *head[2:]], d).encode(), False, kind
    if kind == "unknown_header":
        return _join([*head[:2], "# speed = 3", *head[2:]], d).encode(), False, kind
    if kind == "speed_over":
        v = float(head[2].split("=")[1])
        d[k, 4:7] = np.array([1.0, 0.0, 0.0]) * v * rng.uniform(1.05, 5.0)
        return _join(head, d).encode(), False, kind
    if kind == "acceleration_over":
        a = float(head[3].split("=")[1])
        d[k, 7:10] = np.array([0.0, 0.0, 1.0]) * a * rng.uniform(1.1, 100.0)
        return _join(head, d).encode(), False, kind
    if kind == "one_sample":
        return _join(head, d[:1]).encode(), False, kind
    if kind == "garbage":
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 4000))), False, kind
    if kind == "empty":
        return b"", False, kind
    if kind == "valid_identity":
        return _join(head, d).encode(), True, kind
    if kind == "valid_crlf":
        return _join(head, d).replace("\n", "\r\n").encode(), True, kind
    if kind == "valid_translated":
        d[:, 1:4] += np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(0, 5)])
        return _join(head, d).encode(), True, kind
    if kind == "valid_reversed":
        r = d[::-1].copy()
        r[:, 0] = d[:, 0]
        r[:, 4:7] *= -1.0
        return _join(head, r).encode(), True, kind
    return (_join(head, d) + "\n\n\n").encode(), True, kind


def fuzz_trajectories(count: int, seed: int) -> dict[str, Any]:
    """``count`` mutated trajectory files through ``Trajectory.load``."""
    from mpc_teleop.errors import TrajectoryError
    from mpc_teleop.path import polyline
    from mpc_teleop.trajectory import Trajectory, from_path

    rng = random.Random(seed)
    bases = [
        _trajectory_text(from_path(polyline([[0, 0, 2], [6, 0, 2]], corner_radius=1.0))),
        _trajectory_text(
            from_path(polyline([[0, 0, 2], [4, 0, 2], [4, 4, 3]], corner_radius=1.0), timestep=0.02)
        ),
        _trajectory_text(from_path(polyline([[0, 0, 1], [3, 0, 1]], corner_radius=1.0), reference_speed=0.5)),
    ]
    cases = (_mutate_trajectory(rng, rng.choice(bases)) for _ in range(count))
    return _fuzz_files("Trajectory.load", cases, "t.csv", Trajectory.load, TrajectoryError)



def _fuzz_files(
    entry: str, cases: Any, name: str, load: Any, error: type[Exception]
) -> dict[str, Any]:
    """Each ``(content, valid, kind)`` case written to a file and loaded: counts of the oracle's
    disagreements, undocumented raises and error messages over one line or 300 characters."""
    c: Counter[str] = Counter()
    examples: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / name
        for content, valid, kind in cases:
            path.write_bytes(content)
            c["cases"] += 1
            c["valid" if valid else "invalid"] += 1
            try:
                load(path)
                ok = True
            except error as exc:
                ok = False
                if len(str(exc)) > 300 or "\n" in str(exc):
                    c["long_messages"] += 1
            except Exception as exc:
                c["raises"] += 1
                if len(examples) < 5:
                    examples.append(f"{kind}: {type(exc).__name__}: {str(exc)[:100]}")
                continue
            if ok != valid:
                c["invalid_accepted" if ok else "valid_refused"] += 1
                if len(examples) < 5:
                    examples.append(f"{kind}: {'accepted' if ok else 'refused'}")
    return {"entry": entry, **_counts(c), "examples": examples}

def _counts(c: Counter[str]) -> dict[str, int]:
    keys = (
        "cases",
        "valid",
        "invalid",
        "invalid_accepted",
        "valid_refused",
        "raises",
        "hangs",
        "long_messages",
    )
    return {k: c[k] for k in keys}


# ---------------------------------------------------------------------------------- configurations


_VALID_CHANGES = [
    ("speed", "max_speed", "0.8"),
    ("speed", "filter_alpha", "0.9"),
    ("avoidance", "desired_distance", "1.5"),
    ("avoidance", "literal_eq16", "true"),
    ("guidance", "max_tilt", "0.5"),
    ("yaw", "gain", "2.0"),
    ("vehicle", "mass", "2.0"),
    ("mpc", "horizon", "30"),
    ("mpc", "polish", "false"),
    ("mpc", "max_acceleration", "1.0"),
]

_INVALID_VALUES = [
    ("speed", "max_speed", "-1"),
    ("speed", "max_speed", "nan"),
    ("speed", "max_speed", "inf"),
    ("speed", "max_speed", "true"),
    ("speed", "max_speed", '"fast"'),
    ("speed", "filter_alpha", "1.5"),
    ("avoidance", "literal_eq16", '"false"'),
    ("avoidance", "literal_eq16", "0"),
    ("avoidance", "safety_distance", "-1"),
    ("avoidance", "scan_spacing", "1.0"),
    ("avoidance", "braking_acceleration", "1e400"),
    ("guidance", "max_tilt", "0.02"),
    ("guidance", "kd_xy", "400"),
    ("vehicle", "mass", "0.1"),
    ("vehicle", "mass", "9" * 400),
    ("vehicle", "max_thrust", "10"),
    ("vehicle", "radius", "0.7"),
    ("yaw", "gain", "[1, 2]"),
    ("yaw", "max_rate", "{a = 1}"),
    ("mpc", "horizon", "-3"),
    ("mpc", "horizon", "2.5"),
    ("mpc", "horizon", "3"),
    ("mpc", "polish", "1"),
    ("mpc", "solver", '"' + "x" * 5000 + '"'),
    ("mpc", "interval", "0.001"),
]


def _config_case(rng: random.Random) -> tuple[bytes, bool, str]:
    kind = rng.choice(["valid", "value", "value", "value", "unknown_key", "structure", "syntax", "bytes"])
    law = rng.choice(["analytic", "mpc"])
    if kind == "valid":
        picks = rng.sample(_VALID_CHANGES, rng.randrange(1, 4))
        return _toml(law, picks).encode(), True, "valid"
    if kind == "value":
        bad = rng.choice(_INVALID_VALUES)
        picks = [*rng.sample(_VALID_CHANGES, rng.randrange(0, 3)), bad]
        picks = [p for p in picks if p[:2] != bad[:2]] + [bad]
        # the horizon's length is checked against the stop only when the MPC is the law
        valid = law == "analytic" and (bad[1], bad[2]) in (("horizon", "3"), ("interval", "0.001"))
        return _toml(law, picks).encode(), valid, f"{law} {bad[0]}.{bad[1]}={bad[2][:12]}"
    if kind == "unknown_key":
        section, name, value = rng.choice(_VALID_CHANGES)
        typo = name[:-1] + rng.choice("xyz") if rng.random() < 0.7 else name + "s"
        return _toml(law, [(section, typo, value)]).encode(), False, "unknown_key"
    if kind == "structure":
        text = rng.choice(
            [
                f'law = "{law}"\nmpc = 5\n',
                'law = "mcp"\n',
                "law = 3\n",
                "[nonsense]\nx = 1\n",
                "speed = [1, 2]\n",
                "x = " + "[" * 5000 + "]" * 5000 + "\n",
                f'law = "{law}"\n[avoidance]\ndesired_distance = 0.2\nsafety_distance = 0.1\n',
                f'law = "{law}"\n[avoidance]\ndesired_distance = 0.4\nscan_spacing = 1.0\nsafety_distance = 0.35\n',
                "timestep = 0.0\n",
                "timestep = -0.01\n",
            ]
        )
        return text.encode(), False, "structure"
    if kind == "syntax":
        return (
            rng.choice(
                [b"[speed\n", b"a = = 1\n", b'law = "mpc\n', b"[speed]\nmax_speed = 1\nmax_speed = 2\n"]
            ),
            False,
            "syntax",
        )
    return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 2000))), False, "bytes"


def _toml(law: str, picks: list[tuple[str, str, str]]) -> str:
    sections: dict[str, list[str]] = {}
    for section, name, value in picks:
        sections.setdefault(section, []).append(f"{name} = {value}")
    return f'law = "{law}"\n' + "".join(f"[{s}]\n" + "\n".join(rows) + "\n" for s, rows in sections.items())


def fuzz_configs(count: int, seed: int) -> dict[str, Any]:
    """``count`` generated configuration files through ``ControllerConfig.from_toml``."""
    from mpc_teleop.errors import ConfigError
    from mpc_teleop.params import ControllerConfig

    rng = random.Random(seed)
    cases = (_config_case(rng) for _ in range(count))
    return _fuzz_files("ControllerConfig.from_toml", cases, "c.toml", ControllerConfig.from_toml, ConfigError)


# -------------------------------------------------------------------------------- logs and replay


class _Timeout(Exception):
    pass


def _alarm(_signum: int, _frame: object) -> None:
    raise _Timeout


def _with_timeout(seconds: float, fn: Callable[[], Any]) -> tuple[str, Any]:
    """("ok", value), ("raised", exc) or ("hang", None); a hang is cut by SIGALRM (main thread)."""
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        return "ok", fn()
    except _Timeout:
        return "hang", None
    except Exception as exc:
        return "raised", exc
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


def _records(path: Path) -> list[tuple[str, int, dict[str, Any]]]:
    from mcap.reader import make_reader

    out = []
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.message_encoding == "json":
                out.append((channel.topic, message.log_time, json.loads(message.data)))
    return out


def _write_log(path: Path, records: list[tuple[str, int, Any]]) -> None:
    from mcap.writer import Writer

    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema(name="any", encoding="jsonschema", data=b"{}")
        channels: dict[str, int] = {}
        for topic, t, msg in records:
            if topic not in channels:
                channels[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=schema)
            w.add_message(channels[topic], log_time=t, data=json.dumps(msg).encode(), publish_time=t)
        w.finish()


def _semantic_mutation(rng: random.Random, records: list[tuple[str, int, Any]]) -> tuple[list[Any], str]:
    recs = [(topic, t, json.loads(json.dumps(m))) for topic, t, m in records]
    mission = next(i for i, r in enumerate(recs) if r[0] == "/mission")
    m = recs[mission][2]
    kind = rng.choice(
        [
            "mission_list",
            "duration_huge",
            "duration_negative",
            "duration_string",
            "seed_string",
            "seed_huge",
            "config_bad",
            "config_list",
            "scenario_number",
            "options_list",
            "trajectory_bad",
            "trajectory_short",
            "operator_missing_keys",
            "operator_strings",
            "operator_times",
            "no_mission",
            "no_operator",
        ]
    )
    if kind == "mission_list":
        recs[mission] = ("/mission", recs[mission][1], [m])
    elif kind == "duration_huge":
        m["duration"] = rng.choice([1e300, 1e9, 10**400 if False else 1e308])
    elif kind == "duration_negative":
        m["duration"] = rng.choice([-5.0, 0.0, 0.001])
    elif kind == "duration_string":
        m["duration"] = "long"
    elif kind == "seed_string":
        m["seed"] = rng.choice(["x", 1.5, -1, [1]])
    elif kind == "seed_huge":
        m["seed"] = 2**70
    elif kind == "config_bad":
        m["config"] = {"avoidance": {"safety_distance": -1}, "mpc": {"horizonn": 3}}
    elif kind == "config_list":
        m["config"] = [1, 2]
    elif kind == "scenario_number":
        m["scenario"] = 5
    elif kind == "options_list":
        m["options"] = ["map"]
    elif kind == "trajectory_bad" or kind == "trajectory_short":
        i = next((i for i, r in enumerate(recs) if r[0] == "/trajectory"), None)
        if i is not None:
            tr = recs[i][2]
            if kind == "trajectory_bad":
                tr["reference_speed"] = rng.choice(["fast", None, 1e6, [1]])
            else:
                tr["position"] = tr["position"][:1]
    elif kind.startswith("operator"):
        for j, r in enumerate(recs):
            if r[0] == "/operator":
                if kind == "operator_missing_keys":
                    recs[j] = (r[0], r[1], {})
                elif kind == "operator_strings":
                    recs[j] = (
                        r[0],
                        r[1],
                        {"t": r[2].get("t"), "speed": "fast", "yaw_rate": [1], "yaw_mode": 3},
                    )
                else:
                    recs[j] = (r[0], r[1], {**r[2], "t": rng.choice([None, "x", float("nan"), -1e300])})
    elif kind == "no_mission":
        recs = [r for r in recs if r[0] != "/mission"]
    else:
        recs = [r for r in recs if r[0] != "/operator"]
    return recs, kind


def fuzz_logs(count: int, seed: int, replays: int) -> dict[str, Any]:
    """``count`` corrupted mission logs through ``read_log`` (bytes cut, flipped, zeroed, appended;
    whole files of garbage), and ``replays`` logs with malformed records through ``replay``."""
    from hardware.commands.replay import replay
    from hardware.logs import LogError, read_log
    from mpc_teleop.errors import MpcTeleopError

    rng = random.Random(seed)
    c: Counter[str] = Counter()
    examples: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "hardware",
                "sim",
                "wall",
                "--law",
                "analytic",
                "--duration",
                "1.5",
                "--no-plots",
                "--quiet",
                "--out",
                str(run),
            ],
            capture_output=True,
            text=True,
            timeout=600,
        )
        if done.returncode != 0:
            raise RuntimeError(f"could not fly the mission to corrupt: {done.stderr[-300:]}")
        original = (run / "mission.mcap").read_bytes()
        records = _records(run / "mission.mcap")
        path = Path(tmp) / "bad.mcap"
        for _ in range(count):
            data = bytearray(original)
            kind = rng.choice(["truncate", "flip", "zero", "append", "garbage", "tiny", "empty", "swap"])
            if kind == "truncate":
                data = data[: rng.randrange(0, len(data))]
            elif kind == "flip":
                for _ in range(rng.randrange(1, 50)):
                    data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
            elif kind == "zero":
                a = rng.randrange(len(data))
                data[a : a + rng.randrange(1, 4096)] = bytes(min(len(data) - a, 4096))[
                    : len(data[a : a + 4096])
                ]
            elif kind == "append":
                data += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 2000)))
            elif kind == "garbage":
                data = bytearray(rng.randrange(256) for _ in range(rng.randrange(1, 20000)))
            elif kind == "tiny":
                data = data[: rng.randrange(1, 16)]
            elif kind == "empty":
                data = bytearray()
            else:
                a, b = sorted(rng.randrange(len(data)) for _ in range(2))
                data = data[:a] + data[b:] + data[a:b]
            path.write_bytes(bytes(data))
            c["cases"] += 1
            c["invalid"] += 1
            outcome, value = _with_timeout(30.0, lambda: read_log(path))
            if outcome == "hang":
                c["hangs"] += 1
            elif outcome == "raised" and not isinstance(value, LogError):
                c["raises"] += 1
                if len(examples) < 5:
                    examples.append(f"read_log {kind}: {type(value).__name__}: {str(value)[:100]}")
            elif outcome == "ok":  # read: the rebuilt trajectory and operator must come out or raise LogError
                for fn in (value.rebuild_trajectory, value.operator_source):
                    o2, v2 = _with_timeout(30.0, fn)
                    if o2 == "raised" and not isinstance(v2, MpcTeleopError):
                        c["raises"] += 1
                        if len(examples) < 5:
                            examples.append(f"{fn.__name__} {kind}: {type(v2).__name__}: {v2}")
        for _ in range(replays):
            recs, kind = _semantic_mutation(rng, records)
            _write_log(path, recs)
            c["cases"] += 1
            c["invalid"] += 1
            outcome, value = _with_timeout(120.0, lambda: replay(path, "analytic"))
            if outcome == "hang":
                c["hangs"] += 1
                if len(examples) < 5:
                    examples.append(f"replay {kind}: hang")
            elif outcome == "raised" and not isinstance(value, MpcTeleopError):
                c["raises"] += 1
                if len(examples) < 5:
                    examples.append(f"replay {kind}: {type(value).__name__}: {str(value)[:100]}")
            elif outcome == "ok" and kind not in ("operator_missing_keys", "operator_strings"):
                # missing or non-numeric operator values replay as the zero input: the only
                # malformed records a replay may fly through
                c["invalid_accepted"] += 1
                if len(examples) < 5:
                    examples.append(f"replay {kind}: accepted")
    return {"entry": "read_log / replay", **_counts(c), "examples": examples}


# ---------------------------------------------------------------------------------------- the CLI


def cli_cases(tmp: Path) -> list[tuple[str, list[str]]]:
    """Wrong arguments for every subcommand: each option of a checked type with values out of its
    range or of the wrong kind, each file argument given a directory, a FIFO, a missing path or a
    path under a regular file, plus unknown options, bad choices and missing required arguments."""
    import argparse as ap

    from hardware.cli import build_parser

    plain = tmp / "plain.txt"
    plain.write_text("not what is expected\n")
    fifo = tmp / "fifo"
    if not fifo.exists():
        os.mkfifo(fifo)
    bad_numbers = ["-5", "nan", "inf", "1e999", "abc", "", "0x10"]
    bad_paths = [str(tmp), str(fifo), str(tmp / "missing" / "x"), str(plain / "under")]
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, ap._SubParsersAction))
    required_base = {
        "fly": ["--trajectory", "scenario:wall"],
        "replay": [str(plain), "--law", "analytic"],
        "sim": ["wall"],
        "trajectory": ["check", str(plain)],
    }
    cases: list[tuple[str, list[str]]] = []
    for name, p in sub.choices.items():
        base = required_base.get(name, [])
        cases.append((name, [name, *base, "--no-such-option"]))
        cases.append((name, [name, "--help-me"]))
        for action in p._actions:
            if not action.option_strings or action.nargs == 0:
                continue
            opt = action.option_strings[-1]
            kind = getattr(action.type, "__name__", "")
            if kind in ("number", "integer", "duration"):
                cases += [(name, [name, *base, opt, v]) for v in bad_numbers]
            elif kind == "input_file":
                cases += [(name, [name, *base, opt, v]) for v in bad_paths]
            elif opt == "--out":  # an output directory: a FIFO, a file, a path under a file
                cases += [
                    (name, [name, *base, opt, v]) for v in (str(fifo), str(plain), str(plain / "under"))
                ]
            elif opt == "--log":  # an output file: a directory, a FIFO, a path under a file
                cases += [(name, [name, *base, opt, v]) for v in (str(tmp), str(fifo), str(plain / "under"))]
            elif action.choices:
                cases.append((name, [name, *base, opt, "no-such-choice"]))
    cases += [
        ("sim", ["sim"]),
        ("sim", ["sim", "nowhere"]),
        ("sim", ["sim", "wall", "--law", "fuzzy"]),
        ("sim", ["sim", "wall", "--duration", "0.001"]),
        ("fly", ["fly"]),
        ("fly", ["fly", "--trajectory", str(plain), "--map", "scenario:wall"]),
        ("fly", ["fly", "--trajectory", "scenario:nowhere"]),
        ("joystick", ["joystick", "--keyboard", "--duration", "0.2"]),
        ("replay", ["replay"]),
        ("trajectory", ["trajectory", "check", str(tmp)]),
        ("trajectory", ["trajectory", "check", str(fifo)]),
        ("trajectory", ["trajectory", "export", "wall", str(tmp)]),
        ("trajectory", ["trajectory", "export", "nowhere", str(tmp / "t.csv")]),
        ("trajectory", ["trajectory", "nothing"]),
        ("", ["no-such-command"]),
        ("", []),
    ]
    return cases


def fuzz_cli(seed: int, limit: int | None = None, timeout: float = 60.0, workers: int = 2) -> dict[str, Any]:
    """Every case of :func:`cli_cases` as a real process: exit status 2, one line on stderr of at
    most 300 characters, no traceback, within ``timeout``."""
    rng = random.Random(seed)
    c: Counter[str] = Counter()
    per_command: Counter[str] = Counter()
    examples: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        cases = cli_cases(Path(tmp))
        if limit is not None and limit < len(cases):
            cases = rng.sample(cases, limit)
        env = {**os.environ, "MPC_TELEOP_REPORT_DIR": str(Path(tmp) / "reports")}

        def run(argv: list[str]) -> tuple[list[str], subprocess.CompletedProcess[str] | None]:
            try:
                done = subprocess.run(
                    [sys.executable, "-m", "hardware", *argv],
                    capture_output=True,
                    text=True,
                    timeout=timeout,
                    stdin=subprocess.DEVNULL,
                    env=env,
                )
            except subprocess.TimeoutExpired:
                return argv, None
            return argv, done

        from concurrent.futures import ThreadPoolExecutor

        for command, _ in cases:
            c["cases"] += 1
            c["invalid"] += 1
            per_command[command or "(none)"] += 1
        with ThreadPoolExecutor(max_workers=workers) as pool:
            for argv, done in pool.map(run, [argv for _, argv in cases]):
                if done is None:
                    c["hangs"] += 1
                    if len(examples) < 8:
                        examples.append(f"{argv}: hang")
                    continue
                err = done.stderr.strip()
                if "Traceback" in err or done.returncode == 1:
                    c["raises"] += 1
                    if len(examples) < 8:
                        examples.append(f"{argv}: {err[-200:]}")
                elif done.returncode != 2:
                    c["invalid_accepted"] += 1
                    if len(examples) < 8:
                        examples.append(f"{argv}: exit {done.returncode}")
                elif "\n" in err or len(err) > 300:
                    c["long_messages"] += 1
                    if len(examples) < 8:
                        examples.append(f"{argv}: {len(err.splitlines())} lines, {len(err)} chars")
    return {"entry": "mpc-teleop CLI", **_counts(c), "per_command": dict(per_command), "examples": examples}


# ------------------------------------------------------------------------------------------ main


def _step_row(law: str, steps: int, seed: int) -> dict[str, Any]:
    return {"entry": f"Controller.step ({law})", **fuzz_steps(law, steps, seed)}


SCALE = {"trajectories": 2200, "configs": 1200, "steps": 100_000, "logs": 420, "replays": 40}


def table(rows: list[dict[str, Any]]) -> str:
    """The counts as a Markdown table (one row per entry point), with an example of each violation."""
    lines = [
        "| entry point | cases | malformed | invalid accepted | valid refused | undocumented raises | hangs "
        "| non-finite commands | malformed flown free | s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['entry']} | {r.get('cases', r.get('steps'))} | {r.get('invalid', r.get('bad_steps'))} "
            f"| {r.get('invalid_accepted', '-')} | {r.get('valid_refused', '-')} | {r['raises']} "
            f"| {r.get('hangs', 0)} | {r.get('non_finite_commands', '-')} | {r.get('bad_input_flown_free', '-')} "
            f"| {r.get('seconds', '-')} |"
        )
    examples = [f"- {r['entry']}: {e}" for r in rows for e in r.get("examples", [])]
    if examples:
        lines += ["", "Violations (first of each entry point):", "", *examples]
    return "\n".join(lines) + "\n"


def violations(rows: list[dict[str, Any]]) -> int:
    """Everything the contract forbids, summed over the rows."""
    return sum(
        r["raises"]
        + r.get("hangs", 0)
        + r.get("invalid_accepted", 0)
        + r.get("valid_refused", 0)
        + r.get("long_messages", 0)
        + r.get("non_finite_commands", 0)
        + r.get("bad_input_flown_free", 0)
        for r in rows
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a tenth of the counts")
    parser.add_argument("--only", default="trajectories,configs,steps,logs,cli", help="comma-separated parts")
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument(
        "--out", type=Path, default=Path("runs/benchmarks"), help="writes OUT/fuzz.json, OUT/fuzz.md"
    )
    args = parser.parse_args(argv)
    scale = {k: max(v // 10, 20) if args.quick else v for k, v in SCALE.items()}
    parts = set(args.only.split(","))
    rows: list[dict[str, Any]] = []
    started = time.perf_counter()

    def timed(fn: Callable[[], dict[str, Any]]) -> None:
        t0 = time.perf_counter()
        row = fn()
        row["seconds"] = round(time.perf_counter() - t0, 1)
        rows.append(row)
        print(f"  {row['entry']}: {row['seconds']} s", file=sys.stderr, flush=True)

    if "trajectories" in parts:
        timed(lambda: fuzz_trajectories(scale["trajectories"], args.seed))
    if "configs" in parts:
        timed(lambda: fuzz_configs(scale["configs"], args.seed))
    if "steps" in parts:
        for law in ("analytic", "mpc"):
            timed(functools.partial(_step_row, law, scale["steps"], args.seed))
    if "logs" in parts:
        timed(lambda: fuzz_logs(scale["logs"], args.seed, scale["replays"]))
    if "cli" in parts:
        timed(lambda: fuzz_cli(args.seed, limit=30 if args.quick else None))
    md = table(rows)
    print(md)
    result = {
        "command": "python -m benchmarks.fuzz"
        + (" --quick" if args.quick else "")
        + (f" --only {args.only}" if args.only != parser.get_default("only") else ""),
        "machine": {
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "cpus": os.cpu_count(),
            "load_average": os.getloadavg(),
        },
        "seed": args.seed,
        "seconds": round(time.perf_counter() - started, 1),
        "violations": violations(rows),
        "rows": rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "fuzz.json").write_text(json.dumps(result, indent=2, default=str) + "\n")
    (args.out / "fuzz.md").write_text(md)
    print(f"wrote {args.out / 'fuzz.json'}, {args.out / 'fuzz.md'}")
    return 0 if result["violations"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
