"""The README and the documentation say what the code does: the configuration reference lists every
parameter with its current default, and the README's API example runs."""

import dataclasses
import re
import subprocess
import sys
from pathlib import Path

import pytest

from mpc_teleop import params

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
CONFIGURATION = (ROOT / "docs" / "configuration.md").read_text()
GROUPS = {
    "speed": params.SpeedParams,
    "avoidance": params.AvoidanceParams,
    "guidance": params.GuidanceParams,
    "yaw": params.YawParams,
    "vehicle": params.VehicleParams,
    "mpc": params.MpcParams,
}


@pytest.mark.parametrize("group", list(GROUPS))
def test_every_parameter_is_documented_with_its_default(group):
    section = CONFIGURATION.split(f"`[{group}]`", 1)[1].split("\n\n`[", 1)[0]
    for f in dataclasses.fields(GROUPS[group]):
        row = re.search(rf"^\| `{f.name}` \| `([^`]*)` \|", section, re.M)
        assert row, f"{group}.{f.name} missing from docs/configuration.md"
        assert row.group(1) == str(f.default), (
            f"{group}.{f.name}: docs/configuration.md says {row.group(1)}, code {f.default}"
        )


def test_the_simulators_rig_is_documented_with_its_defaults():
    from hardware.sim.camera import StereoRig
    from hardware.sim.rig import CameraRig

    for group, cls in (("rig", CameraRig), ("rig.pair", StereoRig)):
        section = CONFIGURATION.split(f"`[{group}]`", 1)[1].split("\n\n`[", 1)[0]
        for f in dataclasses.fields(cls):
            row = re.search(rf"^\| `{f.name}` \| `([^`]*)` \|", section, re.M)
            assert row, f"{group}.{f.name} missing from docs/configuration.md"
            default = "(StereoRig(),)" if f.name == "pairs" else str(f.default)
            assert row.group(1) == default, f"{group}.{f.name}: documented {row.group(1)}, code {default}"
    assert CameraRig().pairs == (StereoRig(),)


def test_top_level_defaults():
    cfg = params.ControllerConfig()
    assert f"| `law` | `{cfg.law}` |" in CONFIGURATION
    assert f"| `timestep` | `{cfg.timestep}` |" in CONFIGURATION


def test_readme_shows_the_two_commands():
    assert "mpc-teleop sim wall" in README and "python -m pytest" in README


def test_readme_links_point_at_files():
    for target in re.findall(r"\]\(([^)#]+)\)", README):
        if "://" not in target:
            assert (ROOT / target).exists(), f"README links to {target}, which does not exist"


def test_readme_api_example_runs_and_stops_before_the_wall(tmp_path):
    blocks = re.findall(r"```python\n(.*?)```", README, re.S)
    assert blocks, "the README has no Python example"
    script = tmp_path / "example.py"
    script.write_text(blocks[0])
    done = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr
    stopped = re.search(r"stopped (-?[\d.]+) m before the wall", done.stdout)
    assert stopped, done.stdout
    d_des = params.AvoidanceParams().desired_distance
    assert abs(float(stopped.group(1)) - d_des) < 0.1
