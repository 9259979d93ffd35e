"""Seeded random missions: random obstacles on and near random trajectories, random operators with
reversals. The MAV never comes closer than d_safe and every command is finite and within limits."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hardware.sim.operators import ScriptedOperator, Segment
from hardware.sim.runner import Simulation
from hardware.sim.scenarios import Scenario
from hardware.sim.world import Box, Cylinder, World
from mpc_teleop.params import ControllerConfig
from mpc_teleop.path import polyline
from mpc_teleop.trajectory import from_path

CFG = ControllerConfig()


def random_mission(seed: int) -> Scenario:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 5))
    z = float(rng.uniform(1.5, 3.0))
    pts = [np.array([0.0, 0.0])]
    heading = rng.uniform(-np.pi, np.pi)
    for _ in range(n - 1):
        heading += rng.uniform(-1.6, 1.6)
        pts.append(pts[-1] + rng.uniform(3.0, 7.0) * np.array([np.cos(heading), np.sin(heading)]))
    vertices = [[p[0], p[1], z] for p in pts]
    tr = from_path(polyline(vertices, corner_radius=2.0))
    lo = tr.position.min(axis=0) - [6, 6, 0]
    hi = tr.position.max(axis=0) + [6, 6, 0]
    obstacles: list = [Box((lo[0], lo[1], -0.5), (hi[0], hi[1], 0.0), "floor")]
    start = tr.position[0]
    for k in range(int(rng.integers(1, 4))):
        # on the path or near it (up to 1.5 m aside), never within d_des + 0.3 of the start
        for _ in range(50):
            c = tr.sample(rng.uniform(0.25, 1.0) * tr.n)[0][:2] + rng.uniform(-1.5, 1.5, 2)
            size = rng.uniform(0.3, 1.5, 2)
            ob = (
                Box(
                    (c[0] - size[0] / 2, c[1] - size[1] / 2, 0.0),
                    (c[0] + size[0] / 2, c[1] + size[1] / 2, 6.0),
                    f"b{k}",
                )
                if rng.random() < 0.6
                else Cylinder(c[0], c[1], size[0] / 2, 0.0, 6.0, f"c{k}")
            )
            if ob.signed_distance(start[None, :])[0] > CFG.avoidance.desired_distance + 0.3:
                obstacles.append(ob)
                break
    world = World(tuple(obstacles), ((lo[0], lo[1], -0.5), (hi[0], hi[1], 6.0)), f"random-{seed}")
    t = 0.0
    segments = []
    while t < 14.0:
        kind = rng.random()
        speed = 1.0 if kind < 0.4 else -1.0 if kind < 0.6 else float(rng.uniform(-1, 1))
        segments.append(Segment(t, speed))
        t += float(rng.uniform(1.0, 5.0))
    return Scenario(f"random-{seed}", "", world, tr, ScriptedOperator(segments), duration=15.0)


@pytest.mark.parametrize("law", ["analytic", "mpc"])
@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000))
def test_random_missions_stay_outside_d_safe(law, seed):
    scenario = random_mission(seed)
    result = Simulation(scenario, CFG.replace(law=law)).run()
    s = result.series
    assert result.summary["safety_breaches"] == 0, (
        f"seed {seed}: min {result.summary['min_obstacle_distance_m']:.3f} m"
    )
    assert result.summary["collisions"] == 0
    g, v = CFG.guidance, CFG.vehicle
    for key in ("thrust", "cmd_roll", "cmd_pitch", "cmd_yaw_rate", "commanded_speed"):
        assert np.isfinite(s[key]).all()
    assert (s["thrust"] >= 0).all() and (s["thrust"] <= v.max_thrust + 1e-9).all()
    assert np.abs(s["cmd_roll"]).max() <= g.max_tilt + 1e-9
    assert np.abs(s["cmd_pitch"]).max() <= g.max_tilt + 1e-9
    assert np.abs(s["cmd_yaw_rate"]).max() <= CFG.yaw.max_rate + 1e-9
    assert np.abs(s["commanded_speed"]).max() <= CFG.speed.max_speed + 1e-9
