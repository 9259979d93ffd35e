"""The simulation benchmark runs end to end in its quick form and writes its table and JSON."""

from __future__ import annotations

import json

from benchmarks import simulation


def test_quick_simulation_benchmark_writes_both_renderers_and_the_truth_mission(tmp_path) -> None:
    assert simulation.main(["--quick", "--no-full-stack", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "simulation.json").read_text())
    rows = {(r["resolution"], r["renderer"]): r for r in data["rendering"]}
    for res in ("640x480", "320x240"):
        assert rows[(res, "embree")]["n"] == 6 and rows[(res, "numpy")]["n"] == 2
        assert rows[(res, "embree")]["p50_ms"] > 0 and rows[(res, "numpy / embree (p50, p95)")]["p50_ms"] > 0
    stages = {(r["resolution"], r["stage"]): r["cpu_ms"] for r in data["render_stages"]}
    cast = stages[("640x480", "kernel on one thread: Embree rays + exact hits (cast only)")]
    assert stages[("640x480", "kernel on one thread")] > cast > 0
    assert stages[("640x480", "whole pair (render, every thread)")] > 0
    (truth,) = data["missions"]
    assert truth["simulated_s"] == 3.0 and truth["collisions"] == 0 and truth["real_time_factor"] > 0
    assert "--no-full-stack" in data["command"]
    assert "| 640x480 | embree |" in (tmp_path / "simulation.md").read_text()


def test_poses_follow_the_wall_and_the_aisles() -> None:
    views = simulation.poses(6)
    assert len(views) == 6
    xs = [float(p[0]) for p, *_ in views]
    assert min(xs) >= 5.0 and max(xs) <= 20.0  # inside the warehouse, along both paths


def test_the_realtime_row_reports_the_late_steps_and_the_period() -> None:
    # 5 s: the frame worker's process starts, loads its kernels and maps a first frame in about 2 s
    row = simulation.realtime_mission(5.0)
    assert row["exit_status"] == 0, row.get("error")
    assert isinstance(row["late_steps"], int) and row["late_steps"] >= 0
    assert row["paced_steps"] >= 480
    assert 0 < row["period_p50_ms"] <= row["period_p99_ms"] <= row["period_max_ms"]
    assert row["frames_delivered"] >= 1 and row["collisions"] == 0
