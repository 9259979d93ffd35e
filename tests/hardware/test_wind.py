"""Steady wind: the external force is estimated and fed forward in eq. (9), so stops keep d_des."""

import numpy as np
import pytest

from hardware.sim import scenarios
from hardware.sim.plant import PlantParams
from hardware.sim.runner import SimOptions, Simulation
from mpc_teleop.params import ControllerConfig


@pytest.mark.parametrize("law", ["analytic", "mpc"])
def test_tail_wind_of_5_mps_on_the_wall_mission(law):
    # the MAV is pushed towards the crates and the wall's end all along: no step under d_safe, no
    # hard stop (the obstacles are in the map from the start), every stop within 0.1 m of d_des
    cfg = ControllerConfig(law=law)
    res = Simulation(
        scenarios.get("wall"), cfg, SimOptions(seed=0, plant=PlantParams(wind_mean=(5.0, 0.0, 0.0)))
    ).run()
    s = res.summary
    assert s["safety_breaches"] == 0 and s["collisions"] == 0 and s["emergency_steps"] == 0
    stops = np.asarray(s["stop_distances_m"])
    assert len(stops) >= 2
    assert np.all(np.abs(stops - cfg.avoidance.desired_distance) <= 0.1), stops


@pytest.mark.parametrize("law", ["analytic", "mpc"])
@pytest.mark.parametrize("wind", [(3.0, 0.0, 0.0), (0.0, 3.0, 0.0)], ids=["tail", "cross"])
def test_stand_off_in_a_3_mps_steady_wind_is_within_5_cm(wall_ahead, law, wind):
    cfg = ControllerConfig(law=law)
    res = Simulation(wall_ahead, cfg, SimOptions(seed=1, plant=PlantParams(wind_mean=wind))).run()
    stops = np.asarray(res.summary["stop_distances_m"])
    assert len(stops) >= 1
    assert np.all(np.abs(stops - cfg.avoidance.desired_distance) <= 0.05), stops
