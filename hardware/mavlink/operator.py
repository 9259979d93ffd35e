"""The tele-operator over MAVLink as the runtime's operator source: MANUAL_CONTROL (#69, from the
ground station or ``mpc-teleop joystick``) or RC_CHANNELS (#65, the radio), mapped through a
:class:`~hardware.operator_input.ChannelMap`.

An input older than ``timeout`` is stale: :meth:`MavlinkOperator.sample` then gives None and the
runtime flies zero speed and zero yaw rate (the controller brakes and holds on the trajectory).
The first stale period and the first fresh one after it are reported on stderr.
"""

from __future__ import annotations

import math
import sys
from typing import Any

from mpc_teleop.operator import OperatorInput

from ..operator_input import ChannelMap, OperatorSample, from_manual_control, from_rc_channels
from .errors import ParamError


class MavlinkOperator:
    """MANUAL_CONTROL (``kind="manual"``) or RC_CHANNELS (``kind="rc"``) as the operator source.

    Args:
        kind: "manual" or "rc".
        cmap: the channel map (axes, deadband, expo, switches).
        max_speed: full stick, m/s.
        max_yaw_rate: full stick, rad/s.
        timeout: an input older than this is stale, s.
    """

    def __init__(
        self, kind: str, cmap: ChannelMap, max_speed: float, max_yaw_rate: float, timeout: float = 0.5
    ) -> None:
        if kind not in ("manual", "rc"):
            raise ParamError(f"operator kind {kind!r}: 'manual' (MANUAL_CONTROL) or 'rc' (RC_CHANNELS)")
        if not (math.isfinite(timeout) and timeout > 0):
            raise ParamError(f"operator timeout {timeout!r}: must be positive")
        self.kind, self.cmap = kind, cmap
        self.max_speed, self.max_yaw_rate = max_speed, max_yaw_rate
        self.timeout = timeout
        self.last: OperatorSample | None = None
        self.last_time = -math.inf
        self.inputs = 0
        self.invalid = 0
        self._stale = False

    def feed(self, message: Any, now: float) -> bool:
        kind = message.get_type() if hasattr(message, "get_type") else ""
        if self.kind == "manual" and kind == "MANUAL_CONTROL":
            s = from_manual_control(message, self.cmap, self.max_speed, self.max_yaw_rate)
        elif self.kind == "rc" and kind == "RC_CHANNELS":
            s = from_rc_channels(message, self.cmap, self.max_speed, self.max_yaw_rate)
        else:
            return False
        if not s.valid:
            self.invalid += 1
            return False
        self.last, self.last_time = s, now
        self.inputs += 1
        return True

    def sample(self, teleop_time: float, now: float) -> OperatorInput | None:
        stale = self.last is None or now - self.last_time > self.timeout
        if stale != self._stale:
            what = "stale: speed zero, hold on the trajectory" if stale else "back"
            print(f"[{now:8.2f}] operator input {what}", file=sys.stderr, flush=True)
            self._stale = stale
        return None if stale or self.last is None else self.last.value

    @property
    def end(self) -> float | None:
        return None
