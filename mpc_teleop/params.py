"""Typed, validated parameters of the controller, loadable from TOML.

Every value is SI (m, s, rad, kg) unless its name carries a unit suffix. The paper's symbol and
equation number stand beside each field. Every section is a frozen dataclass checked when it is
built: each field's type (a boolean is ``true``/``false``, never a string or a number), its allowed
range, and the cross-field rules that make the limits flyable with the vehicle described (see
:meth:`ControllerConfig.feasibility`). A bad value raises :class:`ConfigError` naming the field
(``section.name``), its value (shortened) and the allowed range; loading from TOML adds the file and
line.

A TOML file has one table per section of :class:`ControllerConfig`::

    law = "analytic"
    [avoidance]
    desired_distance = 1.2
    [speed]
    max_speed = 1.0
    [mpc]
    horizon = 25
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import stat
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar, Self

from .errors import ConfigError
from .stopping import stop_time

#: names of the speed laws a configuration may ask for (whether the MPC's solvers are installed is
#: checked when the law is built, see :func:`mpc_teleop.laws.make_law`)
LAW_NAMES = ("analytic", "mpc")
#: a configuration file larger than this is refused before it is parsed, bytes
MAX_CONFIG_BYTES = 1_000_000
_SHOWN = 60  # characters of a value echoed in an error message


def shown(value: object) -> str:
    """``repr(value)`` cut to a few dozen characters, for error messages (a 5 MB string or a
    400-digit integer must not become a 5 MB error line)."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"<integer of {value.bit_length()} bits>"
    try:
        text = repr(value)
    except Exception:  # a value whose repr raises is still reported
        text = f"<{type(value).__name__}>"
    return text if len(text) <= _SHOWN else text[: _SHOWN - 14] + f"... ({len(text)} chars)"


def _label(obj: object, name: str) -> str:
    section = getattr(obj, "SECTION", None)
    return f"{section}.{name}" if section else f"{type(obj).__name__}.{name}"


def check_range(
    obj: object, name: str, lo: float, hi: float, *, lo_open: bool = False, convert: bool = True
) -> None:
    """Raise :class:`ConfigError` unless ``obj.name`` is a finite number in [lo, hi] (or (lo, hi]),
    naming the field, the value and the range; with ``convert``, store it as a float."""
    value = getattr(obj, name)
    label = _label(obj, name)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{label} = {shown(value)}: expected a number", field=label)
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    ok = math.isfinite(number) and (number > lo if lo_open else number >= lo) and number <= hi
    if not ok:
        left = "(" if lo_open else "["
        raise ConfigError(f"{label} = {shown(value)}: allowed range is {left}{lo}, {hi}]", field=label)
    if convert:
        object.__setattr__(obj, name, number)


def check_int(obj: object, name: str, lo: int, hi: int) -> None:
    """Raise :class:`ConfigError` unless ``obj.name`` is an integer (not a boolean) in [lo, hi]."""
    value = getattr(obj, name)
    label = _label(obj, name)
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError(f"{label} = {shown(value)}: expected an integer in [{lo}, {hi}]", field=label)


def _check_types(obj: object) -> None:
    """Each field against its annotation: ``bool`` fields take only booleans, ``str`` only strings,
    numbers (``float``, ``int``, ``float | None``) only numbers (booleans refused)."""
    for f in fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        label = _label(obj, f.name)
        kind = str(f.type)
        if kind == "bool":
            if not isinstance(value, bool):
                raise ConfigError(f"{label} = {shown(value)}: expected true or false", field=label)
        elif kind == "str":
            if not isinstance(value, str):
                raise ConfigError(f"{label} = {shown(value)}: expected a string", field=label)
        elif kind in ("float", "int", "float | None"):
            if value is None and kind == "float | None":
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"{label} = {shown(value)}: expected a number", field=label)


