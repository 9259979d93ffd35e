"""The simulated autopilot's parameters and the MAVLink parameter protocol's encoding of them.

A minimal PX4 parameter set: the names and meanings are PX4's, the values are the simulation's
(they change its behaviour when set). Integers travel as PX4 sends them, bytewise in the float
field of PARAM_VALUE / PARAM_SET (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum

from .errors import ParamError


class ParamType(IntEnum):
    """MAV_PARAM_TYPE of the values used here."""

    INT32 = 6
    REAL32 = 9


@dataclass
class Parameter:
    """One parameter: its PX4 name, value, type, allowed range and whether a client may set it."""

    name: str
    value: float
    type: ParamType
    low: float
    high: float
    read_only: bool = False

    def __post_init__(self) -> None:
        if len(self.name) > 16:
            raise ParamError(f"parameter name {self.name!r}: at most 16 characters")
        if not self.low <= self.value <= self.high:
            raise ParamError(f"{self.name} = {self.value}: allowed range is [{self.low}, {self.high}]")


def encode_value(value: float, kind: ParamType) -> float:
    """The float that carries ``value`` on the wire (an INT32 bytewise)."""
    if kind is ParamType.INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def decode_value(wire: float, kind: ParamType) -> float:
    """Inverse of :func:`encode_value`."""
    if kind is ParamType.INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


class ParameterTable:
    """Named parameters in a fixed order (the index of PARAM_VALUE)."""

    def __init__(self, params: list[Parameter]) -> None:
        self._params = list(params)
        self._index = {p.name: i for i, p in enumerate(self._params)}
        if len(self._index) != len(self._params):
            raise ParamError("parameter names must be unique")

    def __len__(self) -> int:
        return len(self._params)

    def __getitem__(self, name: str) -> float:
        return self._params[self._index[name]].value

    def find(self, name: str, index: int = -1) -> Parameter | None:
        """The parameter named ``name`` (PARAM_REQUEST_READ uses the index when it is >= 0)."""
        if 0 <= index < len(self._params):
            return self._params[index]
        i = self._index.get(name)
        return None if i is None else self._params[i]

    def index(self, param: Parameter) -> int:
        return self._index[param.name]

    def all(self) -> list[Parameter]:
        return list(self._params)

    def set(self, name: str, wire_value: float) -> tuple[Parameter | None, bool]:
        """Apply a PARAM_SET; returns (the parameter or None if unknown, whether it changed).
        Read-only parameters, values of the wrong kind and values out of range are refused."""
        p = self.find(name)
        if p is None or p.read_only:
            return p, False
        value = decode_value(wire_value, p.type)
        if not math.isfinite(value) or not p.low <= value <= p.high:
            return p, False
        p.value = float(int(value)) if p.type is ParamType.INT32 else value
        return p, True


def param_id(name: str) -> str:
    """A PARAM_VALUE/PARAM_SET id as text (pymavlink gives str or bytes, NUL-padded)."""
    raw = name.encode() if isinstance(name, str) else bytes(name)
    return raw.split(b"\0", 1)[0].decode(errors="replace")
