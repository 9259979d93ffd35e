"""Live operation of the simulator: the operator's input from the page, and wall-clock pacing."""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np

from mpc_teleop.operator import OperatorInput, YawMode


def _number(msg: dict[str, Any], key: str) -> float:
    """A JSON number field (0 when absent); booleans, strings and the rest are refused."""
    value = msg.get(key, 0.0)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{key} must be a number, got {type(value).__name__}")
    return float(value)


class LiveOperator:
    """The latest operator input received from the page, as the simulator's ``operator(t)``.

    The page sends its input at 10-20 Hz while a person holds the controls. Input older than
    ``deadman_timeout`` (link lost, page closed, controls released) is replaced by a stop: speed
    and yaw rate zero, yaw mode kept. Values are clamped again by the controller's sanitiser.

    Args:
        deadman_timeout: s.
        clock: wall clock (s), injectable for tests.
    """

    def __init__(self, deadman_timeout: float = 0.5, clock: Any = time.monotonic) -> None:
        self.deadman_timeout = deadman_timeout
        self.clock = clock
        self._lock = threading.Lock()
        self._value = OperatorInput(0.0, 0.0, YawMode.ABSOLUTE)
        self._stamp = -math.inf
        self.received = 0
        self.rejected = 0

    def receive(self, msg: dict[str, Any], client: Any = None) -> None:
        """Handler of ``/mpc_teleop/operator_input``: ``{speed, yaw_rate, yaw_mode}``.

        Raises:
            ValueError: a field is not a finite number (JSON booleans and strings are refused, not
                converted: ``{"speed": true}`` is not 1 m/s) or an unknown mode (the client is told;
                the previous input stays until the dead-man timeout).
        """
        try:
            speed = _number(msg, "speed")
            yaw_rate = _number(msg, "yaw_rate")
            mode_name = msg.get("yaw_mode", self._value.yaw_mode.value)
            if not isinstance(mode_name, str):
                raise ValueError(f"yaw_mode must be a string, got {type(mode_name).__name__}")
            mode = YawMode(mode_name)
        except (TypeError, ValueError) as exc:
            self.rejected += 1
            raise ValueError(f"bad operator input: {exc}") from exc
        if not (math.isfinite(speed) and math.isfinite(yaw_rate)):
            self.rejected += 1
            raise ValueError("bad operator input: speed and yaw_rate must be finite")
        with self._lock:
            self._value = OperatorInput(speed, yaw_rate, mode)
            self._stamp = self.clock()
            self.received += 1

    @property
    def link_age(self) -> float:
        """Seconds since the last input (inf before the first)."""
        return self.clock() - self._stamp

    def __call__(self, t: float) -> OperatorInput:
        with self._lock:
            value, stamp = self._value, self._stamp
        if self.clock() - stamp > self.deadman_timeout:
            return OperatorInput(0.0, 0.0, value.yaw_mode)
        return value


class RealtimePacer:
    """Paces the control loop to the wall clock and counts the periods that started late.

    Control period k (mission time t_k) is due at ``start + t_k / speedup`` of wall clock, where
    ``start`` is fixed by the first period. :meth:`wait` is called as each period begins (the
    runtime's ``pacer``): it sleeps until the period's deadline, or, when the deadline has passed,
    returns at once. A period that begins more than ``tolerance`` seconds after its deadline is a
    **late step** (the previous period overran: a step, a stall of the process, or the machine
    busy elsewhere). The schedule never slips: after a stall the loop runs its backlog at once
    (every such period counted late) and is back on the clock, and no period is skipped.

    Called as a telemetry sink (``pacer(t, state, diagnostics, command)``, at the end of a step)
    it waits for the next period's deadline.

    Args:
        timestep: t_s, s.
        speedup: simulated seconds per wall second (1: real time).
        tolerance: lateness beyond which a period counts as late, s of wall clock.
    """

    def __init__(self, timestep: float, speedup: float = 1.0, tolerance: float = 0.002) -> None:
        if not (timestep > 0 and speedup > 0 and tolerance >= 0):
            raise ValueError("RealtimePacer: timestep and speedup must be positive, tolerance >= 0")
        self.timestep = timestep
        self.speedup = speedup
        self.tolerance = tolerance
        self._start: float | None = None
        self._last: float | None = None
        self.late_steps = 0
        self.steps = 0
        self.max_lateness = 0.0  # s of wall clock
        self.periods: list[float] = []  # wall-clock time between two period starts, s

    def wait(self, t: float) -> None:
        """Period at mission time ``t`` (s) begins: sleep until its deadline."""
        now = time.perf_counter()
        if self._start is None:
            self._start = now - t / self.speedup
        due = self._start + t / self.speedup
        if due > now:
            time.sleep(due - now)
            now = time.perf_counter()
        else:
            late = now - due
            self.max_lateness = max(self.max_lateness, late)
            if late > self.tolerance:
                self.late_steps += 1
        if self._last is not None:
            self.periods.append(now - self._last)
        self._last = now
        self.steps += 1

    def __call__(self, t: float, *_: Any) -> None:
        self.wait(t + self.timestep)

    def stats(self) -> dict[str, Any]:
        """``late_steps`` (periods begun more than ``tolerance`` after their deadline), ``steps``,
        the largest lateness and the period's p50 / p99 / max (ms of wall clock)."""
        out: dict[str, Any] = {
            "late_steps": self.late_steps,
            "paced_steps": self.steps,
            "late_tolerance_ms": 1e3 * self.tolerance,
            "max_lateness_ms": 1e3 * self.max_lateness,
        }
        if self.periods:
            ms = 1e3 * np.asarray(self.periods)
            out["period_p50_ms"] = float(np.percentile(ms, 50))
            out["period_p99_ms"] = float(np.percentile(ms, 99))
            out["period_max_ms"] = float(np.max(ms))
        return out
