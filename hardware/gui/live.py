"""Live operation of the simulator: the operator's input from the page, and wall-clock pacing."""

from __future__ import annotations

import math
import threading
import time
from typing import Any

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
    """A telemetry sink that paces the simulator to the wall clock: step k ends no earlier than
    ``k + 1`` timesteps after the first one. Steps that end late are counted, never made up for
    by skipping.

    Args:
        timestep: t_s, s.
        speedup: simulated seconds per wall second (1: real time).
    """

    def __init__(self, timestep: float, speedup: float = 1.0) -> None:
        self.timestep = timestep
        self.speedup = speedup
        self._start: float | None = None
        self.late_steps = 0

    def __call__(self, t: float, state: Any, diagnostics: Any, command: Any) -> None:
        now = time.perf_counter()
        if self._start is None:
            self._start = now - t / self.speedup
        due = self._start + (t + self.timestep) / self.speedup
        if due > now:
            time.sleep(due - now)
        elif now - due > self.timestep:
            self.late_steps += 1
