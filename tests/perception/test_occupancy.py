"""The voxel map: OctoMap's log-odds updates worked by hand, clamping, free space, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.errors import MapError
from perception.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyMap, OccupancyParams, logodds

L_HIT = math.log(0.7 / 0.3)  # 0.8473
L_MISS = math.log(0.4 / 0.6)  # -0.4055


def small_map(**kw) -> OccupancyMap:
    return OccupancyMap((0.0, 0.0, 0.0), (2.0, 1.0, 1.0), OccupancyParams(**kw))


def test_one_ray_hits_its_end_and_clears_the_voxels_before() -> None:
    m = small_map()
    st_ = m.insert_point_cloud([[1.05, 0.05, 0.05]], [0.05, 0.05, 0.05])
    assert m.logodds[10, 0, 0] == pytest.approx(L_HIT, abs=1e-6)
    assert np.allclose(m.logodds[:10, 0, 0], L_MISS, atol=1e-6)
    assert st_.hits == 1 and st_.misses == 10
    assert m.state_at([[1.05, 0.05, 0.05], [0.55, 0.05, 0.05], [1.55, 0.05, 0.05]]).tolist() == [
        OCCUPIED,
        FREE,
        UNKNOWN,
    ]
    assert m.observed.sum() == 11


def test_updates_clamp_at_octomaps_thresholds() -> None:
    m = small_map()
    for _ in range(20):
        m.insert_point_cloud([[1.05, 0.05, 0.05]], [0.05, 0.05, 0.05])
    assert m.logodds[10, 0, 0] == pytest.approx(logodds(0.971), abs=1e-5)  # 3.51
    assert m.logodds[3, 0, 0] == pytest.approx(logodds(0.1192), abs=1e-5)  # -1.99
    # clamping keeps the map able to change: 5 hits turn a clamped free voxel occupied again
    for _ in range(5):
        m.insert_point_cloud([[0.35, 0.05, 0.05]], [0.05, 0.05, 0.05])
    assert m.state_at([[0.35, 0.05, 0.05]])[0] == OCCUPIED


def test_a_voxel_is_updated_once_per_cloud_and_a_hit_wins_over_a_miss() -> None:
    m = small_map()
    # three rays along the same row: ends at 0.55, 1.05 and 1.05 again
    m.insert_point_cloud([[0.55, 0.05, 0.05], [1.05, 0.05, 0.05], [1.06, 0.06, 0.04]], [0.05, 0.05, 0.05])
    assert m.logodds[5, 0, 0] == pytest.approx(L_HIT, abs=1e-6)  # crossed by a ray, yet hit
    assert m.logodds[10, 0, 0] == pytest.approx(L_HIT, abs=1e-6)  # two end points, one update
    assert m.logodds[2, 0, 0] == pytest.approx(L_MISS, abs=1e-6)  # crossed by three rays, one update


def test_rays_beyond_max_range_clear_free_space_only() -> None:
    m = small_map(max_range=0.5)
    st_ = m.insert_point_cloud([[1.55, 0.05, 0.05]], [0.05, 0.05, 0.05])
    assert st_.hits == 0
    assert m.occupied().sum() == 0
    assert m.state_at([[0.35, 0.05, 0.05]])[0] == FREE and m.state_at([[1.05, 0.05, 0.05]])[0] == UNKNOWN


def test_points_outside_the_grid_are_ignored() -> None:
    m = small_map()
    m.insert_point_cloud([[5.0, 0.5, 0.5]], [0.05, 0.55, 0.55])
    assert m.occupied().sum() == 0 and m.free().sum() > 10


def test_bad_input_is_a_clear_error() -> None:
    m = small_map()
    with pytest.raises(MapError, match=r"\(N, 3\)"):
        m.insert_point_cloud(np.zeros((4, 2)), [0, 0, 0])
    with pytest.raises(MapError, match="origin"):
        m.insert_point_cloud(np.zeros((4, 3)), [0, np.nan, 0])
    assert m.insert_point_cloud(np.zeros((0, 3)), [0, 0, 0]).rays == 0
    with pytest.raises(MapError):
        OccupancyMap((0, 0, 0), (0, 1, 1))
    with pytest.raises(MapError):
        OccupancyParams(clamp_min=0.6)


@settings(max_examples=40, derandomize=True, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 200))
def test_random_clouds_keep_the_log_odds_clamped_and_the_states_consistent(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    m = small_map(max_range=1.5)
    for _ in range(3):
        origin = rng.uniform([0.1, 0.1, 0.1], [0.5, 0.9, 0.9])
        m.insert_point_cloud(rng.uniform([-0.2, -0.2, -0.2], [2.2, 1.2, 1.2], (n, 3)), origin)
    lo = m.logodds
    assert np.all(lo >= m.l_min - 1e-6) and np.all(lo <= m.l_max + 1e-6)
    assert np.all(lo[~m.observed] == 0)
    s = m.state()
    assert np.array_equal(s == OCCUPIED, m.occupied()) and np.array_equal(s == UNKNOWN, ~m.observed)


@pytest.mark.parametrize("compiled", [False, True])
def test_free_space_is_every_voxel_sampled_along_each_ray(compiled: bool) -> None:
    # rays of every length class to distinct end voxels, against a plain per-ray, per-sample walk
    rng = np.random.default_rng(3)
    origin = np.array([0.33, 2.47, 1.52])
    ends = np.unique(np.floor(rng.uniform([0.0, 0.0, 0.0], [6.0, 5.0, 3.0], (3000, 3)) / 0.1), axis=0)
    pts = (ends + rng.uniform(0.2, 0.8, ends.shape)) * 0.1
    # (no ray longer than max_range: cut rays would end in shared voxels, which are merged)
    m = OccupancyMap((0.0, 0.0, 0.0), (6.0, 5.0, 3.0), OccupancyParams(max_range=10.0), compiled=compiled)
    m.insert_point_cloud(pts, origin)
    shape = np.array(m.shape)
    free, hits = set(), set()
    for p in pts:
        d = p - origin
        r = float(np.linalg.norm(d))
        end_key = tuple(np.floor(p / 0.1).astype(int))
        hits.add(end_key)
        for t in np.arange(0.0, np.floor(r / 0.1), 1.0):  # every voxel length, the last one short of the end
            key = tuple(np.floor((origin + d / r * t * 0.1) / 0.1).astype(int))
            if key != end_key and np.all(np.array(key) >= 0) and np.all(np.array(key) < shape):
                free.add(key)
    free -= hits
    ours_free = set(map(tuple, np.argwhere(m.state() == FREE)))
    ours_hits = set(map(tuple, np.argwhere(m.state() == OCCUPIED)))
    assert ours_hits == hits and len(free) > 5000
    # float32 samples on a voxel face may fall on the other side of it
    assert len(ours_free ^ free) < 0.002 * len(free)


@settings(max_examples=30, derandomize=True, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 300), outside=st.booleans())
def test_the_compiled_carving_gives_the_numpy_maps(seed: int, n: int, outside: bool) -> None:
    rng = np.random.default_rng(seed)
    maps = [
        small_map(max_range=1.5),
        OccupancyMap((0.0, 0.0, 0.0), (2.0, 1.0, 1.0), OccupancyParams(max_range=1.5), compiled=False),
    ]
    assert maps[0]._kernel is not None and maps[1]._kernel is None
    for _ in range(3):
        # the sensor inside the grid or outside it (its rays then enter the grid part-way)
        origin = rng.uniform([-1.0, -0.5, -0.5], [0.0, 1.5, 1.5]) if outside else rng.uniform(0.1, 0.9, 3)
        pts = rng.uniform([-0.2, -0.2, -0.2], [2.2, 1.2, 1.2], (n, 3))
        stats = [m.insert_point_cloud(pts, origin) for m in maps]
        assert stats[0] == stats[1]
    assert np.array_equal(maps[0].logodds, maps[1].logodds)
    assert np.array_equal(maps[0].observed, maps[1].observed)
    assert np.array_equal(maps[0].surface, maps[1].surface)


def test_without_numba_the_numpy_carving_is_used(monkeypatch) -> None:
    import sys

    from perception import ray_kernel

    monkeypatch.setitem(sys.modules, "numba", None)  # import numba now fails
    monkeypatch.setattr(ray_kernel, "_KERNEL", [])
    m = small_map()
    assert m._kernel is None
    m.insert_point_cloud([[1.05, 0.05, 0.05]], [0.05, 0.05, 0.05])
    assert np.allclose(m.logodds[:10, 0, 0], L_MISS, atol=1e-6)
    with pytest.raises(MapError, match="numba"):
        OccupancyMap((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), compiled=True)


def test_the_compiled_carving_starts_its_stamps_again_cleanly() -> None:
    rng = np.random.default_rng(7)
    compiled = small_map(max_range=1.5)
    plain = OccupancyMap((0.0, 0.0, 0.0), (2.0, 1.0, 1.0), OccupancyParams(max_range=1.5), compiled=False)
    compiled._stamp = -(2**31) + 4  # two insertions before the stamps run out
    for _ in range(4):
        pts, origin = rng.uniform([-0.2, -0.2, -0.2], [2.2, 1.2, 1.2], (200, 3)), rng.uniform(0.1, 0.9, 3)
        assert compiled.insert_point_cloud(pts, origin) == plain.insert_point_cloud(pts, origin)
    assert compiled._stamp == -2
    assert np.array_equal(compiled.logodds, plain.logodds)


def test_each_voxel_keeps_the_inverse_variance_weighted_mean_of_its_points() -> None:
    m = small_map()
    # two points in voxel (10, 0, 0), seen from 1 m and from 2 m (weights 1 and 1/16), one in (15, 0, 0)
    a, b = np.array([1.05, 0.02, 0.08]), np.array([1.08, 0.06, 0.01])
    o1 = a - np.array([1.0, 0.0, 0.0])
    o2 = b - np.array([0.0, 0.6, 1.0]) / np.linalg.norm([0.0, 0.6, 1.0]) * 2.0
    m.insert_point_cloud([a], o1)
    m.insert_point_cloud([b, [1.52, 0.04, 0.05]], o2)
    expected = (1.0 * a + b / 16.0) / (1.0 + 1.0 / 16.0)
    spread = np.sqrt((1.0 * (a - expected) ** 2 + (b - expected) ** 2 / 16.0) / (1.0 + 1.0 / 16.0))
    flat = np.ravel_multi_index(([10, 15, 3], [0, 0, 0], [0, 0, 0]), m.shape)
    pts, std = m.surface_points(flat)
    assert np.allclose(pts[0], expected, atol=1e-6) and np.allclose(std[0], spread, atol=1e-5)
    assert np.allclose(pts[1], [1.52, 0.04, 0.05], atol=1e-6) and np.allclose(std[1], 0.0, atol=1e-4)
    assert np.all(np.isnan(pts[2])) and np.all(np.isnan(std[2]))  # a voxel no point fell in has none
    # the estimate stays inside its voxel
    assert np.array_equal(np.floor(pts[:2] / m.resolution + 1e-9).astype(int), [[10, 0, 0], [15, 0, 0]])


def test_the_compiled_gather_gives_the_numpy_surface_estimates() -> None:
    rng = np.random.default_rng(4)
    maps = [
        OccupancyMap((0.0, 0.0, 0.0), (2.0, 1.0, 1.0)),
        OccupancyMap((0.0, 0.0, 0.0), (2.0, 1.0, 1.0), compiled=False),
    ]
    if maps[0]._gather is None:
        pytest.skip("numba is not installed")
    assert maps[1]._gather is None
    for _ in range(3):
        pts, origin = rng.uniform([-0.2, -0.2, -0.2], [2.2, 1.2, 1.2], (300, 3)), rng.uniform(0.1, 0.9, 3)
        for m in maps:
            m.insert_point_cloud(pts, origin)
    window = maps[0].index_window((0.3, 0.2, 0.1), (1.7, 0.9, 0.8))
    mask = maps[0].observed[window].copy()  # voxels with and without points
    a, b = (m.surface_in(window, mask) for m in maps)
    assert (
        len(a[0]) == int(mask.sum()) > 100 and np.isnan(a[1][:, 0]).any() and not np.isnan(a[1][:, 0]).all()
    )
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x, y, equal_nan=True)
