import json

from benchmarks import solver_timing


def test_quick_run_writes_the_table_and_json(tmp_path, capsys):
    assert solver_timing.main(["--quick", "--cpus", "1", "--replays", "1", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "solver_timing.json").read_text())
    rows = data["rows"]
    assert [r["solver"] for r in rows] == ["analytic", "daqp", "osqp"]
    for r in rows:
        assert r["cpus"] == 1 and r["steps"] > 0 and r["step_p50_ms"] <= r["step_p99_ms"] <= r["step_max_ms"]
    analytic, daqp, osqp = rows
    assert analytic["p99_vs_analytic"] == 1.0
    assert daqp["p99_vs_analytic"] == daqp["step_p99_ms"] / analytic["step_p99_ms"]
    assert daqp["solve_p50_ms"] <= daqp["solve_p99_ms"] < daqp["step_max_ms"] + 1e-9
    # daqp and quadprog are both exact at their active set; OSQP at its tolerance is not
    assert daqp["first_input_err_max"] < 1e-4
    assert osqp["first_input_err_max"] > daqp["first_input_err_max"]
    assert daqp["fallbacks"] == 0
    # the replays sent the flights' commands again
    for r in rows:
        assert r["replay_same"] is True and 0 < r["replay_cpu_p50_ms"] <= r["replay_cpu_p99_ms"]
    # the slowest 1 % of the steps against all of them, by situation
    for r in rows:
        tail = r["tail"]
        assert tail["steps"] == r["steps"] and 0 < tail["tail_steps"] <= 0.02 * r["steps"] + 1
        assert all(0.0 <= v <= 1.0 for k, v in tail.items() if k.startswith(("tail_", "all_")) and k != "tail_steps")
        assert tail["all_first_two_steps"] == 2 / r["steps"]
    assert rows[0]["tail"]["all_iterations_4_or_more"] == 0.0  # the analytic law solves nothing
    assert daqp["tail"]["all_obstacle_ahead"] > 0.2  # the wall mission's approaches
    out = capsys.readouterr().out
    assert "| solver |" in out and "| obstacle_ahead |" in out
