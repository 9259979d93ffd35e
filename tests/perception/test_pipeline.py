"""The mapping chain in the loop: a shortened wall-ahead mission flown on the map built online, a map
that stops updating, bad frames counted as dropped, and the state that places the clouds."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hardware.sim.camera import StereoCamera, StereoRig
from hardware.sim.operators import Segment
from hardware.sim.runner import SimOptions, Simulation
from hardware.sim.world import Box, World
from mpc_teleop.laws.base import STATUS_CODES, Status
from mpc_teleop.params import AvoidanceParams, ControllerConfig
from mpc_teleop.state import VehicleState
from perception.messages import StereoFrame
from perception.pipeline import NO_MAP_STAMP, PerceivedMap, PerceptionParams
from perception.stereo import StereoParams
from tests.conftest import BOUNDS, scenario, straight, wall_world

RIG = StereoRig(width=320, height=240)  # half the rig's resolution keeps the tests fast
PARAMS = PerceptionParams(stereo=StereoParams(num_disparities=48, stride=2))
REGION = ((-2.0, -6.0, -0.5), (30.0, 6.0, 5.0))


def frame(camera: StereoCamera, position, yaw: float = 0.0, t: float = 0.0) -> StereoFrame:
    """The stereo message the simulated camera sends from a body pose."""
    r = camera.render(np.asarray(position, dtype=float), yaw, time=t)
    mount = camera.poses(np.zeros(3), 0.0)[0]
    return StereoFrame(r.left, r.right, t, camera.calibration(), mount)


def at(position, yaw: float = 0.0, t: float = 0.0) -> VehicleState:
    return VehicleState(t, np.asarray(position, dtype=float), np.zeros(3), yaw)


@pytest.mark.slow
def test_wall_ahead_on_the_perceived_map_stops_before_the_wall() -> None:
    # 13 s: the wall enters the map about 4 m ahead; the MPC stops where the map first puts d_des
    # (a few centimetres short, while the map refines the wall's face) and then closes the rest
    sc = scenario(wall_world(8.0), straight(), [Segment(0.5, 1.0)], 13.0, "wall-ahead")
    prov = PerceivedMap(REGION, dataclasses.replace(PARAMS, camera_rate_hz=5.0))
    # the camera looks along the path but sees no free space at its height (nothing behind to
    # return a ray): unknown space, which fails closed by default, counted as free here
    cfg = ControllerConfig(avoidance=AvoidanceParams(unseen_counts_as_free=True))
    res = Simulation(sc, cfg, SimOptions(seed=0, rig=RIG), field_provider=prov).run()
    s = res.summary
    av = cfg.avoidance
    assert s["collisions"] == 0 and s["safety_breaches"] == 0
    assert s["min_obstacle_distance_m"] > av.safety_distance
    x_final = res.series["x"][-1]
    assert 8.0 - av.activation_distance < x_final < 8.0 - av.safety_distance
    assert abs(res.series["speed"][-1]) < 0.1  # at rest before the wall
    assert s["stop_distances_m"] and abs(s["stop_distances_m"][-1] - av.desired_distance) < 0.1
    st = prov.stats()
    assert st["dropped"] == 0 and st["frames"] == 65 and st["occupied_voxels"] > 100


def test_a_map_that_stops_updating_brings_the_mav_to_rest() -> None:
    world = World((Box((-2, -6, -0.5), (30, 6, 0.0), "floor"),), BOUNDS)

    class FailingCamera(StereoCamera):
        def render(self, position, yaw, pitch=0.0, roll=0.0, time=0.0):
            if time >= 3.0:  # the camera starts sending images of the wrong size
                return dataclasses.replace(self.broken, time=time)
            return super().render(position, yaw, pitch, roll, time)

    cam = FailingCamera(world, RIG, seed=0)
    first = cam.render(np.zeros(3), 0.0)
    cam.broken = dataclasses.replace(first, left=first.left[:-1, :-1], right=first.right[:-1, :-1])
    prov = PerceivedMap(REGION, PARAMS)
    sc = scenario(world, straight(), [Segment(0.5, 1.0)], 9.0, "stale")
    # a floor only: nothing returns a ray at the path's height, so the path ahead is never observed;
    # counted as free here (what is tested is the stale map)
    cfg = ControllerConfig(avoidance=AvoidanceParams(unseen_counts_as_free=True))
    sim = Simulation(sc, cfg, SimOptions(seed=0, rig=RIG), field_provider=prov)
    assert sim.sensors.camera is not None
    sim.sensors.camera.camera = cam  # the rig starts sending images of the wrong size at 3 s
    res = sim.run()
    s = res.series
    t = s["t"]
    moving = (t > 3.2) & (t < 4.0)
    # speeding up to the operator's 1 m/s while the map is fresh (the MPC's jerk-limited ramp is the slower one)
    assert np.all(s["speed"][moving] > 0.5)
    assert prov.stats()["dropped"] == 60 and "calibrated size" in prov.dropped[0][1]
    late = t > 6.5  # map older than max_map_age (1 s) since t = 4: braked at 1 m/s^2 to rest
    assert np.all(s["speed"][late] < 0.05)
    assert np.all(s["status_code"][late] == STATUS_CODES[Status.STALE_MAP_STOP])
    assert res.summary["collisions"] == 0


def test_no_map_yet_is_stale_and_blank_frames_are_dropped() -> None:
    world = wall_world(5.0)

    class BlankCamera(StereoCamera):
        def render(self, position, yaw, pitch=0.0, roll=0.0, time=0.0):
            frame = super().render(position, yaw, pitch, roll, time)
            return dataclasses.replace(
                frame, left=np.zeros_like(frame.left), right=np.zeros_like(frame.right)
            )

    prov = PerceivedMap(REGION, PARAMS)
    prov.feed(frame(BlankCamera(world, RIG), [0.0, 0.0, 2.0]), at([0.0, 0.0, 2.0]))
    assert prov.field(0.0).stamp == NO_MAP_STAMP
    assert len(prov.dropped) == 1 and "empty point cloud" in prov.dropped[0][1]
    assert prov.stats()["frames"] == 0
    # a frame with no vehicle state to place it is dropped too
    prov.feed(frame(StereoCamera(world, RIG), [0.0, 0.0, 2.0], t=0.2), None)
    assert len(prov.dropped) == 2 and "no vehicle pose" in prov.dropped[1][1]


def test_camera_rate_latency_and_the_field_stamp() -> None:
    world = wall_world(3.0)
    params = dataclasses.replace(PARAMS, camera_rate_hz=5.0, latency=0.05)
    prov = PerceivedMap(REGION, params)
    cam = StereoCamera(world, RIG, seed=0)
    first = frame(StereoCamera(world, RIG, seed=1), [0.0, 0.0, 2.0])
    stamps = []
    for k in range(50):
        t = k * 0.01
        if k % 20 == 0:  # a 5 Hz camera
            prov.feed(frame(cam, [0.0, 0.0, 2.0], t=t), at([0.0, 0.0, 2.0], t=t))
        elif k % 10 == 0:  # a frame between two of the map's: not taken
            prov.feed(dataclasses.replace(first, stamp=t), at([0.0, 0.0, 2.0], t=t))
        stamps.append(prov.field(t).stamp)
    # frames at 0, 0.2, 0.4 s, each reaching the controller 0.05 s later
    assert stamps[0] == NO_MAP_STAMP and stamps[4] == NO_MAP_STAMP
    assert stamps[5] == pytest.approx(0.0) and stamps[24] == pytest.approx(0.0)
    assert stamps[25] == pytest.approx(0.2) and stamps[49] == pytest.approx(0.4)
    assert prov.chain is not None and prov.chain.frames == 3
    d = prov.current.distance(np.array([[1.0, 0.0, 2.0]]))[0]
    assert d == pytest.approx(2.0, abs=0.2)  # the wall 2 m ahead, in the map built from 3 frames


def test_the_state_places_the_cloud() -> None:
    world = wall_world(5.0)
    prov = PerceivedMap(REGION, PARAMS)
    # the state says the MAV is 1 m behind where the image was taken: the wall lands 1 m nearer, at x = 4
    prov.feed(frame(StereoCamera(world, RIG), [0.0, 0.0, 2.0]), at([-1.0, 0.0, 2.0]))
    occ = prov.map.centres(prov.map.occupied())
    wall = occ[occ[:, 2] > 0.5]
    assert np.median(wall[:, 0]) == pytest.approx(4.05, abs=0.1)
