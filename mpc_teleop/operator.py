"""The tele-operator's inputs (section II-A) and their sanitising.

Out-of-range values are clamped to their bounds; non-finite values are replaced by the safe value
(zero speed, zero yaw rate) and flagged, so they never reach the controller's state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from .records import fast_frozen


class YawMode(StrEnum):
    """Reference orientation mode, section II-C."""

    ABSOLUTE = "absolute"  # psi_r = psi_des, w.r.t. the world frame
    RELATIVE = "relative"  # psi_r = psi_des + path heading, eq. (11)


@fast_frozen
@dataclass(frozen=True)
class OperatorInput:
    """One sample of the remote control.

    Attributes:
        speed: v_des in [-v_max, v_max]; its sign is the direction along the trajectory, m/s.
        yaw_rate: omega_des in [-omega_max, omega_max], rad/s.
        yaw_mode: absolute or relative.
    """

    speed: float = 0.0
    yaw_rate: float = 0.0
    yaw_mode: YawMode = YawMode.ABSOLUTE


@fast_frozen
@dataclass(frozen=True)
class SanitizedInput:
    """An operator input made safe, and whether anything had to be changed."""

    value: OperatorInput
    clamped: bool
    rejected: bool  # a non-finite value was replaced by its safe value


def sanitize(raw: OperatorInput, max_speed: float, max_yaw_rate: float) -> SanitizedInput:
    """Clamp to the bounds; replace NaN or inf by zero."""
    speed, yaw_rate = raw.speed, raw.yaw_rate
    if (
        type(raw) is OperatorInput
        and type(speed) is float
        and type(yaw_rate) is float
        and abs(speed) <= max_speed  # False for NaN
        and abs(yaw_rate) <= max_yaw_rate
        and type(raw.yaw_mode) is YawMode
    ):
        return SanitizedInput(raw, False, False)  # finite and within bounds: nothing to change
    rejected = False
    clamped = False
    if not isinstance(speed, int | float) or not math.isfinite(speed):
        speed, rejected = 0.0, True
    if not isinstance(yaw_rate, int | float) or not math.isfinite(yaw_rate):
        yaw_rate, rejected = 0.0, True
    if abs(speed) > max_speed:
        speed, clamped = math.copysign(max_speed, speed), True
    if abs(yaw_rate) > max_yaw_rate:
        yaw_rate, clamped = math.copysign(max_yaw_rate, yaw_rate), True
    mode = raw.yaw_mode if isinstance(raw.yaw_mode, YawMode) else YawMode.ABSOLUTE
    if not isinstance(raw.yaw_mode, YawMode):
        try:
            mode = YawMode(raw.yaw_mode)
        except ValueError:
            rejected = True
    return SanitizedInput(OperatorInput(float(speed), float(yaw_rate), mode), clamped, rejected)
