"""Typed, validated parameters of the controller, loadable from TOML.

Every value is SI (m, s, rad, kg) unless its name carries a unit suffix. The paper's symbol and
equation number stand beside each field. A value out of range raises :class:`ConfigError` naming the
field, its value and the allowed range.

A TOML file has one table per dataclass of :class:`ControllerConfig`::

    [avoidance]
    desired_distance = 1.2
    [speed]
    max_speed = 1.0
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from .errors import ConfigError


def check_range(
    obj: object, name: str, lo: float, hi: float, *, lo_open: bool = False, convert: bool = True
) -> None:
    """Raise :class:`ConfigError` unless ``obj.name`` is a finite number in [lo, hi] (or (lo, hi]),
    naming the class, the field, the value and the range; with ``convert``, store it as a float."""
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{type(obj).__name__}.{name} = {value!r}: expected a number")
    ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        left = "(" if lo_open else "["
        raise ConfigError(f"{type(obj).__name__}.{name} = {value!r}: allowed range is {left}{lo}, {hi}]")
    if convert:
        object.__setattr__(obj, name, float(value))


@dataclass(frozen=True)
class SpeedParams:
    """Operator speed handling and progress along the trajectory (section II-B)."""

    max_speed: float = 1.0  # v_max, operator speed bound, m/s
    reference_speed: float = 1.0  # v_ref, speed the trajectory was sampled at, eq. (3), m/s
    filter_alpha: float = 0.95  # alpha of the first-order filter eq. (2), per 100 Hz step, [0, 1]
    max_yaw_rate: float = 0.5  # omega_max, operator yaw-rate bound, rad/s
    stabilize_below: float = 0.05  # |v_f| under which a_r = v_r = 0 (pure stabilisation), m/s

    def __post_init__(self) -> None:
        check_range(self, "max_speed", 0.0, 10.0, lo_open=True)
        check_range(self, "reference_speed", 0.0, 10.0, lo_open=True)
        check_range(self, "filter_alpha", 0.0, 1.0)
        check_range(self, "max_yaw_rate", 0.0, 10.0, lo_open=True)
        check_range(self, "stabilize_below", 0.0, 1.0)


@dataclass(frozen=True)
class AvoidanceParams:
    """Collision filtering of the operator's speed (section III)."""

    activation_distance: float = 3.0  # d_act, obstacles nearer than this slow the MAV, eq. (15), m
    desired_distance: float = 1.2  # d_des, stand-off target, eq. (14)-(16), m
    safety_distance: float = 0.6  # d_safe, emergency stabilisation below it, m
    braking_acceleration: float = 1.0  # a_stop, maximum braking deceleration, eq. (15), m/s^2
    vertical_ratio: float = 0.6  # alpha_z, vertical/horizontal ratio of the ellipsoid, eq. (14)
    lookahead_margin: float = 1.0  # extra path length scanned beyond d_act + d_stop(v_max), m
    scan_spacing: float = 0.05  # spacing of the points tested along the path ahead, m
    max_map_age: float = 1.0  # a distance field older than this stops the MAV, s
    literal_eq16: bool = False  # True: eq. (16) exactly as printed (see mpc_teleop.laws.analytic)
    late_stop_speed: float = 0.3  # moving faster than this at an obstacle found inside its a_stop braking distance to d_des: hard stop, m/s
    hard_braking_acceleration: float = 4.0  # deceleration of that hard stop, m/s^2

    def __post_init__(self) -> None:
        check_range(self, "late_stop_speed", 0.0, 100.0, lo_open=True)
        check_range(self, "hard_braking_acceleration", 0.0, 20.0, lo_open=True)
        check_range(self, "activation_distance", 0.0, 50.0, lo_open=True)
        check_range(self, "desired_distance", 0.0, 50.0, lo_open=True)
        check_range(self, "safety_distance", 0.0, 50.0, lo_open=True)
        check_range(self, "braking_acceleration", 0.0, 20.0, lo_open=True)
        check_range(self, "vertical_ratio", 0.0, 1.0, lo_open=True)
        check_range(self, "lookahead_margin", 0.0, 20.0)
        check_range(self, "scan_spacing", 0.005, 1.0)
        check_range(self, "max_map_age", 0.0, 1e6, lo_open=True)
        if not self.safety_distance < self.desired_distance < self.activation_distance:
            raise ConfigError(
                "avoidance distances must satisfy safety_distance < desired_distance < activation_distance, "
                f"got {self.safety_distance} < {self.desired_distance} < {self.activation_distance}"
            )