class Section:
    """Base of the configuration sections: types checked from the annotations, then
    :meth:`check` (each section's ranges and rules)."""

    SECTION: ClassVar[str] = ""

    def __post_init__(self) -> None:
        _check_types(self)
        self.check()

    def check(self) -> None:
        """Ranges and rules of the section; raise :class:`ConfigError` naming the field."""

    def replace(self, **changes: Any) -> Self:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    def to_dict(self) -> dict[str, Any]:
        """The fields as a TOML-ready table."""
        return dataclasses.asdict(self)  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls, data: object) -> Self:
        """From a TOML table; a non-table or an unknown key is an error naming the key."""
        if not isinstance(data, dict):
            raise ConfigError(
                f"'{cls.SECTION}' = {shown(data)}: expected a table ([{cls.SECTION}])", field=cls.SECTION
            )
        known = {f.name for f in fields(cls)}  # type: ignore[arg-type]
        for key in data:
            if key not in known:
                label = f"{cls.SECTION}.{key}"
                raise ConfigError(_unknown_key(label, key, known), field=label)
        return cls(**data)


@dataclass(frozen=True)
class SpeedParams(Section):
    """Operator speed handling and progress along the trajectory (section II-B)."""

    SECTION: ClassVar[str] = "speed"

    max_speed: float = 1.0  # v_max, operator speed bound, m/s
    reference_speed: float = 1.0  # v_ref, speed the trajectory was sampled at, eq. (3), m/s
    filter_alpha: float = 0.95  # alpha of the first-order filter eq. (2), per 100 Hz step, [0, 1]
    max_yaw_rate: float = 0.5  # omega_max, operator yaw-rate bound, rad/s
    stabilize_below: float = 0.05  # |v_f| under which a_r = v_r = 0 (pure stabilisation), m/s

    def check(self) -> None:
        check_range(self, "max_speed", 0.0, 10.0, lo_open=True)
        check_range(self, "reference_speed", 0.0, 10.0, lo_open=True)
        check_range(self, "filter_alpha", 0.0, 1.0)
        check_range(self, "max_yaw_rate", 0.0, 10.0, lo_open=True)
        check_range(self, "stabilize_below", 0.0, 1.0)


@dataclass(frozen=True)
class AvoidanceParams(Section):
    """Collision filtering of the operator's speed (section III)."""

    SECTION: ClassVar[str] = "avoidance"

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
    late_obstacle_age: float = 1.0  # the hard stop is only for an obstacle in the map for less than this, s
    emergency_release_margin: float = 0.05  # the emergency ends this far beyond d_safe (hysteresis), m
    retreat_margin: float = 0.15  # a reference nearer than d_safe + emergency_release_margin + this to the mapped obstacle is moved out to that distance, m
    command_latency: float = 0.0  # controller-to-vehicle latency until the runner measures it, s
    unseen_counts_as_free: bool = False  # True: unknown space on the path ahead is flown into (fails open)
    body_radius: float = 0.25  # the MAV's own volume about its centre: path points in it count as observed (nothing else can be there), m

    def check(self) -> None:
        check_range(self, "late_obstacle_age", 0.0, 60.0)
        check_range(self, "emergency_release_margin", 0.0, 5.0)
        check_range(self, "retreat_margin", 0.0, 5.0)
        check_range(self, "command_latency", 0.0, 1.0)
        check_range(self, "body_radius", 0.0, 2.0)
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
                f"got {self.safety_distance} < {self.desired_distance} < {self.activation_distance}",
                field="avoidance.desired_distance",
            )
        if self.scan_spacing > SCAN_SPACING_SHARE * self.desired_distance:
            raise ConfigError(
                f"avoidance.scan_spacing = {self.scan_spacing} m: must be at most {SCAN_SPACING_SHARE} x "
                f"desired_distance ({SCAN_SPACING_SHARE * self.desired_distance:.3g} m), or obstacles between "
                "two scanned points are missed",
                field="avoidance.scan_spacing",
            )


#: the path is scanned at points at most this share of d_des apart: an obstacle between two of them
#: is then seen at most d_des / 8 farther than it is
SCAN_SPACING_SHARE = 0.25


