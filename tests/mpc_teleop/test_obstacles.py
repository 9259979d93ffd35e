import numpy as np
import pytest

from mpc_teleop.field import DistanceField, EmptyField
from mpc_teleop.obstacles import PathScanner, ellipsoid_norm_sq, in_collision, lookahead_length
from mpc_teleop.params import AvoidanceParams
from tests.conftest import field_of, wall_world

AV = AvoidanceParams(vertical_ratio=0.5)  # d_des = 1.2, alpha_z = 0.5


def test_eq14_isotropic_and_vertical_by_hand():
    # 1.1 m ahead horizontally: inside (1.1 < 1.2); 1.3 m: outside
    assert in_collision(np.array([[1.1, 0, 0]]), 1.2, 0.5)[0]
    assert not in_collision(np.array([[1.3, 0, 0]]), 1.2, 0.5)[0]
    # vertically the ellipsoid is alpha_z d_des = 0.6 m: 0.7 m below is outside, 0.5 m inside
    assert not in_collision(np.array([[0, 0, -0.7]]), 1.2, 0.5)[0]
    assert in_collision(np.array([[0, 0, -0.5]]), 1.2, 0.5)[0]
    # n^T M^-1 n d^2 for h = (0.6, 0, 0.3): 0.36/1.44 + 0.09/0.36 = 0.5
    assert ellipsoid_norm_sq(np.array([[0.6, 0, 0.3]]), 1.2, 0.5)[0] == pytest.approx(0.5)
    assert ellipsoid_norm_sq(np.array([[np.nan, 0, 0]]), 1.2, 0.5)[0] == np.inf


def test_lookahead_covers_activation_and_stop():
    assert lookahead_length(AV, 1.0) == pytest.approx(3.0 + 1.8 + 1.0)


def test_scan_finds_the_wall_ahead_and_measures_from_the_mav(straight_trajectory):
    tr = straight_trajectory
    field = field_of(wall_world(12.0))
    sc = PathScanner(tr, AV, 1.0)
    i = float(tr.index_at_arc_length(8.0))
    scan = sc.scan(i, +1, field, np.array([7.9, 0.0, 2.0]))
    assert scan.found
    # the first path point in collision is d_des before the wall face (within a voxel and a scan step)
    assert tr.arc_length_at(scan.index) == pytest.approx(12.0 - 1.2, abs=0.12)
    assert scan.obstacle[0] == pytest.approx(12.0, abs=0.06)
    assert scan.mav_distance == pytest.approx(12.0 - 7.9, abs=0.06)
    assert scan.path_distance == pytest.approx(12.0 - 1.2 - 8.0, abs=0.12)


def test_scan_beyond_reach_and_backwards_finds_nothing(straight_trajectory):
    tr = straight_trajectory
    field = field_of(wall_world(12.0))
    sc = PathScanner(tr, AV, 1.0)
    far = sc.scan(float(tr.index_at_arc_length(2.0)), +1, field, np.array([2.0, 0, 2.0]))
    assert not far.found and far.mav_distance == np.inf
    back = sc.scan(float(tr.index_at_arc_length(11.0)), -1, field, np.array([11.0, 0, 2.0]))
    assert not back.found  # inside the ellipsoid but moving away: the operator may always back off
    assert not sc.scan(100.0, +1, EmptyField(), np.array([0.0, 0, 2.0])).found


def test_last_feasible_point_is_just_before_the_collision(straight_trajectory):
    tr = straight_trajectory
    sc = PathScanner(tr, AV, 1.0)
    i = sc.last_feasible_index(0.0, field_of(wall_world(12.0)))
    assert tr.arc_length_at(i) == pytest.approx(12.0 - 1.2, abs=0.15)
    assert sc.last_feasible_index(0.0, EmptyField()) == pytest.approx(tr.n)


