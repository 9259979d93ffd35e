"""Several stereo pairs on the rig: the rig's checks, the travel direction of the paper's missions,
and the pairs rendered together and fused into one perceived map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hardware.sim import scenarios
from hardware.sim.camera import CameraError, StereoCamera, StereoRig
from hardware.sim.plant import PlantParams, QuadrotorPlant
from hardware.sim.rig import CameraRig, recommended, travel_yaw
from hardware.sim.sensors import SimulatedCamera, SimulatedSensors
from hardware.sim.world import Box, World
from mpc_teleop.state import VehicleState
from perception.messages import StereoFrame
from perception.pipeline import PerceivedMap, PerceptionParams


def test_a_rig_is_checked_when_built() -> None:
    assert CameraRig().pairs == (StereoRig(),) and CameraRig().odometry_pair == StereoRig()
    with pytest.raises(CameraError):
        CameraRig(())
    with pytest.raises(CameraError):
        CameraRig((StereoRig(),) * 5)
    with pytest.raises(CameraError):  # two pairs on one mount
        CameraRig((StereoRig(), StereoRig(noise_std=0.0)))
    with pytest.raises(CameraError):
        CameraRig((StereoRig(), StereoRig(yaw=1.0)), odometry=2)
    with pytest.raises(CameraError):
        CameraRig(odometry=True)  # type: ignore[arg-type]
    rig = CameraRig.with_travel_pair(3 * math.pi / 2, StereoRig(pitch=0.2))
    assert rig.pairs[1].yaw == pytest.approx(-math.pi / 2) and rig.pairs[1].pitch == 0.0
    assert rig.scaled(2.0).pairs[1].width == 320


@pytest.mark.parametrize(
    ("name", "degrees"),
    [("wall", 90.0), ("pillar", -90.0), ("aisles", 0.0)],
)
def test_the_path_ahead_lies_at_a_fixed_mount_yaw_in_each_mission(name: str, degrees: float) -> None:
    # wall: absolute yaw facing the wall, the path along it to the east, on the body's left; pillar:
    # relative yaw with a +90 degree offset, the path on the right; aisles: relative, straight ahead
    sc = scenarios.get(name)
    assert math.degrees(travel_yaw(sc)) == pytest.approx(degrees, abs=1.0)
    rig = recommended(sc)
    if degrees == 0.0:
        assert rig == CameraRig.single()  # the inspection pair already looks along the path
    else:
        assert len(rig.pairs) == 2 and math.degrees(rig.pairs[1].yaw) == pytest.approx(degrees, abs=1.0)
        assert rig.odometry == 0


def _box_world() -> World:
    # a box ahead of the body (+x) and one on its left (+y), 3 m away
    return World(
        (Box((3.0, -1.0, 0.0), (3.5, 1.0, 3.0), "ahead"), Box((-1.0, 3.0, 0.0), (1.0, 3.5, 3.0), "left")),
        ((-5.0, -5.0, -1.0), (5.0, 5.0, 4.0)),
        "two-boxes",
    )


def test_the_pairs_render_together_and_fuse_into_one_map() -> None:
    world = _box_world()
    pair = StereoRig(width=320, height=240, noise_std=0.0)
    rig = CameraRig.with_travel_pair(math.pi / 2, pair)
    plant = QuadrotorPlant(PlantParams(), np.array([0.0, 0.0, 1.5]), 0.0)
    cams = [SimulatedCamera(StereoCamera(world, p), [10.0]) for p in rig.pairs]
    sensors = SimulatedSensors(plant, camera=cams)
    frames = [m for m in sensors.poll(0.0) if isinstance(m, StereoFrame)]
    assert len(frames) == 2 and frames[0].stamp == frames[1].stamp
    # the odometry's pair first; the second looks along body +y
    assert np.allclose(frames[0].body_to_camera[:3, 2], [1.0, 0.0, 0.0])
    assert np.allclose(frames[1].body_to_camera[:3, 2], [0.0, 1.0, 0.0], atol=1e-9)
    assert sensors.stats()["frames_rendered"] == 2

    state = VehicleState(0.0, np.array([0.0, 0.0, 1.5]), np.zeros(3), 0.0)
    region = (np.array([-4.0, -4.0, 0.0]), np.array([4.0, 4.0, 3.0]))
    fused, single = PerceivedMap(region, PerceptionParams()), PerceivedMap(region, PerceptionParams())
    for f in frames:
        fused.feed(f, state)
    single.feed(frames[0], state)
    assert fused.stats()["dropped"] == 0 and fused.stats()["frames"] == 2
    left_of_body = np.array([[0.0, 2.0, 1.5]])  # between the MAV and the left box: seen free by pair 2
    ahead = np.array([[2.0, 0.0, 1.5]])
    f_fused, f_single = fused.field(0.0), single.field(0.0)
    assert f_fused.observed(left_of_body)[0] and not f_single.observed(left_of_body)[0]
    assert f_fused.observed(ahead)[0] and f_single.observed(ahead)[0]
    # both boxes in the fused map, each where it is (the single pair maps only the one ahead)
    beside_left, beside_ahead = np.array([[0.0, 2.5, 1.5]]), np.array([[2.5, 0.0, 1.5]])
    assert f_fused.query(beside_left)[0][0] < 0.7 and f_fused.query(beside_ahead)[0][0] < 0.7
    assert f_single.query(beside_left)[0][0] > 1.5
    # the EDT is refreshed once per stamp, over both pairs, not once per pair
    assert fused.chain is not None and len(fused.chain.timings["edt"]) == 1
    assert len(fused.chain.timings["disparity"]) == 2 and list(fused.chain.update_seconds) == [0.0]


def test_the_frame_worker_renders_every_pair_for_the_map() -> None:
    from hardware.sim.sensors import FrameWorker

    world = _box_world()
    rig = CameraRig.with_travel_pair(math.pi / 2, StereoRig(width=320, height=240, noise_std=0.0))
    plant = QuadrotorPlant(PlantParams(), np.array([0.0, 0.0, 1.5]), 0.0)
    cams = [SimulatedCamera(StereoCamera(world, p), [10.0]) for p in rig.pairs]
    region = (np.array([-4.0, -4.0, 0.0]), np.array([4.0, 4.0, 3.0]))
    fused = PerceivedMap(region, PerceptionParams())
    worker = FrameWorker(cams, plant, fused, frames_to_state=True, warm_up=False)
    state = VehicleState(0.0, np.array([0.0, 0.0, 1.5]), np.zeros(3), 0.0)
    try:
        (request,) = worker.poll(0.0)
        worker.feed(request, state)
    finally:
        worker.close()
    assert fused.stats()["frames"] == 2 and fused.stats()["dropped"] == 0
    assert fused.field(0.0).observed(np.array([[0.0, 2.0, 1.5]]))[0]  # the second pair's view
    to_state = worker.poll(0.1)
    assert [f.body_to_camera[0, 2] for f in to_state if isinstance(f, StereoFrame)] == [
        1.0
    ]  # odometry's only


def test_the_recommended_perception_only_widens_the_speckle_filter() -> None:
    from hardware.sim.rig import RECOMMENDED_SPECKLE_WINDOW, recommended_perception
    from perception.stereo import StereoParams

    p = recommended_perception()
    assert p.stereo.speckle_window == RECOMMENDED_SPECKLE_WINDOW > StereoParams().speckle_window
    assert p.stereo == StereoParams(speckle_window=RECOMMENDED_SPECKLE_WINDOW)
    assert p.occupancy == PerceptionParams().occupancy and p.mapping == PerceptionParams().mapping