@dataclass(frozen=True)
class GuidanceParams(Section):
    """PD + feedforward translational guidance, eq. (9), and the attitude it is turned into."""

    SECTION: ClassVar[str] = "guidance"

    kp_xy: float = 2.0  # K_p on x and y, eq. (9), 1/s^2
    kp_z: float = 3.0  # K_p on z, 1/s^2
    kd_xy: float = 2.6  # K_d on x and y, eq. (9), 1/s
    kd_z: float = 3.0  # K_d on z, 1/s
    max_horizontal_acceleration: float = 4.0  # bound on |u_xy|, m/s^2
    max_vertical_acceleration: float = 3.0  # bound on |u_z|, m/s^2
    max_tilt: float = 0.45  # bound on roll and pitch, rad
    disturbance_bandwidth: float = 2.5  # lambda of the force observer fed forward in eq. (9), 0: off, rad/s
    max_disturbance_horizontal: float = 2.5  # bound on the horizontal estimated external acceleration, m/s^2
    max_disturbance_vertical: float = 2.5  # bound on its vertical component, m/s^2

    def check(self) -> None:
        for name in ("kp_xy", "kp_z", "kd_xy", "kd_z"):
            check_range(self, name, 0.0, 1000.0, lo_open=True)
        check_range(self, "disturbance_bandwidth", 0.0, 20.0)
        check_range(self, "max_disturbance_horizontal", 0.0, 20.0)
        check_range(self, "max_disturbance_vertical", 0.0, 9.0)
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
class YawParams(Section):
    """Yaw reference and control, eq. (10)-(13)."""

    SECTION: ClassVar[str] = "yaw"

    gain: float = 1.5  # k_psi, proportional yaw gain, eq. (13), 1/s
    max_rate: float = 0.6  # saturation of the yaw-rate command u_psi, rad/s
    heading_horizon: float = 0.5  # h, look-ahead along the path for the path heading, eq. (11), s
    turnaround_speed: float = 0.15  # above this speed a path reversal keeps the heading (section V), m/s
    release_after: float = 2.0  # below turnaround_speed this long, the reference follows the user again, s

    def check(self) -> None:
        check_range(self, "gain", 0.0, 100.0, lo_open=True)
        check_range(self, "max_rate", 0.0, 10.0, lo_open=True)
        check_range(self, "heading_horizon", 0.0, 10.0, lo_open=True)
        check_range(self, "turnaround_speed", 0.0, 5.0)
        check_range(self, "release_after", 0.0, 60.0)


#: a thrust-to-weight ratio above this is taken for a wrong mass or thrust (multicopters carrying a
#: payload fly at 1.5-4; racing frames reach about 8)
MAX_THRUST_TO_WEIGHT = 10.0


@dataclass(frozen=True)
class VehicleParams(Section):
    """What the controller knows of the vehicle."""

    SECTION: ClassVar[str] = "vehicle"

    mass: float = 1.65  # m, eq. (7), kg (an AscTec Pelican with its payload)
    gravity: float = 9.81  # g, eq. (7), m/s^2
    max_thrust: float = 30.0  # bound on the thrust command T, N
    radius: float = 0.3  # the MAV's centre this close to a surface is a collision (frame and propellers), m
    drag: float = 0.2  # nominal linear drag c of v' = u - c (v - w), for the disturbance observer, 1/s

    def check(self) -> None:
        check_range(self, "mass", 0.0, 100.0, lo_open=True)
        check_range(self, "gravity", 0.0, 30.0, lo_open=True)
        check_range(self, "max_thrust", 0.0, 2000.0, lo_open=True)
        check_range(self, "radius", 0.0, 5.0, lo_open=True)
        check_range(self, "drag", 0.0, 10.0)
        weight = self.mass * self.gravity
        if self.max_thrust <= weight:
            raise ConfigError(
                f"vehicle.max_thrust = {self.max_thrust}: must exceed the weight m*g = {weight:.2f} N",
                field="vehicle.max_thrust",
            )
        if self.max_thrust > MAX_THRUST_TO_WEIGHT * weight:
            raise ConfigError(
                f"vehicle.mass = {self.mass} kg: max_thrust {self.max_thrust} N is "
                f"{self.max_thrust / weight:.1f} times the weight (at most {MAX_THRUST_TO_WEIGHT}): "
                "check vehicle.mass and vehicle.max_thrust",
                field="vehicle.mass",
            )

    @property
    def thrust_to_weight(self) -> float:
        """T_max / (m g)."""
        return self.max_thrust / (self.mass * self.gravity)