def test_points_ahead_are_the_path_interpolated_at_each_scan_step(straight_trajectory):
    """The scan's points are np.interp of the path over arc length at s0 + k * spacing (the end
    itself once), exactly, from anywhere on the path, in both directions."""
    from mpc_teleop.path import polyline
    from mpc_teleop.trajectory import from_path

    bent = from_path(polyline([[0, 0, 1.5], [6, 0, 1.5], [6, 5, 2.5], [1, 5, 2.5]], corner_radius=1.0))
    for tr in (straight_trajectory, bent):
        sc = PathScanner(tr, AV, 1.0)
        keep = np.concatenate([[True], np.diff(tr.arc_length) > 1e-9])
        xp, fp = tr.arc_length[keep], tr.position[keep]
        rng = np.random.default_rng(3)
        for index in [0.0, float(tr.n), tr.n - 0.5, *rng.uniform(0.0, tr.n, 60)]:
            for s in (1, -1):
                arc, idx, pos = sc.points_ahead(index, s)
                s0 = tr.arc_length_at(index)
                end = tr.length if s > 0 else 0.0
                assert arc[0] == s0 and (arc[-1] == end or len(arc) == len(sc._steps))
                want = np.column_stack([np.interp(arc, xp, fp[:, k]) for k in range(3)])
                assert np.array_equal(pos, want)
                assert idx[0] == index
                assert np.array_equal(idx[1:], np.interp(arc, xp, np.flatnonzero(keep).astype(float))[1:])


class _Movable(DistanceField):
    """A wall at x = ``wall`` whose position may change in place; counts the points queried."""

    def __init__(self, wall: float, version: int | None) -> None:
        self.wall, self._version, self.queried = wall, version, 0

    @property
    def version(self):
        return self._version

    def query(self, points):
        points = np.atleast_2d(points)
        self.queried += len(points)
        nearest = points.copy()
        nearest[:, 0] = self.wall
        return np.abs(self.wall - points[:, 0]), nearest


def test_a_scan_is_reused_only_for_the_same_field_version_index_and_direction(straight_trajectory):
    tr = straight_trajectory
    i = float(tr.index_at_arc_length(8.0))
    mav = np.array([7.9, 0.0, 2.0])
    for version in (0, None):
        sc = PathScanner(tr, AV, 1.0)
        field = _Movable(12.0, version)
        first = sc.scan(i, +1, field, mav)
        n = field.queried
        again = sc.scan(i, +1, field, mav + [0.05, 0.0, 0.0])  # the MAV moved, the index did not
        assert again.index == first.index and np.array_equal(again.collision_points, first.collision_points)
        assert again.clearance == pytest.approx(first.clearance - 0.05)  # the MAV's own, measured anew
        assert again.mav_distance == pytest.approx(first.mav_distance - 0.05)
        # a field of a known version is asked for the MAV's clearance only; one without, everything
        assert field.queried - n == (1 if version is not None else n)
        # the wall moved, and the field says so (a new version): the scan sees where it is now
        field.wall = 11.0
        if version is not None:
            field._version = version + 1
        moved = sc.scan(i, +1, field, mav)
        assert tr.arc_length_at(moved.index) == pytest.approx(11.0 - 1.2, abs=0.12)
        # the same index the other way, or another field object: scanned anew
        assert not sc.scan(i, -1, field, mav).found
        other = _Movable(10.5, 1 if version is None else version + 1)
        assert tr.arc_length_at(sc.scan(i, +1, other, mav).index) == pytest.approx(10.5 - 1.2, abs=0.12)
        here = sc.scan(i, +1, other, mav)
        ahead = tr.arc_length_at(i + 30.0) - tr.arc_length_at(i)
        assert sc.scan(i + 30.0, +1, other, mav).path_distance == pytest.approx(
            here.path_distance - ahead, abs=0.06
        )


def test_a_field_without_a_version_is_scanned_afresh_every_time(straight_trajectory):
    class Duck:  # only query(): no DistanceField base, no version, no observed()
        def __init__(self) -> None:
            self.points: list[int] = []

        def query(self, points):
            self.points.append(len(points))
            return _Movable(12.0, None).query(points)

    tr = straight_trajectory
    sc, duck = PathScanner(tr, AV, 1.0), Duck()
    i, mav = float(tr.index_at_arc_length(8.0)), np.array([7.9, 0.0, 2.0])
    from mpc_teleop.step_inputs import CheckedField

    for field in (CheckedField(duck, 0.0), CheckedField(duck, 0.0)):
        assert sc.scan(i, +1, field, mav).found
    assert len(duck.points) == 2 and duck.points[1] == duck.points[0] > 1  # the whole scan both times


