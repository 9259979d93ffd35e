import pytest

from mpc_teleop.errors import ConfigError
from mpc_teleop.params import AvoidanceParams, ControllerConfig, SpeedParams, VehicleParams


def test_defaults_are_valid_and_documented_values():
    cfg = ControllerConfig()
    assert cfg.timestep == 0.01
    assert cfg.avoidance.safety_distance < cfg.avoidance.desired_distance < cfg.avoidance.activation_distance


@pytest.mark.parametrize(
    ("factory", "field", "text"),
    [
        (lambda: SpeedParams(filter_alpha=1.5), "filter_alpha", "[0.0, 1.0]"),
        (lambda: SpeedParams(max_speed=float("nan")), "max_speed", "allowed range"),
        (lambda: AvoidanceParams(braking_acceleration=0.0), "braking_acceleration", "(0.0"),
        (lambda: SpeedParams(max_speed="fast"), "max_speed", "expected a number"),
    ],
)
def test_bad_value_names_field_value_and_range(factory, field, text):
    with pytest.raises(ConfigError) as exc:
        factory()
    assert field in str(exc.value) and text in str(exc.value)


def test_distances_must_be_ordered():
    with pytest.raises(ConfigError, match="safety_distance < desired_distance < activation_distance"):
        AvoidanceParams(desired_distance=0.5, safety_distance=0.6)


def test_thrust_must_lift_the_vehicle():
    with pytest.raises(ConfigError, match="weight"):
        VehicleParams(mass=2.0, max_thrust=15.0)


def test_toml_round_trip_and_unknown_keys(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('law = "analytic"\n[avoidance]\ndesired_distance = 1.5\n[speed]\nmax_speed = 0.8\n')
    cfg = ControllerConfig.from_toml(p)
    assert cfg.avoidance.desired_distance == 1.5 and cfg.speed.max_speed == 0.8
    p.write_text("[avoidance]\ndesired_distanse = 1.5\n")
    with pytest.raises(ConfigError, match="unknown key 'avoidance.desired_distanse'"):
        ControllerConfig.from_toml(p)
    p.write_text("[avoidance\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        ControllerConfig.from_toml(p)
    with pytest.raises(ConfigError, match="not found"):
        ControllerConfig.from_toml(tmp_path / "missing.toml")
