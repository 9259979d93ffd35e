"""The core install: ``pip install .`` without extras into a fresh virtual environment, then the
command line as a user runs it.

This test builds and installs the package (about a minute with a warm pip cache, longer on a
fresh machine, which downloads the core dependencies from the package index). It is marked
``install`` and ``slow``; ``-m "not install"`` leaves it out of a quick local run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
#: what the extras bring: none may be in the core install
EXTRA_MODULES = ("websockets", "roslibpy", "mcap", "foxglove", "edt", "pygame", "dask", "playwright")


@pytest.fixture(scope="module")
def core_env(tmp_path_factory: pytest.TempPathFactory) -> Path:
    env_dir = tmp_path_factory.mktemp("core-venv")
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    # the running interpreter's pip installs into the new environment (no pip bootstrap in it)
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "-q", str(ROOT)],
        check=True, timeout=900, capture_output=True, text=True,
    )  # fmt: skip
    return env_dir


def run(env_dir: Path, *args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run(
        [str(env_dir / "bin" / "mpc-teleop"), *args], capture_output=True, text=True, timeout=300, cwd=cwd,
        env=env,
    )  # fmt: skip


@pytest.mark.install
@pytest.mark.slow
def test_core_install_runs_help_and_a_short_simulation(core_env: Path, tmp_path: Path) -> None:
    python = core_env / "bin" / "python"
    probe = subprocess.run(
        [str(python), "-c", "import importlib.util as u, json, sys; "
         f"print(json.dumps({{m: u.find_spec(m) is not None for m in {EXTRA_MODULES!r}}}))"],
        capture_output=True, text=True, check=True, cwd=tmp_path,
    )  # fmt: skip
    present = json.loads(probe.stdout)
    assert not any(present.values()), f"an extra leaked into the core install: {present}"

    help_ = run(core_env, "--help", cwd=tmp_path)
    assert help_.returncode == 0, help_.stderr
    for command in ("sim", "fly", "sitl", "replay"):
        assert command in help_.stdout

    sim = run(
        core_env, "sim", "wall", "--duration", "2", "--no-plots", "--out", str(tmp_path / "run"), cwd=tmp_path
    )
    assert sim.returncode == 0, sim.stderr
    assert "Traceback" not in sim.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["duration_s"] == pytest.approx(2.0, abs=0.02)
    assert "mission log skipped" in sim.stderr and "mpc-teleop[gui]" in sim.stderr

    # a feature of a missing extra: one line naming the extra, exit status 2
    mcap = tmp_path / "some.mcap"
    mcap.write_bytes(b"\x89MCAP0\r\n")  # the file exists: reading it is what needs the extra
    for args, extra in (
        (("sim", "wall", "--duration", "1", "--no-plots", "--gui"), "gui"),
        (("replay", str(mcap), "--law", "mpc"), "gui"),
    ):
        out = (
            run(core_env, *args, "--out", str(tmp_path / "x"), cwd=tmp_path)
            if args[0] == "sim"
            else run(core_env, *args, cwd=tmp_path)
        )
        assert out.returncode == 2, (args, out.stderr)
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and f"mpc-teleop[{extra}]" in lines[0], (args, out.stderr)
