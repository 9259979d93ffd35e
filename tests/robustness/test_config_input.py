"""Bad configuration is refused at load with the field (and the file's line) named; what the
vehicle cannot honour is refused with the reason."""

from __future__ import annotations

import os

import pytest

from mpc_teleop.errors import ConfigError
from mpc_teleop.params import ControllerConfig, MpcParams


def _load(tmp_path, text: str) -> ControllerConfig:
    p = tmp_path / "c.toml"
    p.write_text(text)
    return ControllerConfig.from_toml(p)


def test_mpc_section_is_a_validated_dataclass():
    with pytest.raises(ConfigError, match=r"unknown key 'mpc\.horizonn'"):
        ControllerConfig(law="analytic", mpc={"horizonn": -3})
    with pytest.raises(ConfigError, match=r"mpc\.horizon = -3"):
        ControllerConfig(law="analytic", mpc={"horizon": -3})
    cfg = ControllerConfig(mpc={"horizon": 30})
    assert isinstance(cfg.mpc, MpcParams) and cfg.mpc.horizon == 30
    assert cfg.replace(mpc=cfg.mpc.replace(solver="daqp")).mpc.solver == "daqp"


def test_law_is_one_of_the_known_names():
    with pytest.raises(ConfigError, match="law = 'mcp'"):
        ControllerConfig(law="mcp")
    with pytest.raises(ConfigError, match="law = 5"):
        ControllerConfig(law=5)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            '[avoidance]\nliteral_eq16 = "false"\n',
            r":2: .*avoidance\.literal_eq16 = 'false': expected true or false",
        ),
        ("[mpc]\npolish = 1\n", r"mpc\.polish = 1: expected true or false"),
        ("[speed]\nmax_speed = true\n", r"speed\.max_speed = True: expected a number"),
        ("mpc = 5\n", r":1: mpc = 5: expected a table"),
        ("[vehicle]\nmass = " + "9" * 400 + "\n", r"vehicle\.mass = <integer of \d+ bits>"),
        ("[mpc]\nhorizon = 2.5\n", r"mpc\.horizon = 2\.5: expected an integer"),
        ('[mpc]\nsolver = "' + "x" * 10_000 + '"\n', r"mpc\.solver = 'xxx"),
        ("timestep = nan\n", r"timestep = nan: allowed range"),
    ],
)
def test_types_and_sizes_are_checked_with_the_field_and_line(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message) as exc:
        _load(tmp_path, text)
    assert len(str(exc.value)) < 400 and "\n" not in str(exc.value)


def test_the_line_of_the_bad_value_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"c\.toml:4: avoidance\.safety_distance = 0\.1"):
        _load(tmp_path, "law = 'analytic'\n[avoidance]\ndesired_distance = 0.2\nsafety_distance = 0.1\n")


def test_deep_nesting_and_odd_files_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="nested too deeply|not valid TOML"):
        _load(tmp_path, "x = " + "[" * 5000 + "]" * 5000 + "\n")
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe\x00law = 1")
    with pytest.raises(ConfigError, match="not UTF-8"):
        ControllerConfig.from_toml(p)
    with pytest.raises(ConfigError, match="is a directory"):
        ControllerConfig.from_toml(tmp_path)
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    with pytest.raises(ConfigError, match="not a regular file"):
        ControllerConfig.from_toml(fifo)  # must not block waiting for a writer


@pytest.mark.parametrize(
    ("kwargs", "field", "text"),
    [
        # the reference runs past the crates: the tilt cannot give a_stop
        (dict(law="analytic", guidance={"max_tilt": 0.02}), "avoidance.braking_acceleration", "max_tilt"),
        # 0.1 kg with 30 N of thrust: a wrong mass (the vehicle falls)
        (dict(vehicle={"mass": 0.1}), "vehicle.mass", "times the weight"),
        # under the collision radius
        (
            dict(avoidance={"desired_distance": 0.2, "safety_distance": 0.1}),
            "avoidance.safety_distance",
            "radius",
        ),
        # obstacles between scan points missed
        (
            dict(avoidance={"desired_distance": 0.4, "scan_spacing": 1.0, "safety_distance": 0.35}),
            "avoidance.scan_spacing",
            "missed",
        ),
        (
            dict(avoidance={"hard_braking_acceleration": 6.0}),
            "avoidance.hard_braking_acceleration",
            "allows only",
        ),
        (dict(guidance={"kd_xy": 400.0}), "guidance.kd_xy", "unstable"),
        (dict(vehicle={"max_thrust": 18.0}), "guidance.max_vertical_acceleration", "climbs"),
        (dict(mpc={"horizon": 3}), "mpc.horizon", "shorter than"),
    ],
)
def test_limits_the_vehicle_cannot_honour_are_refused(kwargs, field, text):
    with pytest.raises(ConfigError, match=text) as exc:
        ControllerConfig(**kwargs)
    if field:
        assert exc.value.field is not None
        assert any(f == exc.value.field for f in field.split("|")), exc.value.field


def test_safety_distance_must_exceed_the_vehicle():
    with pytest.raises(ConfigError, match="vehicle's radius") as exc:
        ControllerConfig(avoidance={"desired_distance": 1.2, "safety_distance": 0.25})
    assert exc.value.field == "avoidance.safety_distance"


def test_defaults_round_trip_through_toml(tmp_path):
    cfg = ControllerConfig()
    assert ControllerConfig.from_dict(cfg.to_dict()) == cfg