@dataclass(frozen=True)
class MpcParams(Section):
    """Options of the MPC law (``ControllerConfig.mpc``, TOML table ``[mpc]``).

    Attributes:
        solver: QP solver name: "daqp" (dual active set, set up once, started from the previous
            active set), "osqp" (set up once, warm-started) or any installed qpsolvers name.
        horizon: N, number of intervals of the horizon grid.
        interval: length of every interval but the first (which is the control period t_s), s.
        max_acceleration: a_max on the path acceleration, m/s^2 (None: a_stop of eq. 15).
        max_jerk: j_max on the path jerk, m/s^3.
        speed_weight: w_v, tracking of the filtered operator speed (eq. 2), per s per (m/s)^2.
        acceleration_weight: w_a, per s per (m/s^2)^2.
        jerk_weight: w_j, per s per (m/s^3)^2.
        discount_time: tau_d, the tracking term at horizon time t weighs exp(-t / tau_d), s (see
            :class:`~mpc_teleop.laws.qp.QpWeights`: without it the plan creeps to the boundary).
        effort_discount_time: tau_e, the acceleration and jerk terms at horizon time t weigh
            exp(-t / tau_e), s (without it a low-speed stop starts early and gently).
        braking_reserve: share of a_max the plan keeps in reserve after its first input: the
            inputs after the first are bounded by (1 - braking_reserve) a_max, the input flown by
            a_max, so that what the MAV's lag adds to a hard stop is absorbed by the next inputs
            instead of the boundary's slack.
        slack_price: M, linear price of the boundary and speed slacks (per m, per m/s).
        horizon_margin: the horizon must last this many times the quickest stop from v_max.
        terminal_margin: factor on the terminal coefficient c = D(v_max) / v_max.
        position_tolerance: slack on the boundary accepted before the QP counts as infeasible, m.
        speed_tolerance: slack on |v| <= v_max accepted before the QP counts as infeasible, m/s.
        time_budget: a step whose computation takes longer falls back to the analytic law, s. It is
            measured as the thread's CPU time, so that a CPU shared with other processes (a
            simulation on a busy machine) does not count as overrun; onboard, the loop has its core.
        eps_abs: OSQP absolute tolerance (with ``solver = "osqp"``).
        eps_rel: OSQP relative tolerance (with ``solver = "osqp"``).
        polish: OSQP solution polishing (with ``solver = "osqp"``).
        lag_compensation: shorten the boundary by how far the MAV runs ahead of its reference.
        lag_rate: how much faster than |v_MAV - v_0| (the speed at which the MAV's lead over its
            reference can physically change) the lead used for the boundary may follow its
            measurement, m/s: a lead that jumps by the position estimate's noise (centimetres in
            one step) moves the boundary by at most (|v_MAV - v_0| + lag_rate) t_s per step, so a
            plan is not made infeasible by noise; None: the measured lead as it is.
        refine_points: points used to refine the admissible-region boundary between two scan points.
        early_braking: the paper's early-braking zone d_act (eq. 15, profile v1 of Fig. 2) as a cost:
            the speed tracked at each node is capped by the analytic envelope
            sqrt(2 a_env (b - v_0 t_j)), so the slowdown starts at d_act (off by default, see
            docs/speed-laws.md).
    """

    SECTION: ClassVar[str] = "mpc"

    solver: str = "daqp"
    horizon: int = 25
    interval: float = 0.1
    max_acceleration: float | None = None
    max_jerk: float = 5.0
    speed_weight: float = 10.0
    acceleration_weight: float = 0.13
    jerk_weight: float = 0.005
    discount_time: float = 0.25
    effort_discount_time: float = 0.5
    braking_reserve: float = 0.1
    slack_price: float = 100.0
    horizon_margin: float = 1.5
    terminal_margin: float = 1.05
    position_tolerance: float = 0.02
    speed_tolerance: float = 0.02
    time_budget: float = 0.008
    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    polish: bool = True
    lag_compensation: bool = True
    lag_rate: float | None = 0.5
    refine_points: int = 11
    early_braking: bool = False

    def check(self) -> None:
        if not re.fullmatch(r"[A-Za-z0-9_]{1,40}", self.solver):
            raise ConfigError(
                f"mpc.solver = {shown(self.solver)}: expected a solver name", field="mpc.solver"
            )
        check_int(self, "horizon", 2, 500)
        check_int(self, "refine_points", 2, 500)
        check_range(self, "interval", 0.0, 2.0, lo_open=True, convert=False)
        if self.max_acceleration is not None:
            check_range(self, "max_acceleration", 0.0, 50.0, lo_open=True, convert=False)
        check_range(self, "max_jerk", 0.0, 1000.0, lo_open=True, convert=False)
        for name in (
            "speed_weight",
            "acceleration_weight",
            "jerk_weight",
            "discount_time",
            "effort_discount_time",
            "slack_price",
        ):
            check_range(self, name, 0.0, 1e6, lo_open=True, convert=False)
        check_range(self, "braking_reserve", 0.0, 0.5, convert=False)
        check_range(self, "horizon_margin", 1.0, 10.0, convert=False)
        check_range(self, "terminal_margin", 1.0, 10.0, convert=False)
        check_range(self, "position_tolerance", 0.0, 1.0, convert=False)
        check_range(self, "speed_tolerance", 0.0, 1.0, convert=False)
        check_range(self, "time_budget", 0.0, 1.0, lo_open=True, convert=False)
        check_range(self, "eps_abs", 1e-10, 1.0, convert=False)
        check_range(self, "eps_rel", 0.0, 1.0, convert=False)
        if self.lag_rate is not None:
            check_range(self, "lag_rate", 0.0, 100.0, convert=False)


