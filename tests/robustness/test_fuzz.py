"""The fuzz generators of benchmarks/fuzz.py with small counts: every entry point keeps its
contract on seeded malformed input (the script runs the same at scale)."""

from __future__ import annotations

import random
import threading

from benchmarks import fuzz
from hardware.cli import MAX_MESSAGE, main


def _clean(row: dict) -> None:
    for key in ("invalid_accepted", "valid_refused", "raises", "hangs", "long_messages"):
        assert row[key] == 0, (key, row)


def test_trajectory_files():
    row = fuzz.fuzz_trajectories(150, seed=11)
    _clean(row)
    assert row["valid"] > 10 and row["invalid"] > 100


def test_configuration_files():
    row = fuzz.fuzz_configs(300, seed=12)
    _clean(row)
    assert row["valid"] > 20 and row["invalid"] > 200


def test_corrupted_logs_and_replays():
    row = fuzz.fuzz_logs(40, seed=13, replays=4)
    _clean(row)


def test_wrong_arguments_of_every_subcommand_in_process(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MPC_TELEOP_REPORT_DIR", str(tmp_path / "reports"))
    cases = fuzz.cli_cases(tmp_path)
    commands = {c for c, _ in cases if c}
    assert {"fly", "joystick", "replay", "sim", "sitl", "trajectory"} <= commands
    rng = random.Random(14)
    picked = [c for c in cases if c[0] in ("", "trajectory")] + rng.sample(cases, 40)
    for _, argv in picked:
        result: list[int] = []
        t = threading.Thread(target=lambda argv=argv, result=result: result.append(main(argv)), daemon=True)
        t.start()
        t.join(60.0)
        assert result, f"{argv} hung"
        err = capsys.readouterr().err.strip()
        assert result[0] == 2, (argv, result[0], err)
        assert "\n" not in err and len(err) <= MAX_MESSAGE and "Traceback" not in err, (argv, err)
