"""MANUAL_CONTROL and RC_CHANNELS mapping: deadband, expo, channel map, switches, invalid axes."""

from __future__ import annotations

import math
import socket
from types import SimpleNamespace

import pytest

from hardware.mavlink.connection import Link
from hardware.operator_input import (
    ChannelMap,
    from_manual_control,
    from_rc_channels,
    shape,
    to_manual_control,
)
from mpc_teleop.errors import ConfigError
from mpc_teleop.operator import YawMode


def manual(x=0, y=0, z=500, r=0, buttons=0):
    return SimpleNamespace(x=x, y=y, z=z, r=r, buttons=buttons)


def rc(**chans):
    base = {f"chan{k}_raw": 1500 for k in range(1, 9)}
    base.update({f"chan{k}_raw": 65535 for k in range(9, 19)})
    base.update(chans)
    return SimpleNamespace(**base)


def test_shape_by_hand():
    # deadband 0.05, expo 0.3 at half stick: a = 0.45 / 0.95; y = 0.7 a + 0.3 a^3
    a = 0.45 / 0.95
    assert math.isclose(shape(0.5, 0.05, 0.3), 0.7 * a + 0.3 * a**3, rel_tol=1e-12)
    assert shape(0.04, 0.05, 0.3) == 0.0
    assert shape(-1.0, 0.05, 0.3) == -1.0
    assert shape(3.0, 0.05, 0.3) == 1.0  # clamped
    assert math.isclose(shape(-0.5, 0.0, 0.0), -0.5)


def test_manual_control_full_sticks():
    cm = ChannelMap()
    s = from_manual_control(manual(x=1000, r=1000), cm, 1.0, 0.5)
    assert s.valid and s.value.speed == 1.0
    assert s.value.yaw_rate == -0.5  # stick right turns clockwise: negative about z up
    assert s.value.yaw_mode is YawMode.ABSOLUTE and not s.gui
    s = from_manual_control(manual(x=-1000, buttons=0b11), cm, 1.0, 0.5)
    assert s.value.speed == -1.0 and s.value.yaw_mode is YawMode.RELATIVE and s.gui


def test_manual_control_channel_map():
    cm = ChannelMap(speed_axis="y", yaw_axis="x", invert_speed=True, invert_yaw=False, deadband=0, expo=0,
                    yaw_mode_button=3, gui_button=4)  # fmt: skip
    s = from_manual_control(manual(x=500, y=250, buttons=1 << 3), cm, 2.0, 1.0)
    assert math.isclose(s.value.speed, -0.5) and math.isclose(s.value.yaw_rate, 0.5)
    assert s.value.yaw_mode is YawMode.RELATIVE and not s.gui


def test_manual_control_invalid_axis_is_zero():
    s = from_manual_control(manual(x=32767, r=200), ChannelMap(), 1.0, 0.5)
    assert not s.valid and s.value.speed == 0.0 and s.value.yaw_rate == 0.0


def test_rc_channels():
    cm = ChannelMap(deadband=0.0, expo=0.0)
    s = from_rc_channels(rc(chan2_raw=2000, chan4_raw=1250, chan6_raw=1900, chan7_raw=1100), cm, 1.0, 0.4)
    assert s.valid and math.isclose(s.value.speed, 1.0)
    assert math.isclose(s.value.yaw_rate, 0.2)  # half left, inverted: counter-clockwise
    assert s.value.yaw_mode is YawMode.RELATIVE and not s.gui
    s = from_rc_channels(rc(chan2_raw=1000), cm, 1.0, 0.4)
    assert math.isclose(s.value.speed, -1.0) and s.value.yaw_mode is YawMode.ABSOLUTE
    s = from_rc_channels(rc(chan2_raw=1510), ChannelMap(), 1.0, 0.4)
    assert s.value.speed == 0.0  # inside the deadband
    assert not from_rc_channels(rc(chan2_raw=65535), cm, 1.0, 0.4).valid


def test_bad_channel_maps_are_refused():
    with pytest.raises(ConfigError, match="speed_axis"):
        ChannelMap(speed_axis="w")
    with pytest.raises(ConfigError, match="deadband"):
        ChannelMap(deadband=0.7)
    with pytest.raises(ConfigError, match="speed_channel"):
        ChannelMap(speed_channel=19)


def test_manual_control_over_loopback():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rx = Link(f"udpin:127.0.0.1:{port}", 1, 191)
    tx = Link(f"udpout:127.0.0.1:{port}", 255, 190)
    try:
        cm = ChannelMap(deadband=0.0, expo=0.0)
        fields = to_manual_control(0.6, -0.25, True, False, cm)
        tx.send(
            lambda mav: mav.manual_control_encode(
                1, fields["x"], fields["y"], fields["z"], fields["r"], fields["buttons"]
            )
        )
        got = [msg for msg in rx.poll(1.0) if msg.get_type() == "MANUAL_CONTROL"]
        assert got
        s = from_manual_control(got[0], cm, 1.0, 0.5)
        assert math.isclose(s.value.speed, 0.6) and math.isclose(s.value.yaw_rate, 0.125)
        assert s.value.yaw_mode is YawMode.RELATIVE
    finally:
        rx.close()
        tx.close()
