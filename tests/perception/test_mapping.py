"""The map's distance field: hand-worked distances and nearest points, ridges, the unknown policy,
error against the exact geometry, and the interface the controller reads."""

from __future__ import annotations

import numpy as np
import pytest

from hardware.sim.world import Box, World
from mpc_teleop.field import DistanceField
from perception.errors import MapError
from perception.mapping import MapDistanceField, MapDistanceTransform, MappingParams
from perception.occupancy import OccupancyMap


def map_with(occupied_centres: list[tuple[float, float, float]], size=(4.0, 4.0, 2.0)) -> OccupancyMap:
    m = OccupancyMap((0, 0, 0), size)
    for c in occupied_centres:
        ijk = tuple(int(np.floor(v / m.resolution)) for v in c)
        m.observed[ijk] = True
        m.logodds[ijk] = 2.0
    return m


def test_single_voxel_distance_and_nearest_point_by_hand() -> None:
    m = map_with([(2.05, 2.05, 1.05)])
    fld, stats = MapDistanceTransform(m, MappingParams(window_half_extent=(3, 3, 2))).refresh(
        (2, 2, 1), stamp=4.2
    )
    assert isinstance(fld, DistanceField) and fld.stamp == 4.2
    # from the voxel centre (2.65, 2.05, 1.05): 0.6 m to the occupied centre, 0.55 m to its face
    d, near = fld.query(np.array([[2.65, 2.05, 1.05]]))
    assert d[0] == pytest.approx(0.55, abs=1e-6)
    assert np.allclose(near[0], [2.1, 2.05, 1.05], atol=1e-6)
    # on the diagonal: distance 0.3 * sqrt(2) - 0.05
    d, near = fld.query(np.array([[2.35, 2.35, 1.05]]))
    assert d[0] == pytest.approx(0.3 * np.sqrt(2) - 0.05, abs=1e-6)
    assert np.allclose(near[0], [2.05, 2.05, 1.05] + np.array([1, 1, 0]) * 0.05 / np.sqrt(2), atol=1e-6)
    # inside the obstacle: 0, nearest is the point itself
    d, near = fld.query(np.array([[2.05, 2.05, 1.05]]))
    assert d[0] == 0.0 and np.allclose(near[0], [2.05, 2.05, 1.05])


def test_midway_between_two_walls_the_nearest_point_is_on_one_of_them() -> None:
    walls = [(0.55, y, z) for y in np.arange(0.05, 4, 0.1) for z in np.arange(0.05, 2, 0.1)]
    walls += [(3.45, y, z) for y in np.arange(0.05, 4, 0.1) for z in np.arange(0.05, 2, 0.1)]
    m = map_with(walls)
    fld, _ = MapDistanceTransform(m, MappingParams(window_half_extent=(3, 3, 2))).refresh((2, 2, 1), 0.0)
    p = np.array([[2.0, 2.05, 1.05]])  # the ridge: voxels 19 and 20 are both 1.4 m from a wall centre
    d, near = fld.query(p)
    assert d[0] == pytest.approx(1.35, abs=1e-6)
    assert near[0, 0] == pytest.approx(0.65, abs=1e-6) or near[0, 0] == pytest.approx(3.35, abs=1e-6)
    assert np.allclose(near[0, 1:], [2.05, 1.05])


def test_no_obstacle_reads_as_free_and_non_finite_points_as_touching() -> None:
    m = map_with([])
    fld, _ = MapDistanceTransform(m).refresh((2, 2, 1), 0.0)
    d, near = fld.query(np.array([[1.0, 1.0, 1.0], [np.nan, 0, 0]]))
    assert d[0] == np.inf and np.all(np.isnan(near[0])) and d[1] == 0.0


def test_unknown_policy() -> None:
    m = map_with([])
    m.observed[:, :, :] = True
    m.observed[30:, :, :] = False  # x >= 3 m never seen
    p = np.array([[2.05, 2.05, 1.05]])
    d_free = MapDistanceTransform(m, MappingParams(unknown="free")).refresh((2, 2, 1), 0.0)[0].distance(p)
    d_occ = MapDistanceTransform(m, MappingParams(unknown="occupied")).refresh((2, 2, 1), 0.0)[0].distance(p)
    assert d_free[0] == np.inf
    assert d_occ[0] == pytest.approx(0.95, abs=1e-6)  # centre 3.05 - 2.05 - half a voxel
    with pytest.raises(MapError):
        MappingParams(unknown="maybe")
    with pytest.raises(MapError):
        MapDistanceField(np.zeros((2, 2)), (0, 0, 0), 0.1, 0.0)


