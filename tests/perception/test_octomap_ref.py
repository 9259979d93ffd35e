"""Our map against OctoMap (pyoctomap) on the same clouds: voxel states and distances agree."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hardware.sim.camera import StereoCamera, StereoRig
from hardware.sim.world import Box, Cylinder, World
from perception.mapping import MapDistanceTransform, MappingParams
from perception.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyMap, OccupancyParams
from perception.octomap_ref import OctomapReference
from perception.stereo import StereoParams, StereoProcessor

pytest.importorskip("pyoctomap")

REGION = ((-1.0, -5.0, -0.5), (10.0, 5.0, 4.0))


def scene() -> World:
    return World(
        (
            Box((6.0, -5.0, 0.0), (6.4, 5.0, 4.0), "wall"),
            Cylinder(3.5, 1.0, 0.4, 0.0, 4.0, "pillar"),
            Box((-1.0, -5.0, -0.5), (10.0, 5.0, 0.0), "floor"),
        ),
        REGION,
    )


@pytest.fixture(scope="module")
def clouds() -> list[tuple[np.ndarray, np.ndarray]]:
    cam = StereoCamera(scene(), StereoRig(width=320, height=240), seed=5)
    sp = StereoProcessor(cam.calibration(), StereoParams(stride=2, num_disparities=48))
    out = []
    for k, y in enumerate((-1.0, 0.0, 1.0)):
        f = cam.render(np.array([0.5, y, 1.5]), yaw=0.1 * k, time=float(k))
        o = sp.process(f.left, f.right, f.T_world_cam, f.time)
        out.append((o.points, o.origin))
    return out


def test_same_hand_worked_ray_as_octomap() -> None:
    params = OccupancyParams(max_range=-1.0)
    ours = OccupancyMap((0, 0, 0), (2, 1, 1), params)
    ref = OctomapReference(params)
    pts, o = np.array([[1.05, 0.05, 0.05]]), np.array([0.05, 0.05, 0.05])
    ours.insert_point_cloud(pts, o)
    ref.insert(pts, o)
    probe = np.array([[x, 0.05, 0.05] for x in np.arange(0.05, 1.6, 0.1)])
    assert ours.state_at(probe).tolist() == ref.state_at(probe).tolist()


def test_occupied_voxels_and_distances_agree_with_octomap(clouds) -> None:
    params = OccupancyParams()
    ours = OccupancyMap(*REGION, params)
    ref = OctomapReference(params)
    for pts, o in clouds:
        ours.insert_point_cloud(pts, o)
        ref.insert(pts, o)
    mine = ours.centres(ours.occupied())
    theirs = ref.occupied_centres()
    key = lambda c: set(map(tuple, np.floor(c / 0.1 + 1e-6).astype(int)))  # noqa: E731
    a, b = key(mine), key(theirs)
    jaccard = len(a & b) / len(a | b)
    assert jaccard > 0.85, jaccard
    # states where OctoMap knows: mostly the same
    probe = np.random.default_rng(1).uniform(REGION[0], REGION[1], (3000, 3))
    s_ref = ref.state_at(probe)
    s_ours = ours.state_at(probe)
    known = (s_ref == FREE) | (s_ref == OCCUPIED)
    assert known.sum() > 300
    # no free/occupied disagreement; sampling the rays every voxel leaves a few voxels that
    # OctoMap's exact traversal clears still unknown (about 9 % of its free ones here)
    both = known & (s_ours != UNKNOWN)
    assert np.mean(s_ours[both] == s_ref[both]) > 0.99
    assert np.mean(s_ours[s_ref == FREE] == FREE) > 0.85
    # the voxels OctoMap holds occupied are occupied here too, never free; on the ray-cast images a
    # probe near the wall's top edge finds one of 36 that no end point of ours fell in (unknown here).
    # Except within a voxel of max_range: OctoMap's discretized insertion tests the range at the end
    # voxel's centre, ours at the end point, so a point just beyond it in a voxel whose centre is
    # just inside is a hit there and only clears free space here
    origins = np.array([o for _, o in clouds])
    from_sensor = np.linalg.norm(probe[:, None, :] - origins[None, :, :], axis=2)
    at_range = np.any(np.abs(from_sensor - params.max_range) < 0.1 * math.sqrt(3), axis=1)
    theirs_occupied = s_ours[(s_ref == OCCUPIED) & ~at_range]
    assert not np.any(theirs_occupied == FREE)
    assert np.mean(theirs_occupied == OCCUPIED) > 0.95
    # distances: ours (surface) and DynamicEDT3D's (voxel centres) differ by about half a voxel
    fld, _ = MapDistanceTransform(ours, MappingParams(window_half_extent=(6, 6, 3))).refresh(
        (4.5, 0, 1.75), 0.0
    )
    ref.edt(REGION[0], REGION[1], max_distance=3.0)
    q = np.random.default_rng(2).uniform([1.0, -3.0, 0.5], [5.5, 3.0, 3.0], (300, 3))
    d_ref = ref.distance(q)
    d_ours = fld.distance(q)
    ok = np.isfinite(d_ref) & (d_ref < 2.9) & np.isfinite(d_ours)
    assert ok.sum() > 100
    assert np.median(np.abs(d_ours[ok] + 0.05 - d_ref[ok])) < 0.1
