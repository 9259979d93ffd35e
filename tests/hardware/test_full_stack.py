"""The full stack in the simulator: the map built online from the rendered stereo pairs and the
on-board estimator (IMU, stereo odometry, telemeter, Kalman filter), on the wall mission's first
approach to the unforeseen crates, seen only at the edge of the cameras' field of view."""

from __future__ import annotations

import numpy as np
import pytest

from hardware.sim import scenarios
from hardware.sim.runner import SimOptions, Simulation
from mpc_teleop.params import AvoidanceParams, ControllerConfig
from perception.estimator import EstimatorParams


@pytest.mark.slow
def test_first_wall_approach_on_the_perceived_map_and_the_estimator_is_safe() -> None:
    sc = scenarios.wall_approach(start_x=9.0)
    # the single inspection pair faces the wall, so the path ahead is unknown space: by default that
    # fails closed (the MAV waits); counted as free here, what is tested is the map and the estimator
    cfg = ControllerConfig(avoidance=AvoidanceParams(unseen_counts_as_free=True))
    # the odometry at the mapping's 10 Hz: one 640x480 pair per 0.1 s serves both (half the renders)
    opts = SimOptions(map="perceived", state="estimated", estimator=EstimatorParams(camera_rate_hz=10.0))
    res = Simulation(sc, cfg, opts).run()
    s, av = res.summary, cfg.avoidance
    assert s["collisions"] == 0
    assert s["safety_breaches"] == 0 and s["min_obstacle_distance_m"] > av.safety_distance
    x = res.series["x"]
    assert x.max() < 16.0 - av.safety_distance  # stopped before the crates' face
    assert x[-1] > 16.0 - av.activation_distance  # ... after flying the approach, not short of it
    assert abs(res.series["speed"][-1]) < 0.1
    p = s["perception"]
    assert p["dropped"] == 0 and p["frames"] >= 10 * (sc.duration - 1) and p["occupied_voxels"] > 1000
    assert s["position_error_max_m"] < 0.2  # the estimator kept its pose


def test_wall_approach_is_a_prefix_of_the_wall_mission() -> None:
    a, w = scenarios.wall_approach(9.0), scenarios.wall()
    assert a.world == w.world and a.start_yaw == w.start_yaw
    assert abs(a.trajectory.position[0][0] - 9.0) < 1e-9 and np.allclose(
        a.trajectory.position[-1], w.trajectory.position[-1]
    )
    assert a.duration == 1.0 + (16.0 - 9.0) + 3.0  # to the crates at 1 m/s, then 3 s pushing on


@pytest.mark.slow
@pytest.mark.parametrize("law", ["mpc", "analytic"])
def test_the_recommended_rig_flies_the_first_approach_with_unknown_space_failing_closed(law: str) -> None:
    # an obstacle pair facing the direction of travel (the body's left: the MAV faces the wall and
    # flies along it) observes the path ahead, so the fail-closed default flies the approach that
    # the inspection pair alone waits at (x stays 9 m, "path ahead not seen")
    from hardware.sim.rig import recommended

    sc = scenarios.wall_approach(start_x=9.0)
    cfg = ControllerConfig(law=law)
    assert not cfg.avoidance.unseen_counts_as_free
    rig = recommended(sc)
    assert len(rig.pairs) == 2
    opts = SimOptions(map="perceived", state="estimated", rig=rig)
    res = Simulation(sc, cfg, opts).run()
    s, av = res.summary, cfg.avoidance
    assert s["collisions"] == 0 and s["safety_breaches"] == 0
    assert s["min_obstacle_distance_m"] >= av.desired_distance - 0.15
    x = res.series["x"]
    assert x.max() > 16.0 - av.activation_distance  # it flew the approach into d_act of the crates
    assert x.max() < 16.0 - av.desired_distance + 0.1  # and stopped before d_des
    # ... within 0.1 m of it: the map places the crates' face where its points are
    assert abs(res.series["clearance_true"][-1] - av.desired_distance) <= 0.1
    assert abs(res.series["speed"][-1]) < 0.1
    assert s["speed_limits_s"].get("path_not_seen", 0.0) < 1.0
    assert s["perception"]["dropped"] == 0 and s["position_error_max_m"] < 0.2
