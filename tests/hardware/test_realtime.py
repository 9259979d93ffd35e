"""A simulated mission paced to the wall clock on the perceived map: the camera's frames are
rendered and mapped off the control thread, the loop keeps its periods while they are, and the
late periods are counted and reported (summary, console). Nothing here asserts a wall-clock figure
beyond the periods having run."""

from __future__ import annotations

import json
import time

import pytest

from hardware.cli import main
from hardware.gui import RealtimePacer


def test_a_late_period_is_counted_and_the_schedule_does_not_slip() -> None:
    pacer = RealtimePacer(0.01, tolerance=0.002)
    for k in range(5):
        pacer.wait(k * 0.01)
    time.sleep(0.05)  # a stall of five periods
    for k in range(5, 12):
        pacer.wait(k * 0.01)
    s = pacer.stats()
    assert s["paced_steps"] == 12
    # the period after the stall starts late, and the backlog behind it runs at once, late too;
    # the clock is caught up before the end
    assert 1 <= s["late_steps"] <= 7
    assert s["max_lateness_ms"] >= 30.0
    assert s["period_max_ms"] >= 40.0


@pytest.mark.parametrize("state", ["truth", "estimated"])
def test_realtime_perceived_map_keeps_the_loop_running_while_frames_are_processed(
    tmp_path, capsys, state: str
) -> None:
    out = tmp_path / "run"
    # the inspection pair alone: the loop against one pair's frames (the recommended rig renders two)
    args = ["sim", "wall", "--map", "perceived", "--state", state, "--realtime", "--start", "air"]
    args += ["--rig", "inspection"]
    args += ["--duration", "2.0", "--no-plots", "--quiet", "--no-log", "--out", str(out)]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    printed = capsys.readouterr().out
    # the late-step count is reported, in the summary and on the console
    assert isinstance(summary["late_steps"], int) and summary["late_steps"] >= 0
    assert "late_steps" in printed
    rt = summary["realtime"]
    assert rt["paced_steps"] >= 200 and rt["late_steps"] == summary["late_steps"]
    assert rt["period_p50_ms"] > 0 and rt["period_p99_ms"] >= rt["period_p50_ms"]
    frames = summary["frame_worker"]
    # frames were rendered and mapped (the map's chain took them) and delivered to the loop...
    assert frames["frames_delivered"] >= 2 and frames["frames_failed"] == 0
    assert summary["perception"]["frames"] >= 2
    # ...while control periods kept running: a rendered and mapped frame takes longer than one
    # 10 ms period, and the loop did not wait for it
    assert frames["periods_during_frames"] >= frames["frames_delivered"]
    assert summary["duration_s"] == pytest.approx(2.0, abs=0.015)
    assert summary["collisions"] == 0
    if state == "estimated":  # the odometry took the rendered frames, late by their rendering
        assert summary["vo_frames"] >= 2
