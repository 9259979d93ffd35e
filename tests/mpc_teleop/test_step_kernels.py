"""The path scan's compiled norms and the field answer's compiled check give numpy's answers."""

import numpy as np
import pytest

from mpc_teleop.scan_kernel import answer_kernel, norms_kernel
from mpc_teleop.step_inputs import _answer_fault

NO_NUMBA = norms_kernel() is None or answer_kernel() is None


@pytest.mark.skipif(NO_NUMBA, reason="no numba")
def test_scan_norms_are_numpys_to_rounding_on_views_with_nan_and_inf():
    norms = norms_kernel()
    weights = np.array([1.0, 1.0, 4.0]) / 1.2**2
    rng = np.random.default_rng(11)
    for k in range(500):
        m = int(rng.integers(0, 130))
        table = rng.normal(0.0, 3.0, (m + 1, 4))  # the scan's points: a view of 3 of 4 columns
        pos = table[:m, :3]
        nearest = rng.normal(0.0, 3.0, (m, 3))
        if m and k % 3 == 0:
            nearest[int(rng.integers(0, m)), int(rng.integers(0, 3))] = (np.nan, np.inf, -np.inf)[k % 9 // 3]
        out = np.full(140, -1.0)
        norms(nearest, pos, weights, out)
        h = nearest - pos
        want = (h * h) @ weights
        got = out[:m]
        assert np.array_equal(np.isnan(got), np.isnan(want)) and np.all(out[m:] == -1.0)
        fin = np.isfinite(want)
        assert np.array_equal(got[~fin & ~np.isnan(want)], want[~fin & ~np.isnan(want)])
        assert np.allclose(got[fin], want[fin], rtol=1e-14, atol=0.0)


@pytest.mark.skipif(NO_NUMBA, reason="no numba")
def test_field_answer_check_is_numpys():
    rng = np.random.default_rng(12)
    special = [np.nan, np.inf, -np.inf, -1e-300, -0.0, 0.0, 1e308]
    faults = set()
    for k in range(3000):
        n = int(rng.integers(1, 12))
        dist = rng.uniform(0.0, 5.0, n)
        nearest = rng.normal(0.0, 3.0, (n, 3))
        for _ in range(int(rng.integers(0, 3))):
            if k % 2:
                dist[int(rng.integers(0, n))] = special[int(rng.integers(0, len(special)))]
            else:
                nearest[int(rng.integers(0, n)), int(rng.integers(0, 3))] = special[int(rng.integers(0, len(special)))]
        if k % 5 == 0:  # huge finite points whose sum overflows: still a good answer
            nearest[:] = 1.7e308
        with np.errstate(over="ignore", invalid="ignore"):  # numpy's sum of huge or infinite points
            got, want = _answer_fault(dist, nearest), _answer_fault(dist, nearest, compiled=False)
        assert got == want, (dist, nearest)
        faults.add(got)
        view = np.zeros((n, 4))  # non-contiguous rows of the same values
        view[:, :3] = nearest
        assert _answer_fault(dist, view[:, :3]) == want
    assert faults == {0, 1, 2}
    assert _answer_fault(np.zeros(2, dtype=np.float32), np.zeros((2, 3))) == 0  # numba refuses it: numpy's