#: the horizontal acceleration the vehicle can give must exceed a_stop by this factor: the PD of
#: eq. (9) corrects tracking errors on top of the braking feedforward
BRAKING_HEADROOM = 1.25


def horizontal_authority(guidance: GuidanceParams, vehicle: VehicleParams) -> tuple[float, str]:
    """The horizontal acceleration the guidance can command while holding height, m/s^2, and what
    bounds it: the acceleration bound, the tilt (g tan(max_tilt)) or the thrust
    (g sqrt((T_max / m g)^2 - 1))."""
    g = vehicle.gravity
    candidates = [
        (guidance.max_horizontal_acceleration, "guidance.max_horizontal_acceleration"),
        (g * math.tan(guidance.max_tilt), f"guidance.max_tilt = {guidance.max_tilt} rad (g tan(max_tilt))"),
        (
            g * math.sqrt(max(vehicle.thrust_to_weight**2 - 1.0, 0.0)),
            f"vehicle.max_thrust = {vehicle.max_thrust} N for mass {vehicle.mass} kg",
        ),
    ]
    return min(candidates)


def closed_loop_radius(kp: float, kd: float, timestep: float) -> float:
    """Spectral radius of one axis of eq. (8) under the PD of eq. (9) sampled at ``timestep``
    (below 1: the tracking error decays)."""
    ts = timestep
    a11, a12 = 1.0 - 0.5 * kp * ts**2, ts - 0.5 * kd * ts**2
    a21, a22 = -kp * ts, 1.0 - kd * ts
    tr, det = a11 + a22, a11 * a22 - a12 * a21
    disc = complex(tr * tr - 4.0 * det) ** 0.5
    return max(abs((tr + disc) / 2.0), abs((tr - disc) / 2.0))


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the 100 Hz controller step needs.

    Each section is checked when built; then :meth:`feasibility` checks that the limits can be
    honoured with the vehicle described (a bad combination names the field to change).
    """

    timestep: float = 0.01  # t_s, control period and trajectory timestep, eq. (1) and (8), s
    law: str = "mpc"  # speed law: "mpc" (the receding-horizon QP) or "analytic" (eq. 14-16, its fallback)
    speed: SpeedParams = field(default_factory=SpeedParams)
    avoidance: AvoidanceParams = field(default_factory=AvoidanceParams)
    guidance: GuidanceParams = field(default_factory=GuidanceParams)
    yaw: YawParams = field(default_factory=YawParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    mpc: MpcParams = field(default_factory=MpcParams)  # options of the MPC law; a dict is converted

    def __post_init__(self) -> None:
        check_range(self, "timestep", 1e-4, 1.0)
        if not isinstance(self.law, str) or self.law not in LAW_NAMES:
            raise ConfigError(f"law = {shown(self.law)}: expected one of {', '.join(LAW_NAMES)}", field="law")
        for name, kind in _SECTION_TYPES.items():
            value = getattr(self, name)
            if isinstance(value, dict):
                object.__setattr__(self, name, kind.from_dict(value))
            elif not isinstance(value, kind):
                raise ConfigError(f"{name} = {shown(value)}: expected a table ([{name}])", field=name)
        self.feasibility()

    def feasibility(self) -> None:
        """Raise :class:`ConfigError` unless the limits can be honoured together: the vehicle's tilt
        and thrust give a_stop with headroom and the hard stop's deceleration, d_safe is larger than
        the vehicle, the PD gains are stable at the timestep, and the MPC horizon covers a stop."""
        av, gd, vh = self.avoidance, self.guidance, self.vehicle
        authority, bound = horizontal_authority(gd, vh)
        if authority < BRAKING_HEADROOM * av.braking_acceleration:
            raise ConfigError(
                f"avoidance.braking_acceleration = {av.braking_acceleration} m/s^2 needs "
                f"{BRAKING_HEADROOM * av.braking_acceleration:.3g} m/s^2 of horizontal acceleration "
                f"(with headroom for the guidance), but {bound} allows only {authority:.3g} m/s^2",
                field="avoidance.braking_acceleration",
            )
        if authority < av.hard_braking_acceleration:
            raise ConfigError(
                f"avoidance.hard_braking_acceleration = {av.hard_braking_acceleration} m/s^2: {bound} "
                f"allows only {authority:.3g} m/s^2",
                field="avoidance.hard_braking_acceleration",
            )
        climb = vh.gravity * (vh.thrust_to_weight - 1.0)
        if climb < gd.max_vertical_acceleration:
            raise ConfigError(
                f"guidance.max_vertical_acceleration = {gd.max_vertical_acceleration} m/s^2: "
                f"vehicle.max_thrust = {vh.max_thrust} N for mass {vh.mass} kg climbs at only {climb:.3g} m/s^2",
                field="guidance.max_vertical_acceleration",
            )
        if av.safety_distance <= vh.radius:
            raise ConfigError(
                f"avoidance.safety_distance = {av.safety_distance} m: must exceed the vehicle's radius "
                f"vehicle.radius = {vh.radius} m",
                field="avoidance.safety_distance",
            )
        for axis, kp, kd in (("xy", gd.kp_xy, gd.kd_xy), ("z", gd.kp_z, gd.kd_z)):
            rho = closed_loop_radius(kp, kd, self.timestep)
            if not rho < 1.0:
                raise ConfigError(
                    f"guidance.kd_{axis} = {kd}, kp_{axis} = {kp}: the tracking loop is unstable at "
                    f"timestep {self.timestep} s (spectral radius {rho:.3f} >= 1)",
                    field=f"guidance.kd_{axis}",
                )
        if self.law == "mpc":
            self.check_mpc_horizon()

    def check_mpc_horizon(self) -> None:
        """Raise :class:`ConfigError` unless the MPC's horizon grid starts with the control period
        and lasts ``horizon_margin`` times the quickest stop from v_max."""
        p = self.mpc
        if p.interval < self.timestep:
            raise ConfigError(
                f"mpc.interval = {p.interval} s: must be at least the control period {self.timestep} s",
                field="mpc.interval",
            )
        a_max = p.max_acceleration if p.max_acceleration is not None else self.avoidance.braking_acceleration
        length = self.timestep + (p.horizon - 1) * p.interval
        needed = p.horizon_margin * stop_time(self.speed.max_speed, a_max, p.max_jerk)
        if length + 1e-9 < needed:
            raise ConfigError(
                f"MPC horizon {length:.2f} s (mpc.horizon = {p.horizon} x mpc.interval = {p.interval} s) "
                f"is shorter than {p.horizon_margin} x the quickest stop from v_max ({needed:.2f} s): "
                "raise mpc.horizon or mpc.interval",
                field="mpc.horizon",
            )

    def replace(self, **changes: Any) -> ControllerConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, data: object, *, source: str = "configuration") -> ControllerConfig:
        """Build from nested dictionaries as read from TOML; unknown keys, wrong types and values out
        of range are errors naming ``source`` and the field."""
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: expected a table of sections, got {shown(data)}")
        names = [f.name for f in fields(cls)]
        try:
            for key in data:
                if key not in names:
                    raise ConfigError(_unknown_key(_short(key), key, names), field=_short(key))
            return cls(**data)
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc}", field=exc.field) from None

    @classmethod
    def from_toml(cls, path: str | Path) -> ControllerConfig:
        """Load from a TOML file. A missing, unreadable, oversized or non-regular file (a directory,
        a FIFO), invalid TOML and every bad value raise :class:`ConfigError` naming the file, the
        line where it is known, and the field."""
        p = Path(path)
        text = read_text_file(p, "configuration file", MAX_CONFIG_BYTES, ConfigError)
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{p}: not valid TOML: {_short(str(exc), 200)}") from None
        except RecursionError:
            raise ConfigError(f"{p}: not valid TOML: nested too deeply") from None
        try:
            return cls.from_dict(data, source=str(p))
        except ConfigError as exc:
            line = _toml_line(text, exc.field)
            if line is None:
                raise
            message = str(exc)
            message = f"{p}:{line}:" + message[len(str(p)) + 1 :] if message.startswith(f"{p}:") else message
            raise ConfigError(message, field=exc.field) from None

    def to_dict(self) -> dict[str, Any]:
        """Nested dictionaries, the inverse of :meth:`from_dict` (``None`` values left out, as TOML
        has no null)."""
        out = dataclasses.asdict(self)
        out["mpc"] = {k: v for k, v in out["mpc"].items() if v is not None}
        return out


_SECTION_TYPES: dict[str, type[Section]] = {
    "speed": SpeedParams,
    "avoidance": AvoidanceParams,
    "guidance": GuidanceParams,
    "yaw": YawParams,
    "vehicle": VehicleParams,
    "mpc": MpcParams,
}


def _unknown_key(label: str, key: object, known: Iterable[str]) -> str:
    """The error for an unknown key: the closest known names, or all of them when few."""
    names = sorted(known)
    close = difflib.get_close_matches(str(key), names, n=3, cutoff=0.6) if isinstance(key, str) else []
    if close:
        hint = "did you mean " + " or ".join(f"'{c}'" for c in close) + "?"
    elif len(", ".join(names)) <= 150:
        hint = "known: " + ", ".join(names)
    else:
        hint = "see docs/configuration.md for the known keys"
    return f"unknown key '{_short(label)}' ({hint})"


def _short(text: object, limit: int = _SHOWN) -> str:
    """A string cut to ``limit`` characters, on one line."""
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[: limit - 3] + "..."


def read_text_file(path: Path, what: str, max_bytes: int, error: type[Exception]) -> str:
    """The UTF-8 text of a regular file of at most ``max_bytes``; anything else (missing, a
    directory, a FIFO or device that could block, too large, unreadable, not UTF-8) raises ``error``
    with one line naming the file."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise error(f"{what} not found: {path}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{path}: is a directory, expected a {what}")
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{path}: not a regular file (a FIFO, socket or device), expected a {what}")
    if st.st_size > max_bytes:
        raise error(f"{path}: {st.st_size} bytes, larger than a {what} may be ({max_bytes} bytes)")
    try:
        with path.open("rb") as f:
            raw = f.read(max_bytes + 1)
    except OSError as exc:
        raise error(f"{path}: cannot read the {what}: {exc.strerror or exc}") from None
    if len(raw) > max_bytes:
        raise error(f"{path}: larger than a {what} may be ({max_bytes} bytes)")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text (byte {exc.start})") from None


def _toml_line(text: str, dotted: str | None) -> int | None:
    """1-based line of ``section.key`` (or a top-level ``key``) in a TOML text, if it can be found."""
    if not dotted:
        return None
    section, _, key = dotted.rpartition(".")
    current = ""
    header = re.compile(r"^\s*\[\s*([^\]\s]+)\s*\]")
    for number, line in enumerate(text.splitlines(), start=1):
        m = header.match(line)
        if m:
            current = m.group(1)
            if current == dotted:
                return number
            continue
        if current == section and re.match(rf"^\s*{re.escape(key)}\s*=", line):
            return number
        if not section and current == "" and re.match(rf"^\s*{re.escape(key)}\s*=", line):
            return number
    return None