@dataclass(frozen=True)
class GuidanceParams:
    """PD + feedforward translational guidance, eq. (9), and the attitude it is turned into."""

    kp_xy: float = 2.0  # K_p on x and y, eq. (9), 1/s^2
    kp_z: float = 3.0  # K_p on z, 1/s^2
    kd_xy: float = 2.6  # K_d on x and y, eq. (9), 1/s
    kd_z: float = 3.0  # K_d on z, 1/s
    max_horizontal_acceleration: float = 4.0  # bound on |u_xy|, m/s^2
    max_vertical_acceleration: float = 3.0  # bound on |u_z|, m/s^2
    max_tilt: float = 0.45  # bound on roll and pitch, rad

    def __post_init__(self) -> None:
        for name in ("kp_xy", "kp_z", "kd_xy", "kd_z"):
            check_range(self, name, 0.0, 1000.0, lo_open=True)
        check_range(self, "max_horizontal_acceleration", 0.0, 30.0, lo_open=True)
        check_range(self, "max_vertical_acceleration", 0.0, 9.0, lo_open=True)
        check_range(self, "max_tilt", 0.0, 1.2, lo_open=True)

    @property
    def kp(self) -> tuple[float, float, float]:
        """K_p per axis (x, y, z), 1/s^2."""
        return (self.kp_xy, self.kp_xy, self.kp_z)

    @property
    def kd(self) -> tuple[float, float, float]:
        """K_d per axis (x, y, z), 1/s."""
        return (self.kd_xy, self.kd_xy, self.kd_z)


@dataclass(frozen=True)
class YawParams:
    """Yaw reference and control, eq. (10)-(13)."""

    gain: float = 1.5  # k_psi, proportional yaw gain, eq. (13), 1/s
    max_rate: float = 0.6  # saturation of the yaw-rate command u_psi, rad/s
    heading_horizon: float = 0.5  # h, look-ahead along the path for the path heading, eq. (11), s
    turnaround_speed: float = 0.15  # above this speed a path reversal keeps the heading (section V), m/s
    release_after: float = 2.0  # below turnaround_speed this long, the reference follows the user again, s

    def __post_init__(self) -> None:
        check_range(self, "gain", 0.0, 100.0, lo_open=True)
        check_range(self, "max_rate", 0.0, 10.0, lo_open=True)
        check_range(self, "heading_horizon", 0.0, 10.0, lo_open=True)
        check_range(self, "turnaround_speed", 0.0, 5.0)
        check_range(self, "release_after", 0.0, 60.0)


@dataclass(frozen=True)
class VehicleParams:
    """What the controller knows of the vehicle."""

    mass: float = 1.65  # m, eq. (7), kg (an AscTec Pelican with its payload)
    gravity: float = 9.81  # g, eq. (7), m/s^2
    max_thrust: float = 30.0  # bound on the thrust command T, N

    def __post_init__(self) -> None:
        check_range(self, "mass", 0.0, 100.0, lo_open=True)
        check_range(self, "gravity", 0.0, 30.0, lo_open=True)
        check_range(self, "max_thrust", 0.0, 2000.0, lo_open=True)
        if self.max_thrust <= self.mass * self.gravity:
            raise ConfigError(
                f"VehicleParams.max_thrust = {self.max_thrust}: must exceed the weight m*g = "
                f"{self.mass * self.gravity:.2f} N"
            )


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the 100 Hz controller step needs."""

    timestep: float = 0.01  # t_s, control period and trajectory timestep, eq. (1) and (8), s
    law: str = "mpc"  # speed law: "mpc" (the receding-horizon QP) or "analytic" (eq. 14-16, its fallback)
    speed: SpeedParams = field(default_factory=SpeedParams)
    avoidance: AvoidanceParams = field(default_factory=AvoidanceParams)
    guidance: GuidanceParams = field(default_factory=GuidanceParams)
    yaw: YawParams = field(default_factory=YawParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    mpc: dict[str, Any] = field(default_factory=dict)  # options of the MPC law, see mpc_teleop.laws.mpc

    def __post_init__(self) -> None:
        check_range(self, "timestep", 1e-4, 1.0)
        if not isinstance(self.law, str):
            raise ConfigError(f"ControllerConfig.law = {self.law!r}: expected a string")

    def replace(self, **changes: Any) -> ControllerConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, source: str = "configuration") -> ControllerConfig:
        """Build from nested dictionaries as read from TOML; unknown keys are errors."""
        sections = {f.name: f for f in fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key not in sections:
                raise ConfigError(f"{source}: unknown key '{key}' (known: {', '.join(sections)})")
            sub = _SECTION_TYPES.get(key)
            if sub is None:
                kwargs[key] = value
                continue
            if not isinstance(value, dict):
                raise ConfigError(f"{source}: '{key}' must be a table")
            known = {f.name for f in fields(sub)}
            for name in value:
                if name not in known:
                    raise ConfigError(
                        f"{source}: unknown key '{key}.{name}' (known: {', '.join(sorted(known))})"
                    )
            kwargs[key] = sub(**value)
        return cls(**kwargs)

    @classmethod
    def from_toml(cls, path: str | Path) -> ControllerConfig:
        """Load from a TOML file; a missing file or a bad value raises :class:`ConfigError`."""
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except FileNotFoundError:
            raise ConfigError(f"configuration file not found: {p}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{p}: not valid TOML: {exc}") from None
        return cls.from_dict(data, source=str(p))

    def to_dict(self) -> dict[str, Any]:
        """Nested dictionaries, the inverse of :meth:`from_dict`."""
        return dataclasses.asdict(self)


_SECTION_TYPES: dict[str, type] = {
    "speed": SpeedParams,
    "avoidance": AvoidanceParams,
    "guidance": GuidanceParams,
    "yaw": YawParams,
    "vehicle": VehicleParams,
}
