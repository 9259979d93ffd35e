"""Perception, estimation and map entry points raise only their documented errors on bad input,
and keep their state finite."""

from __future__ import annotations

import math
import random
import tracemalloc

import numpy as np
import pytest

from perception.errors import CalibrationError, MapError
from perception.kalman import (
    HeightMeasurement,
    InertialInput,
    KalmanFilter,
    PoseMeasurement,
)
from perception.mapping import MapDistanceField
from perception.occupancy import OccupancyMap, OccupancyParams
from perception.stereo import StereoCalibration


def _hover(t: float) -> InertialInput:
    return InertialInput(t, np.array([0.0, 0.0, 9.81]), 0.0, 0.0, 0.0)


def _filter_ok(kf: KalmanFilter) -> None:
    assert np.all(np.isfinite(kf.x)) and np.all(np.isfinite(kf.P))
    assert np.min(np.linalg.eigvalsh(0.5 * (kf.P + kf.P.T))) > -1e-9


def _fed(steps: int = 50) -> KalmanFilter:
    kf = KalmanFilter(position=np.zeros(3))
    for k in range(1, steps + 1):
        assert kf.predict(_hover(0.01 * k))
    return kf


def test_predict_to_absurd_times_is_skipped_not_raised():
    kf = _fed()
    for t in (1e300, 1e9, math.inf, math.nan, -5.0):
        assert kf.predict(_hover(t)) is False
    assert kf.predict(InertialInput(0.6, np.array([1e300, 0.0, 0.0]), 0.0, 0.0, 0.0)) is False
    assert kf.predict(InertialInput(0.6, "up", 0.0, 0.0, 0.0)) is False  # type: ignore[arg-type]
    assert kf.predict(InertialInput(0.6, np.zeros(3), 1e300, 0.0, 0.0)) is False
    _filter_ok(kf)
    assert kf.predict(_hover(0.6))  # and it goes on


@pytest.mark.parametrize(
    "z",
    [
        PoseMeasurement(0.5, np.zeros(3), 0.0, 0.0, yaw_std=1e300),
        PoseMeasurement(0.5, np.zeros(3), 0.0, 0.0, position_std=math.inf),
        PoseMeasurement(0.5, np.zeros(3), 0.0, 0.0, position_std=0.0),
        PoseMeasurement(0.5, np.zeros(3), 0.0, 0.0, position_std=-1.0),
        PoseMeasurement(0.5, np.array([1e300, 0.0, 0.0]), 0.0, 0.0),
        PoseMeasurement(0.5, np.zeros(2), 0.0, 0.0),
        PoseMeasurement(math.nan, np.zeros(3), 0.0, 0.0),
        PoseMeasurement("now", np.zeros(3), 0.0, 0.0),  # type: ignore[arg-type]
        HeightMeasurement(0.5, 1.0, std=math.nan),
        HeightMeasurement(0.5, math.inf),
    ],
)
def test_absurd_corrections_are_rejected_with_the_state_kept(z):
    kf = _fed()
    before = kf.x.copy()
    c = kf.correct(z)
    assert not c.accepted
    _filter_ok(kf)
    assert np.allclose(kf.x, before)


def test_seeded_filter_fuzz_never_raises_and_stays_finite():
    rng = random.Random(3)
    kf = _fed()
    t = 0.5
    junk = [math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0, 1e-300, 1e9]
    for _ in range(1500):
        t += rng.choice([0.01, 0.01, 0.01, rng.choice(junk)])
        f = np.array([rng.choice([0.0, 9.81, rng.choice(junk)]) for _ in range(3)])
        kf.predict(InertialInput(t, f, rng.choice([0.0, rng.choice(junk)]), 0.0, 0.0))
        if rng.random() < 0.3:
            kf.correct(
                PoseMeasurement(
                    rng.choice([kf.time, t, rng.choice(junk)]),
                    np.array([rng.choice([0.0, rng.choice(junk)]) for _ in range(3)]),
                    rng.choice([0.0, rng.choice(junk)]),
                    0.0,
                    rng.choice([None, rng.choice(junk)]),
                    rng.choice([None, rng.choice(junk)]),
                )
            )
        _filter_ok(kf)


@pytest.mark.parametrize(
    "content",
    [
        b"",
        b"\x00\xff\xfe garbage {{{",
        b"%YAML:1.0\nK1: 5\n",
        b"%YAML:1.0\nK1: !!opencv-matrix\n  rows: 3\n  cols: 3\n  dt: d\n  data: [1,2",
        b"<?xml version='1.0'?><opencv_storage><K1>abc</K1></opencv_storage>",
        b'{"K1": [1, 2, 3]}',
    ],
)
def test_calibration_load_on_garbage_is_a_calibration_error(tmp_path, content):
    p = tmp_path / "calib.yml"
    p.write_bytes(content)
    with pytest.raises(CalibrationError):
        StereoCalibration.load(p)


def test_no_range_limit_and_a_far_point_do_not_exhaust_memory():
    m = OccupancyMap((-5.0, -5.0, 0.0), (20.0, 5.0, 5.0), OccupancyParams(max_range=0.0))
    tracemalloc.start()
    try:
        stats = m.insert_point_cloud([[1e9, 0.0, 1.0], [3.0, 0.0, 1.0]], [0.0, 0.0, 1.0])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50e6 and stats.rays == 2
    m.insert_point_cloud([[3.0, 0.0, 1.0]], [-1e9, 3e8, 1.0])  # a far sensor origin too


def test_a_field_stamp_must_be_a_time():
    with pytest.raises(MapError):
        MapDistanceField(np.full((2, 2, 2), np.inf, np.float32), np.zeros(3), 0.1, math.nan)
    MapDistanceField(np.full((2, 2, 2), np.inf, np.float32), np.zeros(3), 0.1, math.inf)  # always fresh


def test_refresh_with_a_nan_stamp_is_a_map_error():
    from perception.mapping import MapDistanceTransform

    m = OccupancyMap((-2.0, -2.0, 0.0), (2.0, 2.0, 2.0))
    edt = MapDistanceTransform(m)
    for stamp in (math.nan, math.inf, -math.inf, None):
        with pytest.raises(MapError):
            edt.refresh([0.0, 0.0, 1.0], stamp)  # type: ignore[arg-type]


def test_the_perceived_map_takes_any_message_and_any_clock():
    from perception.pipeline import PerceivedMap

    pm = PerceivedMap(((-2.0, -2.0, 0.0), (2.0, 2.0, 2.0)))
    for junk in (None, 5, "frame", object()):
        pm.feed(junk, None)  # not a stereo frame: ignored
    for now in (math.nan, math.inf, -math.inf):
        assert pm.field(now) is not None