@pytest.mark.skipif(
    __import__("mpc_teleop.scan_kernel", fromlist=["x"]).ahead_kernel() is None, reason="no numba"
)
def test_compiled_points_ahead_are_numpys(straight_trajectory):
    """The compiled points ahead are the numpy path's, bit for bit, anywhere on the path (and off
    its ends), in both directions, for the scan's and any other length, with spare rows."""
    from mpc_teleop.path import polyline
    from mpc_teleop.trajectory import from_path

    bent = from_path(polyline([[0, 0, 1.5], [6, 0, 1.5], [6, 5, 2.5], [1, 5, 2.5]], corner_radius=1.0))
    rng = np.random.default_rng(4)
    for tr in (straight_trajectory, bent):
        fast, plain = PathScanner(tr, AV, 1.0, compiled=True), PathScanner(tr, AV, 1.0, compiled=False)
        assert fast.compiled and not plain.compiled
        odd = [0.0, float(tr.n), tr.n - 0.5, -3.0, tr.n + 2.5, np.inf, -np.inf, 1e-300]
        for index in [*odd, *rng.uniform(0.0, tr.n, 80)]:
            for s in (1, -1):
                for length in (None, 0.0, 0.05, 2.3, 1e3):
                    a, b = fast.points_ahead(index, s, length), plain.points_ahead(index, s, length)
                    for x, y in zip(a, b, strict=True):
                        assert x.shape == y.shape and np.array_equal(x, y)
                a, b = fast._ahead(index, s, fast._steps, 1), plain._ahead(index, s, plain._steps, 1)
                assert all(np.array_equal(x[: len(a[0])], y[: len(b[0])]) for x, y in zip(a, b, strict=True))
                assert a[2].shape == b[2].shape == (len(a[0]) + 1, 3)
        with pytest.raises(ValueError):  # a NaN index: the numpy path's error (the step reads a blind scan)
            fast.points_ahead(float("nan"), 1)


def test_scan_flies_the_same_compiled_or_not(straight_trajectory):
    tr = straight_trajectory
    field = field_of(wall_world(12.0))
    fast, plain = PathScanner(tr, AV, 1.0), PathScanner(tr, AV, 1.0, compiled=False)
    for index in np.linspace(0.0, tr.n, 40):
        for s in (1, -1):
            mav = np.array([tr.arc_length_at(index), 0.1, 2.0])
            a, b = fast.scan(float(index), s, field, mav), plain.scan(float(index), s, field, mav)
            assert (a.found, a.index, a.path_distance, a.clearance, a.free_index) == (
                b.found,
                b.index,
                b.path_distance,
                b.clearance,
                b.free_index,
            ) or (np.isnan(a.index) and np.isnan(b.index) and a.free_index == b.free_index)
            assert np.array_equal(a.collision_points, b.collision_points)


@pytest.mark.skipif(
    __import__("mpc_teleop.scan_kernel", fromlist=["x"]).inside_kernel() is None, reason="no numba"
)
def test_compiled_inside_test_is_numpys():
    """Norms in scan order with NaN, exactly 1, plateaus within 1e-12, any length: the same points
    inside and the same first approached one as the numpy path's."""
    from mpc_teleop.obstacles import collision_ahead
    from mpc_teleop.scan_kernel import inside_kernel

    test = inside_kernel()
    rng = np.random.default_rng(5)
    rows = np.empty(200, dtype=np.intp)
    edge = np.array([0.2, 0.5, 0.5 + 1e-12])  # the third point approached exactly at the tolerance
    assert test(edge.copy(), rows) == (3, 2)
    assert test(np.array([0.5, 0.5 + 1e-12]), rows) == (2, 0)  # so is the second from the first
    for k in range(3000):
        n = int(rng.integers(0, 40)) if k > 10 else k % 4
        m = (
            rng.choice([0.2, 0.5, 1.0, 1.0 + 1e-13, 1.5, np.nan, np.inf], n)
            if k % 2
            else rng.uniform(0, 2, n)
        )
        if n > 3 and k % 3 == 0:  # plateaus within, at and beyond the approach tolerance
            step = (0.5e-12, 1e-12, 2e-12)[k % 9 // 3]
            m[1], m[3] = m[0] + step, m[2] - step
            m[2] = m[1] + step
        plain = m.copy()
        plain[np.isnan(plain)] = np.inf
        hits = np.flatnonzero(collision_ahead(plain))
        count, first = test(m, rows)
        assert np.array_equal(m, plain)  # NaN read as inf, in place
        assert np.array_equal(rows[:count], np.flatnonzero(plain <= 1.0))
        assert first == (int(hits[0]) if hits.size else -1)
