"""The operator's remote control in MAVLink: MANUAL_CONTROL (#69, from QGroundControl or
``mpc-teleop joystick``) and RC_CHANNELS (#65, a receiver wired to the autopilot), mapped to the
controller's :class:`~mpc_teleop.operator.OperatorInput` (section II-A: signed speed v_des, yaw rate
omega_des, yaw mode) plus the GUI switch of section IV-C.

Each stick is normalised to [-1, 1], given a deadband (rescaled so the output is continuous) and an
expo curve, y = (1 - e) x + e x^3, then scaled by v_max or omega_max. Switches are a button bit
(MANUAL_CONTROL) or a channel above a threshold (RC_CHANNELS).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from mpc_teleop.errors import ConfigError
from mpc_teleop.operator import OperatorInput, YawMode

MANUAL_AXES = ("x", "y", "z", "r")
MANUAL_INVALID = 32767  # INT16_MAX marks an unused MANUAL_CONTROL axis
RC_UNUSED = 65535  # UINT16_MAX marks an unused RC channel


@dataclass(frozen=True)
class ChannelMap:
    """Where each operator input lives, and how sticks are shaped.

    Attributes:
        speed_axis: MANUAL_CONTROL axis of v_des ("x" = pitch stick, forward positive).
        yaw_axis: MANUAL_CONTROL axis of omega_des ("r", right positive = clockwise from above).
        yaw_mode_button: MANUAL_CONTROL button bit; set = relative yaw mode.
        gui_button: MANUAL_CONTROL button bit of the GUI switch.
        speed_channel: RC channel (1-18) of v_des (2 = pitch on a mode-2 AETR radio).
        yaw_channel: RC channel of omega_des.
        yaw_mode_channel: RC switch channel; above ``switch_threshold_us`` = relative.
        gui_channel: RC switch channel of the GUI.
        invert_speed: flip the speed stick.
        invert_yaw: flip the yaw stick (default True: stick right turns clockwise, i.e. negative
            omega about world z up).
        deadband: stick fraction treated as centre, [0, 0.5).
        expo: expo coefficient e, [0, 1].
        rc_min_us, rc_mid_us, rc_max_us: pulse widths of full low, centre, full high, us.
        switch_threshold_us: a switch channel above this is on, us.
    """

    speed_axis: str = "x"
    yaw_axis: str = "r"
    yaw_mode_button: int = 0
    gui_button: int = 1
    speed_channel: int = 2
    yaw_channel: int = 4
    yaw_mode_channel: int = 6
    gui_channel: int = 7
    invert_speed: bool = False
    invert_yaw: bool = True
    deadband: float = 0.05
    expo: float = 0.3
    rc_min_us: float = 1000.0
    rc_mid_us: float = 1500.0
    rc_max_us: float = 2000.0
    switch_threshold_us: float = 1700.0

    def __post_init__(self) -> None:
        for name in ("speed_axis", "yaw_axis"):
            if getattr(self, name) not in MANUAL_AXES:
                raise ConfigError(f"ChannelMap.{name} = {getattr(self, name)!r}: one of {MANUAL_AXES}")
        for name in ("yaw_mode_button", "gui_button"):
            if not 0 <= getattr(self, name) <= 15:
                raise ConfigError(f"ChannelMap.{name} = {getattr(self, name)}: allowed range is [0, 15]")
        for name in ("speed_channel", "yaw_channel", "yaw_mode_channel", "gui_channel"):
            if not 1 <= getattr(self, name) <= 18:
                raise ConfigError(f"ChannelMap.{name} = {getattr(self, name)}: allowed range is [1, 18]")
        if not 0.0 <= self.deadband < 0.5:
            raise ConfigError(f"ChannelMap.deadband = {self.deadband}: allowed range is [0, 0.5)")
        if not 0.0 <= self.expo <= 1.0:
            raise ConfigError(f"ChannelMap.expo = {self.expo}: allowed range is [0, 1]")
        if not self.rc_min_us < self.rc_mid_us < self.rc_max_us:
            raise ConfigError("ChannelMap: need rc_min_us < rc_mid_us < rc_max_us")


@dataclass(frozen=True)
class OperatorSample:
    """One decoded remote-control frame."""

    value: OperatorInput
    gui: bool  # the GUI switch
    valid: bool  # False: an axis was missing or not finite (the value is then the safe zero)


def shape(x: float, deadband: float, expo: float) -> float:
    """Deadband then expo on a normalised stick value in [-1, 1] (clamped)."""
    x = max(-1.0, min(1.0, x))
    a = abs(x)
    if a <= deadband:
        return 0.0
    a = (a - deadband) / (1.0 - deadband)
    return math.copysign((1.0 - expo) * a + expo * a**3, x)


def from_manual_control(msg: Any, cmap: ChannelMap, max_speed: float, max_yaw_rate: float) -> OperatorSample:
    """MANUAL_CONTROL -> operator input. Axes are +-1000; INT16_MAX marks an unused axis."""
    raw_speed = getattr(msg, cmap.speed_axis)
    raw_yaw = getattr(msg, cmap.yaw_axis)
    buttons = int(getattr(msg, "buttons", 0))
    relative = bool(buttons >> cmap.yaw_mode_button & 1)
    gui = bool(buttons >> cmap.gui_button & 1)
    yaw_mode = YawMode.RELATIVE if relative else YawMode.ABSOLUTE
    if MANUAL_INVALID in (raw_speed, raw_yaw):
        return OperatorSample(OperatorInput(0.0, 0.0, yaw_mode), gui, False)
    sign_s = -1.0 if cmap.invert_speed else 1.0
    sign_y = -1.0 if cmap.invert_yaw else 1.0
    speed = sign_s * max_speed * shape(raw_speed / 1000.0, cmap.deadband, cmap.expo)
    yaw = sign_y * max_yaw_rate * shape(raw_yaw / 1000.0, cmap.deadband, cmap.expo)
    return OperatorSample(OperatorInput(speed, yaw, yaw_mode), gui, True)


def _rc_norm(us: float, cmap: ChannelMap) -> float:
    if us >= cmap.rc_mid_us:
        return (us - cmap.rc_mid_us) / (cmap.rc_max_us - cmap.rc_mid_us)
    return (us - cmap.rc_mid_us) / (cmap.rc_mid_us - cmap.rc_min_us)


def from_rc_channels(msg: Any, cmap: ChannelMap, max_speed: float, max_yaw_rate: float) -> OperatorSample:
    """RC_CHANNELS -> operator input. Pulse widths in us; UINT16_MAX (or 0) marks an unused channel."""

    def chan(k: int) -> int:
        return int(getattr(msg, f"chan{k}_raw", RC_UNUSED))

    s_us, y_us = chan(cmap.speed_channel), chan(cmap.yaw_channel)
    m_us, g_us = chan(cmap.yaw_mode_channel), chan(cmap.gui_channel)
    relative = m_us not in (RC_UNUSED, 0) and m_us > cmap.switch_threshold_us
    gui = g_us not in (RC_UNUSED, 0) and g_us > cmap.switch_threshold_us
    mode = YawMode.RELATIVE if relative else YawMode.ABSOLUTE
    if s_us in (RC_UNUSED, 0) or y_us in (RC_UNUSED, 0):
        return OperatorSample(OperatorInput(0.0, 0.0, mode), gui, False)
    sign_s = -1.0 if cmap.invert_speed else 1.0
    sign_y = -1.0 if cmap.invert_yaw else 1.0
    speed = sign_s * max_speed * shape(_rc_norm(s_us, cmap), cmap.deadband, cmap.expo)
    yaw = sign_y * max_yaw_rate * shape(_rc_norm(y_us, cmap), cmap.deadband, cmap.expo)
    return OperatorSample(OperatorInput(speed, yaw, mode), gui, True)


def to_manual_control(
    speed: float, yaw: float, relative: bool, gui: bool, cmap: ChannelMap
) -> dict[str, int]:
    """Normalised sticks (-1..1) and switches -> MANUAL_CONTROL fields (what the ground station sends).

    No shaping or inversion here: the on-board mapping applies them once.
    """
    axes = {"x": 0, "y": 0, "z": 500, "r": 0}
    axes[cmap.speed_axis] = int(round(1000 * max(-1.0, min(1.0, speed))))
    axes[cmap.yaw_axis] = int(round(1000 * max(-1.0, min(1.0, yaw))))
    buttons = (int(relative) << cmap.yaw_mode_button) | (int(gui) << cmap.gui_button)
    return {**axes, "buttons": buttons}
