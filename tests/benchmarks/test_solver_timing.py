import json

from benchmarks import solver_timing


def test_quick_run_writes_the_table_and_json(tmp_path, capsys):
    assert solver_timing.main(["--quick", "--cpus", "1", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "solver_timing.json").read_text())
    rows = data["rows"]
    assert {r["solver"] for r in rows} == {"osqp", "daqp"}
    for r in rows:
        assert r["cpus"] == 1 and r["steps"] > 0 and r["step_p50_ms"] <= r["step_p99_ms"] <= r["step_max_ms"]
    daqp = next(r for r in rows if r["solver"] == "daqp")
    assert daqp["first_input_err_max"] < 1e-9  # daqp against itself
    assert "| solver |" in capsys.readouterr().out or "solver" in (tmp_path / "solver_timing.md").read_text()
