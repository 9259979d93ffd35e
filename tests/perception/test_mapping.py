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


def _face_on_a_voxel_boundary(noise: float, seed: int = 0) -> OccupancyMap:
    """A wall whose face x = 3.0 m lies on a voxel boundary, seen head-on from x = 1.0-1.8 m by a
    sensor whose points scatter along the line of sight with std ``noise``."""
    rng = np.random.default_rng(seed)
    m = OccupancyMap((0, 0, 0), (4.0, 4.0, 2.0))
    for x0 in np.linspace(1.0, 1.8, 9):
        o = np.array([x0, 2.0, 1.0])
        y, z = np.meshgrid(np.linspace(1.0, 3.0, 60), np.linspace(0.3, 1.7, 40))
        face = np.c_[np.full(y.size, 3.0), y.ravel(), z.ravel()]
        ray = face - o
        r = np.linalg.norm(ray, axis=1, keepdims=True)
        pts = o + ray * (1.0 + rng.normal(0.0, noise, (len(ray), 1)) / r)
        m.insert_point_cloud(pts, o)
    return m


def test_a_face_on_a_voxel_boundary_is_placed_at_its_points_not_a_voxel_in_front() -> None:
    m = _face_on_a_voxel_boundary(noise=0.01)
    q = np.array([[1.8, 2.0, 1.0], [2.4, 2.0, 1.0], [2.4, 1.7, 0.8], [2.7, 2.3, 1.2]])
    exact = 3.0 - q[:, 0]
    near_face, _ = MapDistanceTransform(m, MappingParams(surface_estimate=False)).refresh((2, 2, 1), 0.0)
    refined, _ = MapDistanceTransform(m, MappingParams()).refresh((2, 2, 1), 0.0)
    # the noise puts points in the voxel in front of the face: its near face is 0.1 m short
    assert np.allclose(near_face.distance(q) - exact, -0.1, atol=1e-6)
    d, near = refined.query(q)
    # the front voxel holds the nearer half of the scatter: its mean lies 0.8 std (0.008 m) in front,
    # moved by that half's own scatter (0.6 std) towards the point
    assert np.all((d - exact > -0.025) & (d - exact < 0.0))
    assert np.allclose(near[:, 0], 3.0, atol=0.025) and np.allclose(near[:, 1:], q[:, 1:], atol=1e-6)


@pytest.mark.parametrize("compiled", [True, False])
def test_the_surface_estimate_moves_a_distance_outwards_by_at_most_one_voxel(compiled: bool) -> None:
    from perception.surface_kernel import refine_kernel

    if compiled and refine_kernel() is None:
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(5)
    m = OccupancyMap((0, 0, 0), (4.0, 4.0, 2.0))
    occupied = rng.random(m.shape) < 0.01
    m.observed[:] = True
    m.logodds[occupied] = 2.0
    flat = np.flatnonzero(occupied)
    # any point inside each voxel, or none (a voxel without estimate)
    # (one point's weight, its offset, a scatter of up to 0.2 voxel about it)
    mean = rng.uniform(-0.5, 0.5, (len(flat), 3))
    weight = np.where(rng.random(len(flat)) < 0.8, 1.0, 0.0)[:, None]
    m.surface[flat, :3] = weight * mean
    m.surface[flat, 3:4] = weight
    m.surface[flat, 4:] = weight * (mean**2 + rng.uniform(0.0, 0.2, (len(flat), 3)) ** 2)
    params = MappingParams(window_half_extent=(3, 3, 2))
    face, _ = MapDistanceTransform(
        m, MappingParams(window_half_extent=(3, 3, 2), surface_estimate=False)
    ).refresh((2, 2, 1), 0.0)
    fld, _ = MapDistanceTransform(m, params).refresh((2, 2, 1), 0.0)
    if not compiled:
        fld = MapDistanceField(
            fld.grid, fld.origin, fld.resolution, 0.0, surface=_surface_of(fld), compiled=False
        )
    assert (fld._kernel is not None) == compiled
    pts = rng.uniform([0, 0, 0], [4, 4, 2], (3000, 3))
    d, d_face = fld.distance(pts), face.distance(pts)
    assert np.all(d <= d_face + 0.1 + 1e-9) and np.all(d >= 0.0)
    assert np.mean(d != d_face) > 0.3  # the estimates do move most distances
    # against the points themselves: the nearest estimate within the block is never farther
    est, _ = m.surface_points(np.flatnonzero(occupied))
    has = ~np.isnan(est[:, 0])
    closest = np.min(np.linalg.norm(pts[:, None, :] - est[None, has], axis=2), axis=1)
    far = d_face > 0.0
    assert np.all(d[far] <= np.maximum(closest[far], d_face[far]) + 0.1 + 1e-9)


def _surface_of(fld: MapDistanceField) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    assert fld._slots is not None
    local = np.flatnonzero(fld._slots >= 0)
    return local, fld._surface[fld._slots[local]], fld._spread[fld._slots[local]]


def test_the_compiled_refinement_gives_the_numpy_answers_bit_for_bit() -> None:
    from perception.surface_kernel import refine_kernel

    if refine_kernel() is None:
        pytest.skip("numba is not installed")
    m = _face_on_a_voxel_boundary(noise=0.05, seed=3)
    m.observed[35, 5, 5] = True  # an obstacle voxel without estimate
    m.logodds[35, 5, 5] = 2.0
    fld, _ = MapDistanceTransform(m, MappingParams(window_half_extent=(3, 3, 2))).refresh((2, 2, 1), 0.0)
    plain = MapDistanceField(
        fld.grid, fld.origin, fld.resolution, 0.0, surface=_surface_of(fld), compiled=False
    )
    assert fld._kernel is not None and plain._kernel is None
    rng = np.random.default_rng(11)
    pts = np.vstack(
        [
            rng.uniform([-1, -1, -1], [5, 5, 3], (5000, 3)),  # also outside the window
            fld.origin + (np.argwhere(m.occupied())[:50] + 0.5) * 0.1,  # in obstacle voxels
            [[np.nan, 1.0, 1.0], [np.inf, 1.0, 1.0], [2.0, 2.0, 1.0]],
        ]
    )
    for a, b in zip(fld.query(pts), plain.query(pts), strict=True):
        assert np.array_equal(a, b, equal_nan=True)


def test_a_field_sent_to_another_process_answers_the_same() -> None:
    import pickle

    m = _face_on_a_voxel_boundary(noise=0.02, seed=1)
    pts = np.random.default_rng(2).uniform([0, 0, 0], [4, 4, 2], (400, 3))
    for params in (MappingParams(), MappingParams(surface_estimate=False)):
        fld, _ = MapDistanceTransform(m, params).refresh((2, 2, 1), 3.0)
        back = pickle.loads(pickle.dumps(fld))
        assert back.stamp == 3.0 and (back._kernel is None) == (fld._kernel is None)
        for a, b in zip(fld.query(pts), back.query(pts), strict=True):
            assert np.array_equal(a, b, equal_nan=True)
