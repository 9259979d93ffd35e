"""The grid distance field's compiled query against its numpy path: the same answers, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from perception.distance_field import GridDistanceField
from perception.errors import MapError
from perception.field_kernel import query_kernel

pytestmark = pytest.mark.skipif(query_kernel() is None, reason="numba is not installed")

ORIGIN = np.array([-1.0, -2.0, 0.5])


def _pair(occ: np.ndarray, resolution: float = 0.1) -> tuple[GridDistanceField, GridDistanceField]:
    compiled = GridDistanceField(occ, ORIGIN, resolution, compiled=True)
    plain = GridDistanceField(occ, ORIGIN, resolution, compiled=False)
    assert compiled.compiled and not plain.compiled
    return compiled, plain


def _same(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> None:
    assert a[0].shape == b[0].shape and a[1].shape == b[1].shape
    assert np.array_equal(a[0], b[0], equal_nan=True)
    assert np.array_equal(a[1], b[1], equal_nan=True)


@pytest.fixture(scope="module")
def grids() -> tuple[np.ndarray, GridDistanceField, GridDistanceField]:
    occ = np.random.default_rng(3).random((40, 30, 20)) < 0.02
    return (occ, *_pair(occ))


def test_random_points_in_and_out_of_the_grid(
    grids: tuple[np.ndarray, GridDistanceField, GridDistanceField],
) -> None:
    _, compiled, plain = grids
    rng = np.random.default_rng(0)
    for _ in range(200):
        n = int(rng.integers(1, 150))
        pts = rng.uniform(-3.0, 6.0, size=(n, 3))  # the grid spans [-1, 3] x [-2, 1] x [0.5, 2.5]
        _same(compiled.query(pts), plain.query(pts))
        wide = np.zeros((n + 1, 4))  # the scan's layout: a view of three columns of a wider array
        wide[:n, :3] = pts
        _same(compiled.query(wide[:, :3]), plain.query(wide[:, :3]))


def test_points_inside_an_obstacle_voxel(
    grids: tuple[np.ndarray, GridDistanceField, GridDistanceField],
) -> None:
    occ, compiled, plain = grids
    cells = np.argwhere(occ)[:5]
    pts = np.vstack([compiled.centre_of(cells), compiled.centre_of(cells) + 0.02, [[0.0, 0.0, 1.0]]])
    dist, surface = compiled.query(pts)
    _same((dist, surface), plain.query(pts))
    assert np.all(dist[:10] == 0.0)
    assert np.allclose(surface[:5], compiled.centre_of(cells), rtol=0.0, atol=1e-12)  # the voxel's centre
    assert dist[-1] > 0.0


def test_non_finite_points(grids: tuple[np.ndarray, GridDistanceField, GridDistanceField]) -> None:
    occ, compiled, plain = grids
    inside = compiled.centre_of(np.argwhere(occ)[:1])[0]
    odd = [[np.nan, 0.0, 1.0], [np.inf, 0.0, 1.0], [0.0, -np.inf, 1.0], [1e30, 0.0, 1.0], [-1e30, 0.0, 1.0]]
    with np.errstate(invalid="ignore"):
        for rows in (odd, [*odd, inside], [[0.0, 0.0, 1.0], odd[0]]):
            pts = np.array(rows, dtype=float)
            answer = compiled.query(pts)
            _same(answer, plain.query(pts))
            nan_row = [i for i, r in enumerate(rows) if np.isnan(r[0])][0]
            assert answer[0][nan_row] == 0.0  # a NaN point touches an obstacle


def test_int32_indices_and_single_point() -> None:
    occ = np.zeros((12, 9, 7), dtype=bool)
    occ[6, 4, 3] = True
    plain = GridDistanceField(occ, ORIGIN, 0.25, compiled=False)
    nearest = plain.nearest.astype(np.int32)  # type: ignore[union-attr]
    compiled = GridDistanceField(occ, ORIGIN, 0.25, nearest=nearest, compiled=True)
    for p in (np.array([0.3, -0.8, 1.4]), np.array([[5.0, 5.0, 5.0]]), np.zeros((0, 3))):
        _same(compiled.query(p), plain.query(p))


def test_empty_grid_and_numpy_choice() -> None:
    occ = np.zeros((4, 4, 4), dtype=bool)
    f = GridDistanceField(occ, ORIGIN, 0.1)
    assert not f.compiled  # nothing to look up
    dist, nearest = f.query(np.zeros((2, 3)))
    assert np.all(np.isinf(dist)) and np.all(np.isnan(nearest))
    occ[1, 1, 1] = True
    assert GridDistanceField(occ, ORIGIN, 0.1).compiled  # numba installed: compiled by default


def test_compiled_without_numba_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import perception.distance_field as df

    monkeypatch.setattr(df, "query_kernel", lambda: None)
    occ = np.zeros((4, 4, 4), dtype=bool)
    occ[2, 2, 2] = True
    with pytest.raises(MapError, match="numba"):
        df.GridDistanceField(occ, ORIGIN, 0.1, compiled=True)
    f = df.GridDistanceField(occ, ORIGIN, 0.1)
    assert not f.compiled
    assert f.query(np.array([[0.0, -1.5, 1.0]]))[0][0] > 0.0


def test_pickled_field_answers_the_same(
    grids: tuple[np.ndarray, GridDistanceField, GridDistanceField],
) -> None:
    import pickle

    _, compiled, plain = grids
    pts = np.random.default_rng(5).uniform(-1.0, 3.0, size=(50, 3))
    for f in (compiled, plain):
        g = pickle.loads(pickle.dumps(f))
        assert g.compiled == f.compiled
        _same(g.query(pts), f.query(pts))


def test_no_query_compiles(grids: tuple[np.ndarray, GridDistanceField, GridDistanceField]) -> None:
    _, compiled, plain = grids
    kernel = query_kernel()
    known = list(kernel.signatures)  # type: ignore[union-attr]
    pts = np.random.default_rng(6).uniform(-1.0, 3.0, size=(20, 3))
    frozen = pts.copy()
    frozen.flags.writeable = False
    for batch in (pts, np.asfortranarray(pts), pts[::2], frozen, pts[:1], pts.tolist()):
        _same(compiled.query(batch), plain.query(batch))
    assert list(kernel.signatures) == known  # type: ignore[union-attr]
