"""The filter's prediction and correction against hand-worked values, delayed measurements, gating."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.kalman import (
    EstimationError,
    HeightMeasurement,
    InertialInput,
    KalmanFilter,
    KalmanParams,
    KeyframeSwitch,
    PoseMeasurement,
    VoAnchor,
)

G = 9.81
UNIT = KalmanParams(
    accel_noise_density=0.5,
    bias_walk=0.0,
    yaw_offset_walk=0.0,
    position_noise=1.0,
    yaw_noise=1.0,
    initial_position_std=1.0,
    initial_velocity_std=1.0,
    initial_bias_std=1.0,
    initial_yaw_offset_std=1.0,
)


def level(t: float, f=(0.0, 0.0, G), yaw: float = 0.0) -> InertialInput:
    return InertialInput(t, np.asarray(f, dtype=float), 0.0, 0.0, yaw)


def test_prediction_worked_values() -> None:
    kf = KalmanFilter(UNIT)
    assert kf.predict(level(0.1, (0.2, 0.0, G)))
    # a = (0.2, 0, 0): p = a dt^2 / 2, v = a dt
    np.testing.assert_allclose(kf.position, [0.001, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(kf.velocity, [0.02, 0.0, 0.0], atol=1e-15)
    P = kf.P
    # P_pp = 1 + dt^2 + (dt^2/2)^2 + q dt^3 / 3, q = 0.25
    assert P[0, 0] == pytest.approx(1 + 0.01 + 0.000025 + 0.25 * 0.001 / 3, abs=1e-12)
    # P_pv = dt + (dt^2/2) dt + q dt^2 / 2
    assert P[0, 3] == pytest.approx(0.1 + 0.0005 + 0.25 * 0.01 / 2, abs=1e-12)
    # P_vv = 1 + dt^2 + q dt
    assert P[3, 3] == pytest.approx(1 + 0.01 + 0.025, abs=1e-12)
    # bias couples through -R dt^2/2 and -R dt (R = I, level)
    assert P[0, 6] == pytest.approx(-0.005) and P[3, 6] == pytest.approx(-0.1)
    assert P[9, 9] == pytest.approx(1.0)


def test_prediction_rotates_with_attitude_and_yaw_offset() -> None:
    # the autopilot reads yaw 0, the filter's offset is +90 deg: body x thrust goes to world +y
    kf = KalmanFilter(KalmanParams(initial_yaw_offset_std=0.0), yaw_offset=math.pi / 2)
    kf.predict(level(0.1, (1.0, 0.0, G)))
    np.testing.assert_allclose(kf.velocity, [0.0, 0.1, 0.0], atol=1e-12)


def test_update_worked_values() -> None:
    kf = KalmanFilter(UNIT)
    c = kf.correct(PoseMeasurement(0.0, np.array([2.0, 0.0, 0.0]), yaw=1.4, autopilot_yaw=1.0))
    assert c.accepted and c.reason == "ok"
    # K = P / (P + R) = 1/2 for position and yaw offset; S = 2
    np.testing.assert_allclose(kf.position, [1.0, 0.0, 0.0])
    assert kf.yaw_offset == pytest.approx(0.2)
    assert c.mahalanobis2 == pytest.approx(4 / 2 + 0.16 / 2)
    assert kf.P[0, 0] == pytest.approx(0.5) and kf.P[9, 9] == pytest.approx(0.5)
    assert kf.P[3, 3] == pytest.approx(1.0)  # velocity uncorrelated with position: untouched
    assert kf.yaw(1.0) == pytest.approx(1.2)


def _inputs(n: int, seed: int, dt: float = 0.01) -> list[InertialInput]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(1, n + 1):
        f = np.array([0.0, 0.0, G]) + rng.normal(0.0, 0.5, 3)
        out.append(InertialInput(k * dt, f, *rng.normal(0.0, 0.1, 2), float(rng.uniform(-3, 3))))
    return out


def test_delayed_measurement_equals_on_time_then_repropagated() -> None:
    inputs = _inputs(60, seed=1)
    z = PoseMeasurement(inputs[19].time, np.array([0.05, -0.03, 0.02]), yaw=0.3, autopilot_yaw=0.25)
    on_time, late, none = KalmanFilter(), KalmanFilter(), KalmanFilter()
    for k, u in enumerate(inputs):
        on_time.predict(u)
        late.predict(u)
        none.predict(u)
        if k == 19:
            assert on_time.correct(z).accepted
    c = late.correct(z)
    assert c.accepted and c.replayed == 40 and c.delay == pytest.approx(0.4)
    np.testing.assert_allclose(late.x, on_time.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(late.P, on_time.P, rtol=0, atol=1e-12)
    assert np.max(np.abs(none.x - on_time.x)) > 1e-3  # the measurement mattered


def test_two_delayed_measurements_in_any_arrival_order() -> None:
    inputs = _inputs(50, seed=2)
    z1 = PoseMeasurement(inputs[10].time, np.array([0.02, 0.0, 0.0]), 0.1, 0.05)
    z2 = PoseMeasurement(inputs[30].time, np.array([0.1, 0.05, -0.02]), 0.2, 0.1)
    a, b = KalmanFilter(), KalmanFilter()
    for k, u in enumerate(inputs):
        a.predict(u)
        b.predict(u)
        if k == 10:
            a.correct(z1)
        if k == 30:
            a.correct(z2)
    b.correct(z1)
    b.correct(z2)
    np.testing.assert_allclose(b.x, a.x, atol=1e-12)


def test_outlier_rejected_and_state_unchanged() -> None:
    kf = KalmanFilter()
    for u in _inputs(20, seed=3):
        kf.predict(u)
    before, p_before = kf.x, kf.P
    c = kf.correct(PoseMeasurement(kf.time, kf.position + [2.0, 0.0, 0.0], 0.0, 0.0))
    assert not c.accepted and c.reason == "outlier" and c.mahalanobis2 > kf.params.gate
    np.testing.assert_array_equal(kf.x, before)
    np.testing.assert_array_equal(kf.P, p_before)
    ok = kf.correct(PoseMeasurement(kf.time, kf.position + [0.01, 0.0, 0.0], 0.0, 0.0))
    assert ok.accepted and kf.rejected == 1 and kf.accepted == 1


def test_late_measurement_gated_at_its_own_time() -> None:
    # flying at 1 m/s: the position 0.5 s ago is 0.5 m behind, far outside the current gate,
    # yet consistent with the estimate at its stamp
    kf = KalmanFilter(time=0.0, velocity=np.array([1.0, 0.0, 0.0]))
    for k in range(1, 81):
        kf.predict(level(k * 0.01))
    old = PoseMeasurement(0.3, np.array([0.3, 0.0, 0.0]), 0.0, 0.0)
    y, s = kf.innovation(kf.x, kf.P, old)
    assert float(y @ np.linalg.solve(s, y)) > kf.params.gate
    assert kf.correct(old).accepted


def test_too_old_future_and_nonfinite_rejected() -> None:
    kf = KalmanFilter(KalmanParams(history=0.2))
    for k in range(1, 51):
        kf.predict(level(k * 0.01))
    assert kf.correct(PoseMeasurement(0.1, np.zeros(3), 0.0, 0.0)).reason == "too old"
    assert kf.correct(PoseMeasurement(0.6, np.zeros(3), 0.0, 0.0)).reason == "in the future"
    assert kf.correct(PoseMeasurement(0.45, np.array([np.nan, 0, 0]), 0.0, 0.0)).reason == "non-finite"
    assert not kf.predict(level(0.5))  # not after the current estimate
    assert kf.skipped_inputs == 1


def test_yaw_offset_wraps() -> None:
    kf = KalmanFilter(UNIT, yaw_offset=math.pi - 0.05)
    kf.correct(PoseMeasurement(0.0, np.zeros(3), yaw=-math.pi + 0.05, autopilot_yaw=0.0))
    # innovation +0.1 (across the cut), gain 1/2
    assert kf.yaw_offset == pytest.approx(-math.pi, abs=1e-9) or kf.yaw_offset == pytest.approx(math.pi)


def test_bad_params() -> None:
    with pytest.raises(EstimationError, match="gate"):
        KalmanParams(gate=0.0)
    with pytest.raises(EstimationError, match="position"):
        KalmanFilter(position=np.array([1.0, 2.0]))


@settings(derandomize=True, max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.integers(5, 40))
def test_covariance_stays_symmetric_positive(seed: int, period: int) -> None:
    rng = np.random.default_rng(seed)
    kf = KalmanFilter()
    for k, u in enumerate(_inputs(120, seed)):
        kf.predict(u)
        if k % period == 0:
            kf.correct(PoseMeasurement(u.time, kf.position + rng.normal(0, 0.03, 3), 0.0, 0.0))
    p = kf.P
    np.testing.assert_allclose(p, p.T, atol=1e-12)
    assert np.min(np.linalg.eigvalsh(p[:10, :10])) > 0  # the navigation states
    assert np.min(np.linalg.eigvalsh(p)) > -1e-12  # the odometry drift, unexcited here, may be singular
    assert np.all(np.isfinite(kf.x))


# -- the odometry's drifting frame and the telemeter ------------------------------------------------


def test_anchor_resets_the_odometry_frame_worked_values() -> None:
    kf = KalmanFilter(UNIT, position=np.array([1.0, 2.0, 3.0]), yaw_offset=0.1)
    c = kf.anchor(VoAnchor(0.0, np.array([1.5, 2.0, 3.0]), yaw=0.6, autopilot_yaw=0.3))
    assert c.accepted
    # d = a - p, dchi = yaw - autopilot_yaw - dpsi
    np.testing.assert_allclose(kf.odometry_drift, [0.5, 0.0, 0.0])
    assert kf.x[13] == pytest.approx(0.2)
    P = kf.P
    # e_d = -e_p: the drift's covariance is the position's, fully anti-correlated with it
    np.testing.assert_allclose(P[10:13, 10:13], P[0:3, 0:3])
    np.testing.assert_allclose(P[0:3, 10:13], -P[0:3, 0:3])
    assert P[13, 13] == pytest.approx(P[9, 9]) and P[9, 13] == pytest.approx(-P[9, 9])
    # so the position in the odometry's frame, p + d, is known exactly at the anchor
    assert kf.local_position_covariance_trace == pytest.approx(0.0, abs=1e-12)
    assert kf.position_covariance_trace == pytest.approx(3.0)


def test_drift_steps_at_keyframe_switches() -> None:
    params = KalmanParams(drift_walk=0.1, yaw_drift_walk=0.02, drift_time_walk=0.0, accel_noise_density=0.0)
    kf = KalmanFilter(params, velocity=np.array([2.0, 0.0, 0.0]))
    for k in range(1, 101):
        kf.predict(level(k * 0.01))
    # flying within one keyframe: no drift
    np.testing.assert_allclose(np.diag(kf.P)[10:14], 0.0, atol=1e-15)
    assert kf.keyframe(KeyframeSwitch(0.5, 1.5)).accepted
    # q_d s per axis, q_chi s, s = 1.5 m since the previous keyframe
    np.testing.assert_allclose(np.diag(kf.P)[10:13], 0.015, rtol=1e-9)
    assert kf.P[13, 13] == pytest.approx(0.0006)
    assert kf.keyframe(KeyframeSwitch(2.0, 1.0)).reason == "in the future"


def test_relative_poses_do_not_make_the_absolute_position_certain() -> None:
    # after an anchor, the odometry tells where the MAV is relative to it: a thousand poses later
    # the absolute position is no better known than at the anchor (it only drifts further)
    params = KalmanParams(initial_position_std=0.5)
    kf = KalmanFilter(params)
    rng = np.random.default_rng(4)
    kf.anchor(VoAnchor(0.0, kf.position, 0.0, 0.0))
    at_anchor = kf.position_covariance_trace
    for k, u in enumerate(_inputs(300, seed=4)):
        kf.predict(u)
        if k % 50 == 49:
            kf.keyframe(KeyframeSwitch(u.time, 0.5))
        if k % 5 == 0:
            kf.correct(
                PoseMeasurement(u.time, kf.position + kf.odometry_drift + rng.normal(0, 0.03, 3), 0.0, 0.0)
            )
    assert kf.position_covariance_trace >= at_anchor
    assert kf.local_position_covariance_trace < 0.01  # while the local position stays well known
    # whereas the same poses fused with an unanchored frame (absolute) shrink it
    absolute = KalmanFilter(params)
    for k, u in enumerate(_inputs(300, seed=4)):
        absolute.predict(u)
        if k % 5 == 0:
            absolute.correct(PoseMeasurement(u.time, absolute.position + rng.normal(0, 0.03, 3), 0.0, 0.0))
    assert absolute.position_covariance_trace < 0.01 * at_anchor


def test_height_update_worked_values_and_outlier() -> None:
    kf = KalmanFilter(dataclasses.replace(UNIT, height_noise=1.0), position=np.array([0.0, 0.0, 2.0]))
    c = kf.correct(HeightMeasurement(0.0, 3.0))
    assert c.accepted and c.mahalanobis2 == pytest.approx(0.5)
    assert kf.position[2] == pytest.approx(2.5) and kf.P[2, 2] == pytest.approx(0.5)
    assert kf.position[0] == 0.0 and kf.P[0, 0] == pytest.approx(1.0)
    # a crate 1.5 m tall under a MAV whose height is known to 2 cm: rejected
    tight = KalmanFilter(position=np.array([0.0, 0.0, 2.0]))
    crate = tight.correct(HeightMeasurement(0.0, 0.5))
    assert not crate.accepted and crate.reason == "outlier"
    assert tight.position[2] == 2.0
    assert tight.correct(HeightMeasurement(0.0, math.nan)).reason == "non-finite"


def test_delayed_pose_after_an_anchor_equals_on_time() -> None:
    inputs = _inputs(60, seed=5)
    anchor = VoAnchor(inputs[9].time, np.array([0.01, 0.0, 0.0]), 0.2, 0.15)
    z = PoseMeasurement(inputs[29].time, np.array([0.05, -0.03, 0.02]), yaw=0.3, autopilot_yaw=0.25)
    h = HeightMeasurement(inputs[4].time, 0.01)
    on_time, late = KalmanFilter(), KalmanFilter()
    for k, u in enumerate(inputs):
        on_time.predict(u)
        late.predict(u)
        if k == 4:
            assert on_time.correct(h).accepted
        if k == 9:
            assert on_time.anchor(anchor).accepted
            assert late.anchor(anchor).accepted
        if k == 29:
            assert on_time.correct(z).accepted
    assert late.correct(z).accepted
    assert late.correct(h).accepted  # older than the anchor: replayed through it
    np.testing.assert_allclose(late.x, on_time.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(late.P, on_time.P, rtol=0, atol=1e-12)


def _drifting_flight(seed: int, params: KalmanParams, switches: bool) -> float:
    """Mean position NEES of a 20 s flight at 1 m/s with an odometry that drifts as the filter's
    model says (a random step of q_d * 1.5 m per axis every 1.5 m), a telemeter and a noisy IMU."""
    rng = np.random.default_rng(seed)
    kp = KalmanParams()
    dt, v = 0.01, np.array([1.0, 0.0, 0.0])
    p = np.array([0.0, 0.0, 1.5])
    kf = KalmanFilter(params, 0.0, p + rng.normal(0, kp.initial_position_std, 3), v)
    kf.anchor(VoAnchor(0.0, kf.position, 0.0, 0.0))
    drift = kf.position - p  # the odometry starts where the filter thinks the MAV is
    last_keyframe, nees = 0.0, []
    for k in range(1, 2001):
        t = k * dt
        p = p + v * dt
        f = np.array([0.0, 0.0, G]) + rng.normal(0, kp.accel_noise_density / math.sqrt(dt), 3)
        kf.predict(InertialInput(t, f, 0.0, 0.0, 0.0))
        if k % 7 == 0:
            kf.correct(PoseMeasurement(t, p + drift + rng.normal(0, kp.position_noise, 3), 0.0, 0.0))
            if p[0] - last_keyframe >= 1.5:
                drift = drift + rng.normal(0, kp.drift_walk * math.sqrt(1.5), 3)
                last_keyframe = p[0]
                if switches:
                    kf.keyframe(KeyframeSwitch(t, 1.5))
        if k % 5 == 0:
            kf.correct(HeightMeasurement(t, p[2] + rng.normal(0, kp.height_noise)))
        e = kf.position - p
        nees.append(float(e @ np.linalg.solve(kf.position_covariance, e)))
    return float(np.mean(nees))


def test_covariance_is_consistent_with_a_drifting_odometry() -> None:
    # data drawn from the filter's own model: the mean NEES over flights is near its dimension, 3
    nees = [_drifting_flight(seed, KalmanParams(), switches=True) for seed in range(12)]
    assert 1.5 < float(np.mean(nees)) < 5.0
    # the same poses taken as absolute (no drift model): the covariance lies, NEES far above 3
    naive = [_drifting_flight(seed, KalmanParams(), switches=False) for seed in range(12)]
    assert float(np.mean(naive)) > 20.0
