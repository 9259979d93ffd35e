"""The command line's error policy: a user's mistake is one line naming the file or option, exit 2,
found before anything is flown; a defect is one line pointing at a written report, exit 1."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest

from hardware import cli
from hardware.cli import MAX_MESSAGE, main


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    assert len(err) <= MAX_MESSAGE, len(err)
    return err


def _fifo(tmp_path: Path, name: str) -> Path:
    p = tmp_path / name
    os.mkfifo(p)
    return p


def _run_with_watchdog(argv: list[str], seconds: float = 60.0) -> int:
    """main(argv), failing the test instead of hanging when it blocks (a FIFO opened for reading)."""
    result: list[int] = []
    t = threading.Thread(target=lambda: result.append(main(argv)), daemon=True)
    t.start()
    t.join(seconds)
    assert result, f"{argv} hung"
    return result[0]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["trajectory", "check", "{dir}"], "is a directory"),
        (["sim", "wall", "--config", "{dir}"], "--config: {dir}: is a directory"),
        (["sim", "wall", "--trajectory", "{dir}"], "is a directory"),
        (["sim", "wall", "--out", "{file}/sub"], "--out {file}/sub: {file} is a file, not a directory"),
        (["sim", "wall", "--out", "{file}"], "exists and is not a directory"),
        (["sim", "wall", "--out", "{dir}", "--log", "{dir}"], "--log {dir}: is a directory"),
        (["sim", "wall", "--duration", "inf"], "--duration: inf: allowed range"),
        (["sim", "wall", "--duration", "0.001"], "--duration: 0.001: allowed range"),
        (["sim", "wall", "--duration", "nan"], "allowed range"),
        (["sim", "wall", "--seed", "-1"], "--seed: -1: allowed range"),
        (
            ["fly", "--trajectory", "scenario:wall", "--system", "-5"],
            "--system: -5: allowed range is [1, 255]",
        ),
        (["fly", "--trajectory", "scenario:wall", "--hover-thrust", "2"], "--hover-thrust"),
        (["fly", "--trajectory", "scenario:wall", "--out", "{file}/x"], "is a file, not a directory"),
        (["fly", "--trajectory", "{dir}", "--map", "scenario:wall"], "is a directory"),
        (["joystick", "--keyboard", "--duration", "0.1"], "--keyboard needs a terminal"),
        (["joystick", "--rate", "1e9"], "--rate"),
        (["sitl", "--attitude-hz", "-3"], "--attitude-hz"),
        (["sitl", "--out", "{file}/y"], "is a file, not a directory"),
        (["replay", "{dir}", "--law", "analytic"], "is a directory"),
        (["replay", "{file}", "--law", "analytic"], "not a readable MCAP mission log"),
        (["trajectory", "export", "wall", "{dir}"], "FILE {dir}: is a directory"),
        (["trajectory", "export", "wall", "{file}/t.csv"], "is a file, not a directory"),
        (["trajectory"], "required"),
        (["nonsense"], "invalid choice"),
        (["sim", "wall", "--bogus"], "unrecognized arguments: --bogus"),
    ],
)
def test_user_errors_are_one_line_exit_2(tmp_path, capsys, argv, message):
    plain = tmp_path / "plain.txt"
    plain.write_text("not a log\n")
    fill = {"dir": str(tmp_path), "file": str(plain)}
    assert main([a.format(**fill) for a in argv]) == 2
    assert message.format(**fill) in _one_error_line(capsys)


@pytest.mark.parametrize(
    "argv",
    [
        ["trajectory", "check", "{fifo}"],
        ["sim", "wall", "--config", "{fifo}"],
        ["replay", "{fifo}", "--law", "analytic"],
        ["fly", "--trajectory", "{fifo}", "--map", "scenario:wall"],
    ],
)
def test_a_fifo_is_refused_not_waited_on(tmp_path, capsys, argv):
    fifo = _fifo(tmp_path, "pipe")
    assert _run_with_watchdog([a.format(fifo=fifo) for a in argv]) == 2
    assert "not a regular file" in _one_error_line(capsys)


def test_outputs_are_checked_before_the_flight(tmp_path, capsys):
    """replay refuses its --out under a regular file at once, not after re-flying the mission."""
    run = tmp_path / "run"
    assert (
        main(
            [
                "sim",
                "wall",
                "--law",
                "analytic",
                "--duration",
                "0.5",
                "--no-plots",
                "--quiet",
                "--out",
                str(run),
            ]
        )
        == 0
    )
    capsys.readouterr()
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    calls: list[object] = []
    import hardware.commands.replay as replay_cmd

    original = replay_cmd.replay
    replay_cmd.replay = lambda *a, **k: calls.append(a) or original(*a, **k)  # type: ignore[assignment]
    try:
        code = main(["replay", str(run / "mission.mcap"), "--law", "analytic", "--out", str(plain / "x")])
    finally:
        replay_cmd.replay = original  # type: ignore[assignment]
    assert code == 2 and not calls
    assert "is a file, not a directory" in _one_error_line(capsys)


def test_a_defect_prints_one_line_and_writes_a_report(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv(cli.REPORT_DIR_ENV, str(tmp_path / "reports"))
    import hardware.commands.trajectory as trajectory_cmd

    def broken(args):
        raise KeyError("x" * 10_000)

    monkeypatch.setattr(trajectory_cmd, "run", broken)
    assert main(["trajectory", "check", "whatever.csv"]) == 1
    err = _one_error_line(capsys)
    assert "internal error: KeyError" in err and "full report: " in err
    report = Path(err.split("full report: ", 1)[1])
    assert report.is_file() and "Traceback" in report.read_text() and "broken" in report.read_text()


def test_help_still_exits_zero(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["sim", "--help"])
    assert exc.value.code == 0