def test_window_outside_reads_as_obstacle_free() -> None:
    m = map_with([(0.55, 0.55, 0.55)], size=(10.0, 2.0, 2.0))
    fld, stats = MapDistanceTransform(m, MappingParams(window_half_extent=(2, 2, 2))).refresh((8, 1, 1), 0.0)
    assert stats.shape[0] == 40  # x from 6 to 10 m
    assert fld.distance(np.array([[8.0, 1.0, 1.0]]))[0] == np.inf


def test_distance_error_against_the_exact_geometry_is_within_a_voxel() -> None:
    world = World(
        (Box((1.0, 1.0, 0.0), (1.8, 3.0, 1.5), "box"), Box((2.6, 0.5, 0.0), (3.0, 1.2, 2.0), "post")),
        ((0, 0, 0), (4, 4, 2)),
    )
    occ, origin = world.rasterize(0.1, ((0, 0, 0), (4, 4, 2)))
    m = OccupancyMap(origin, (4, 4, 2))
    m.observed[:] = True
    m.logodds[occ] = 2.0
    m.logodds[~occ] = -1.0
    fld, _ = MapDistanceTransform(m, MappingParams(window_half_extent=(3, 3, 2))).refresh((2, 2, 1), 0.0)
    rng = np.random.default_rng(7)
    pts = rng.uniform([0.2, 0.2, 0.2], [3.8, 3.8, 1.8], (2000, 3))
    exact = world.signed_distance(pts)
    pts, exact = pts[exact > 0.2], exact[exact > 0.2]
    d, near = fld.query(pts)
    err = d - exact
    assert np.max(np.abs(err)) < 0.1  # one voxel
    assert np.median(np.abs(err)) < 0.05
    # the nearest points lie on the obstacles (within a voxel)
    assert np.percentile(np.abs(world.signed_distance(near)), 95) < 0.1


def test_without_the_edt_package_scipy_gives_the_same_field(monkeypatch) -> None:
    """The core install has no ``edt``: the map's distance field is then scipy's, identical."""
    import perception.mapping as mapping

    m = map_with([(2.05, 2.05, 1.05), (1.05, 0.45, 0.35), (3.55, 3.15, 1.85)])
    pts = np.random.default_rng(3).uniform([0, 0, 0], [4, 4, 2], (500, 3))
    fast, _ = MapDistanceTransform(m, MappingParams(window_half_extent=(3, 3, 2))).refresh((2, 2, 1), 0.0)
    monkeypatch.setattr(mapping, "fast_edt", None)
    core, _ = MapDistanceTransform(m, MappingParams(window_half_extent=(3, 3, 2))).refresh((2, 2, 1), 0.0)
    d_fast, near_fast = fast.query(pts)
    d_core, near_core = core.query(pts)
    assert np.allclose(d_fast, d_core, atol=1e-5)
    # where two obstacles are (nearly) equidistant either may be named: both at the distance d
    reach = np.linalg.norm(near_core - pts, axis=1)
    assert np.allclose(reach, d_core, atol=1e-3)
    assert np.mean(np.all(np.abs(near_fast - near_core) < 1e-4, axis=1)) > 0.95


def test_edt_reused_while_window_and_obstacles_are_unchanged() -> None:
    m = map_with([(2.05, 2.05, 1.05)])
    dt = MapDistanceTransform(m, MappingParams(window_half_extent=(3, 3, 2)))
    first, _ = dt.refresh((2, 2, 1), stamp=1.0)
    m.observed[0, 0, 0] = True  # a newly seen free voxel changes no obstacle
    again, _ = dt.refresh((2, 2, 1), stamp=2.0)
    assert again.grid is first.grid and again.stamp == 2.0 and dt.reused == 1
    m.observed[30, 20, 10] = True  # a new obstacle voxel: transformed anew
    m.logodds[30, 20, 10] = 2.0
    fresh, _ = dt.refresh((2, 2, 1), stamp=3.0)
    assert fresh.grid is not first.grid and dt.reused == 1
    d, _ = fresh.query(np.array([[3.05, 2.05, 1.05]]))
    assert d[0] == pytest.approx(0.0, abs=1e-6)
    moved, _ = dt.refresh((0.5, 2, 1), stamp=4.0)  # another window (clipped to the map: x < 3.5 m)
    assert moved.grid is not fresh.grid and dt.reused == 1
