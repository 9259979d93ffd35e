"""The README's configuration reference lists every parameter with its current default."""

import dataclasses
import re
from pathlib import Path

import pytest

from mpc_teleop import params

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()
GROUPS = {
    "speed": params.SpeedParams,
    "avoidance": params.AvoidanceParams,
    "guidance": params.GuidanceParams,
    "yaw": params.YawParams,
    "vehicle": params.VehicleParams,
}


@pytest.mark.parametrize("group", list(GROUPS))
def test_every_parameter_is_documented_with_its_default(group):
    section = README.split(f"`[{group}]`", 1)[1].split("\n\n`[", 1)[0]
    for f in dataclasses.fields(GROUPS[group]):
        row = re.search(rf"^\| `{f.name}` \| `([^`]*)` \|", section, re.M)
        assert row, f"{group}.{f.name} missing from the README"
        assert row.group(1) == str(f.default), (
            f"{group}.{f.name}: README says {row.group(1)}, code {f.default}"
        )


def test_top_level_defaults():
    cfg = params.ControllerConfig()
    assert f"| `law` | `{cfg.law}` |" in README
    assert f"| `timestep` | `{cfg.timestep}` |" in README


def test_readme_shows_the_two_commands():
    assert "mpc-teleop sim wall" in README and "python -m pytest" in README
