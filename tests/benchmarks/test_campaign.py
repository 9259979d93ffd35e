"""The safety campaign: cases from seeds, the breach verdict, resuming, Dask, and replay."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks import campaign
from benchmarks import campaign_worlds as cw
from mpc_teleop.params import ControllerConfig


def test_a_case_is_a_function_of_its_seed() -> None:
    assert cw.make_case(7) == cw.make_case(7)
    assert cw.make_case(7) != cw.make_case(8)


def test_cases_cover_every_kind_of_obstacle_operator_and_condition() -> None:
    specs = [cw.make_case(s) for s in range(150)]
    kinds = {o.kind for c in specs for o in c.obstacles}
    assert kinds == {"on_path", "beside", "overhead", "inside_act", "inside_safe"}
    assert {c.operator for c in specs} == {"full", "hesitant", "reverse"}
    share = np.mean([c.nominal for c in specs])
    assert 0.2 < share < 0.5
    for c in specs:
        assert 10.0 <= c.duration <= 20.0
        assert 0.0 <= c.command_latency <= 0.05 + 1e-12
        if c.nominal:
            assert c.position_noise == 0 and c.command_latency == 0 and c.sensor_range == float("inf")


def test_start_obstacles_lie_where_they_are_meant_to() -> None:
    seen = {"inside_act": 0, "inside_safe": 0}
    for seed in range(150):
        c = cw.make_case(seed)
        start = np.asarray(c.vertices[0])
        for o in c.obstacles:
            d = float(o.primitive("o").signed_distance(start[None, :])[0])
            if o.kind == "inside_act":
                assert 1.2 < d < 3.0, (seed, d)
                seen["inside_act"] += 1
            elif o.kind == "inside_safe":
                assert 0.3 < d < 0.6, (seed, d)
                seen["inside_safe"] += 1
            else:
                assert d > 0.35, (seed, o.kind, d)
    assert min(seen.values()) > 5


def _series(clearance: list[float], mapped: list[float] | None = None) -> dict[str, np.ndarray]:
    n = len(clearance)
    zero = np.zeros(n)
    return {
        "clearance_true": np.array(clearance),
        "clearance_map": np.array(clearance if mapped is None else mapped),
        "avoidance_active": zero,
        "speed": zero,
        "operator_speed": zero,
        "emergency": zero,
    }


def _summary(clearance: list[float]) -> dict:
    return {
        "min_obstacle_distance_m": min(clearance),
        "collisions": 0,
        "fallbacks": 0,
        "emergency_steps": 0,
        "stop_distances_m": [],
        "final_progress": 0.0,
        "avoidance_active_s": 0.0,
        "step_time_p50_ms": 0.1,
        "step_time_p99_ms": 0.2,
    }


def test_breach_verdict_by_hand() -> None:
    cfg = ControllerConfig()  # d_safe = 0.6 m
    spec = cw.make_case(0)
    outside = [2.0, 1.0, 0.59, 0.8]
    rec = cw.assess(spec, cfg, _series(outside), _summary(outside))
    assert rec["breach"] and rec["breach_steps"] == 1 and rec["failed"]
    clean = [2.0, 1.0, 0.61, 0.8]
    assert not cw.assess(spec, cfg, _series(clean), _summary(clean))["breach"]
    # starting inside d_safe: closer than the start by more than the vehicle's reaction (3 mm) is
    # a breach; what it came closer is recorded either way
    assert cw.DEEPER_TOLERANCE == 0.003
    inside = [0.45, 0.449, 0.5, 0.9]
    rec = cw.assess(spec, cfg, _series(inside), _summary(inside))
    assert not rec["breach"] and rec["deeper_than_start_m"] == pytest.approx(0.001)
    deeper = [0.45, 0.446, 0.5]
    rec = cw.assess(spec, cfg, _series(deeper), _summary(deeper))
    assert rec["breach"] and rec["deeper_than_start_m"] == pytest.approx(0.004)
    # an obstacle the map shows only at the third step: the drift before is reported, not a breach;
    # closer than where the MAV was then is
    late = [0.45, 0.448, 0.447, 0.46, 0.5]
    mapped = [np.inf, np.inf, 0.44, 0.46, 0.5]
    rec = cw.assess(spec, cfg, _series(late, mapped), _summary(late))
    assert not rec["breach"] and rec["deeper_before_mapped_m"] == pytest.approx(0.003)
    late_deeper = [0.45, 0.448, 0.447, 0.443, 0.5]
    rec = cw.assess(spec, cfg, _series(late_deeper, mapped), _summary(late_deeper))
    assert rec["breach"] and rec["breach_steps"] == 1
    assert not rec["unobserved_start"]
    # a map that never shows it inside d_safe (out of view, or nearer than the stereo reaches):
    # outside what the avoidance can act on, counted apart, its drift reported, not a pass
    unseen = [0.45, 0.44, 0.43, 0.5]
    rec = cw.assess(spec, cfg, _series(unseen, [3.0] * 4), _summary(unseen))
    assert rec["unobserved_start"] and not rec["breach"] and not rec["failed"]
    assert rec["deeper_than_start_m"] == pytest.approx(0.02) and rec["mapped_inside_at_s"] is None
    crash = {**_summary(unseen), "collisions": 1}
    assert cw.assess(spec, cfg, _series(unseen, [3.0] * 4), crash)["failed"]
    rows, failing = campaign.aggregate([{**rec, "law": "analytic", "stack": "full"}], ["analytic"])
    full = next(r for r in rows if r["conditions"] == "full stack")
    assert full["unobserved_starts"] == 1 and full["breaches"] == 0
    assert full["deepest_unobserved_start_m"] == pytest.approx(0.02)
    assert failing["analytic"]["unobserved_start"] == [0]
    # a map that shows the MAV inside d_safe where it is clear by more than the maps' error
    clear = [1.5, 1.5, 1.5, 1.5]
    rec = cw.assess(spec, cfg, _series(clear, [1.5, 0.4, 0.4, 1.5]), _summary(clear))
    assert rec["map_false_inside_s"] == pytest.approx(2 * cfg.timestep) and not rec["failed"]
    assert cw.assess(spec, cfg, _series(clear), _summary(clear))["map_false_inside_s"] == 0.0


def test_the_full_stack_rig_looks_along_every_leg() -> None:
    for seed in range(40):
        spec = cw.make_case(seed)
        scenario = cw.build(spec)[0]
        rig = cw.campaign_rig(spec, scenario)
        assert rig.pairs[0].yaw == 0.0 and rig.odometry == 0 and 1 <= len(rig.pairs) <= 4
        quarter = np.radians(rig.pairs[0].fov_deg) / 4
        for yaw in cw.leg_yaws(spec, scenario):
            assert (
                min(abs(np.remainder(yaw - p.yaw + np.pi, 2 * np.pi) - np.pi) for p in rig.pairs) <= quarter
            )
    # seed 0's path heads 83 degrees right of the nose (absolute yaw 0): a pair looks there
    spec = cw.make_case(0)
    yaws = [np.degrees(p.yaw) for p in cw.campaign_rig(spec, cw.build(spec)[0]).pairs]
    assert yaws == [0.0, pytest.approx(-82.9, abs=0.1)]


def test_the_full_stack_hall_encloses_the_flight_volume() -> None:
    spec = cw.make_case(3)
    scenario, world, _ = cw.build(spec)
    from hardware.sim.world import World

    hall = World(cw.hall(world.bounds), world.bounds)
    d = hall.signed_distance(scenario.trajectory.position)
    assert np.all(d >= 1.0)  # the path stays clear of the walls: they do not enter the verdict
    lo, hi = (np.asarray(b) for b in world.bounds)
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    # just past each face of the flight volume is solid: whichever way a camera looks, it ends on
    # a surface (a backdrop for the stereo), and there is no gap at the faces' joints
    for axis in range(3):
        for sign in (-1.0, 1.0):
            p = mid.copy()
            p[axis] += sign * (half[axis] + 0.1)
            assert hall.signed_distance(p[None, :])[0] <= 0.0, (axis, sign)
    corner = hi + 0.1
    assert hall.signed_distance(corner[None, :])[0] <= 0.0
    assert len(hall.obstacles) == 6


def test_rest_distances_count_a_stall_while_braking() -> None:
    n = 200
    s = {
        "clearance_true": np.full(n, 2.5),
        "avoidance_active": np.ones(n),
        "speed": np.full(n, 0.01),
        "operator_speed": np.full(n, 1.0),
        "emergency": np.zeros(n),
    }
    s["speed"][:100] = 0.5  # moving, then 1 s at rest
    assert cw.rest_distances(s, 0.01) == [2.5]
    # waiting because the path ahead is not seen is no stop before an obstacle
    from mpc_teleop.laws.base import REASON_CODES, Reason

    s["reason_code"] = np.full(n, REASON_CODES[Reason.PATH_NOT_SEEN])
    assert cw.rest_distances(s, 0.01) == []
    s["reason_code"][:] = REASON_CODES[Reason.BRAKING_ENVELOPE]
    assert cw.rest_distances(s, 0.01) == [2.5]


def test_campaign_resumes_without_flying_again(tmp_path) -> None:
    base = ["--out", str(tmp_path), "--scheduler", "sync", "--laws", "analytic", "--no-progress"]
    assert campaign.main(["--missions", "2", *base, "--no-plots"]) == 0
    store = tmp_path / "campaign" / "flights.jsonl"
    first = store.read_text().splitlines()
    assert [json.loads(x)["seed"] for x in first] == [0, 1]
    assert campaign.main(["--missions", "3", *base]) == 0
    lines = store.read_text().splitlines()
    assert lines[:2] == first  # seeds 0 and 1 were not flown again
    assert [json.loads(x)["seed"] for x in lines] == [0, 1, 2]
    data = json.loads((tmp_path / "campaign.json").read_text())
    rows = {r["conditions"]: r for r in data["table"]}
    assert rows["all"]["flights"] == 3
    assert set(data["failing_seeds"]["analytic"]) >= {"breach", "collision", "fallback", "nominal_failures"}
    assert (tmp_path / "campaign_histograms.png").exists()
    # a line cut short by an interruption is ignored and its flight done again
    store.write_text("\n".join(lines[:2]) + '\n{"seed": 2, "la')
    assert campaign.main(["--missions", "3", *base, "--no-plots"]) == 0
    assert len(campaign.load_done(store)) == 3


@pytest.mark.slow
def test_two_worker_local_cluster(tmp_path) -> None:
    args = [
        "--missions",
        "2",
        "--out",
        str(tmp_path),
        "--laws",
        "analytic",
        "--workers",
        "2",
        "--no-progress",
    ]
    assert campaign.main([*args, "--no-plots"]) == 0
    recs = [json.loads(x) for x in (tmp_path / "campaign" / "flights.jsonl").read_text().splitlines()]
    assert sorted(r["seed"] for r in recs) == [0, 1]
    assert all(r["law"] == "analytic" and "error" not in r for r in recs)
    # the same seed flown in this process gives the same flight
    again, _ = cw.fly(cw.make_case(0), ControllerConfig(law="analytic"), "analytic")
    mine = next(r for r in recs if r["seed"] == 0)
    assert again["min_obstacle_distance_m"] == pytest.approx(mine["min_obstacle_distance_m"], abs=1e-9)


def test_replay_writes_what_sim_writes(tmp_path) -> None:
    assert campaign.main(["--replay", "3", "--law", "analytic", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["seed"] == 3 and summary["campaign"]["seed"] == 3
    assert (tmp_path / "series.csv").exists()
    assert (tmp_path / "speed_distance.png").exists()
    flown = []

    def fake_fly(spec, config, label, full_stack=False):
        flown.append((label, config.law, full_stack))
        raise SystemExit("flown")

    import benchmarks.campaign_worlds

    monkey = pytest.MonkeyPatch()
    with monkey.context() as m:
        m.setattr(benchmarks.campaign_worlds, "fly", fake_fly)
        with pytest.raises(SystemExit, match="flown"):
            campaign.main(["--replay", "3", "--full-stack", "--out", str(tmp_path)])
        # the law as the campaign's table and its failing-seed lines name it
        with pytest.raises(SystemExit, match="flown"):
            campaign.main(["--replay", "3", "--law", "mpc", "--out", str(tmp_path)])
        with pytest.raises(SystemExit, match="flown"):
            campaign.main(["--replay", "3", "--law", "mpc/osqp", "--out", str(tmp_path)])
    assert flown == [("analytic", "analytic", True), ("mpc", "mpc", False), ("mpc/osqp", "mpc", False)]
    with pytest.raises(SystemExit, match="unknown speed law"):
        campaign.main(["--replay", "3", "--law", "bang-bang", "--out", str(tmp_path)])
