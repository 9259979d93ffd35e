"""The mission suite: a shortened wall mission per law, the table and the summary fields."""

from __future__ import annotations

import json

from benchmarks import missions
from mpc_teleop.laws import available_laws


def test_short_wall_mission_every_law(tmp_path) -> None:
    rc = missions.main(["--missions", "wall", "--duration", "5", "--out", str(tmp_path), "--no-progress"])
    assert rc == 0
    data = json.loads((tmp_path / "missions.json").read_text())
    rows = data["missions"]
    assert [r["law"] for r in rows] == data["settings"]["laws"]
    assert {r["law"].split("/")[0] for r in rows} == set(available_laws())
    for r in rows:
        assert r["scenario"] == "wall"
        assert r["duration_s"] == 5.0
        # the fields of mpc-teleop sim's summary.json are all there
        for key in missions.TABLE_COLUMNS:
            assert key in r
        assert r["collisions"] == 0 and r["safety_breaches"] == 0
        # in 5 s the MAV leaves the start at the operator's speed: it has moved along the wall
        assert 0.0 < r["final_progress"] < 0.5
        assert 0.5 < r["max_speed_mps"] < 1.2
    table = (tmp_path / "missions.md").read_text()
    assert "| wall | analytic |" in table
    assert (tmp_path / "missions_wall.png").stat().st_size > 10_000
    assert (tmp_path / "missions" / "wall-analytic" / "summary.json").exists()


def test_unknown_mission_is_a_clear_error(tmp_path) -> None:
    import pytest

    with pytest.raises(SystemExit, match="unknown mission"):
        missions.main(["--missions", "hangar", "--out", str(tmp_path), "--no-progress"])
