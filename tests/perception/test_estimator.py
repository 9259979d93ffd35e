"""The estimator in the loop: a short wall mission flown on the estimate, then the odometry is lost."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hardware.runtime import RuntimeParams
from hardware.sim import scenarios
from hardware.sim.runner import SimOptions, Simulation
from mpc_teleop.laws.base import STATUS_CODES, Status
from mpc_teleop.params import ControllerConfig
from perception.estimator import VO_STATUS_CODES, EstimatorParams
from perception.kalman import EstimationError

OUTAGE = 4.0  # s: the cameras go dark
DURATION = 9.0


@pytest.fixture(scope="module")
def flight():
    sc = dataclasses.replace(scenarios.get("wall"), duration=DURATION)
    params = EstimatorParams(vo_outages=((OUTAGE, 1e9),))
    return Simulation(sc, ControllerConfig(), SimOptions(seed=0, state="estimated", estimator=params)).run()


def test_estimate_tracks_truth_while_vo_runs(flight) -> None:
    s = flight.series
    before = s["t"] < OUTAGE
    err = np.hypot(np.hypot(s["est_x"] - s["x"], s["est_y"] - s["y"]), s["est_z"] - s["z"])
    assert np.sqrt(np.mean(err[before] ** 2)) < 0.1
    assert np.all(s["healthy"][before] == 1.0)
    assert np.sum(s["vo_status"] == VO_STATUS_CODES["tracking"]) > 40
    m = flight.summary
    assert m["ate_rmse_m"] > 0 and m["drift_percent"] >= 0 and m["vo_frames"] > 40


def test_vo_loss_brings_the_mav_to_a_stop(flight) -> None:
    result = flight
    s = r = result.series
    timeout = EstimatorParams().vo_timeout
    moving = (r["t"] > OUTAGE - 1.0) & (r["t"] < OUTAGE)
    assert np.mean(r["speed"][moving]) > 0.5  # it was flying when the cameras went dark
    # held while lost, then a landing (on the telemeter) after pose_hold_time without a healthy estimate
    events = [(e["to"], e["t"]) for e in result.extras["events"] if e["accepted"]]
    assert [x for x, _ in events] == ["waiting", "takeoff", "teleop", "pose_hold", "landing", "landed"]
    landing = events[4][1]
    assert landing == pytest.approx(OUTAGE + timeout + RuntimeParams().pose_hold_time, abs=0.05)
    lost = (s["t"] > OUTAGE + timeout) & (s["t"] < landing)
    assert np.all(s["healthy"][lost] == 0.0)
    assert np.all(s["healthy"][(s["t"] > 1.0) & (s["t"] < OUTAGE)] == 1.0)
    # the controller is told and brakes: estimate-lost stop, then at rest while the operator pushes on
    assert np.all(
        r["status_code"][lost & (r["t"] > OUTAGE + timeout + 0.05)] == STATUS_CODES[Status.ESTIMATE_LOST_STOP]
    )
    assert np.all(r["operator_speed"][(r["t"] > OUTAGE) & (r["t"] < landing)] > 0.5)
    # at rest within 2 s of being told (then only the inertial drift of dead reckoning remains)
    told = OUTAGE + timeout
    assert np.min(r["speed"][(r["t"] > told) & (r["t"] < told + 2.0)]) < 0.1
    travelled = np.sum(r["speed"][lost]) * 0.01
    v0 = r["speed"][lost][0]
    assert travelled < v0**2 / 2 + 1.0  # braking at a_stop = 1 m/s^2, plus the drift
    # and the reported uncertainty grew while dead-reckoning
    assert s["covariance_trace"][-1] > 5 * s["covariance_trace"][r["t"] < OUTAGE][-1]
    assert result.summary["collisions"] == 0


def test_reported_uncertainty_covers_the_error(flight) -> None:
    # through VO tracking and then dead reckoning, the true error stays inside the filter's own
    # +-3 std per axis: the controller's uncertainty check reads an honest covariance
    m = flight.summary
    assert m["within_3sigma_percent"] > 97.0
    assert m["nees_mean"] < 6.0
    # the telemeter holds the height while the cameras are dark
    s = flight.series
    assert m["height_readings"] > 100 and m["height_rejected"] == 0
    dark = (s["t"] > OUTAGE) & np.isfinite(s["teleop_time"])  # until the landing
    assert np.max(np.abs(s["est_z"] - s["z"])[dark]) < 0.03  # 0.04 m without it


def test_bad_params() -> None:
    with pytest.raises(EstimationError, match="camera_rate_hz"):
        EstimatorParams(camera_rate_hz=0.0)
    with pytest.raises(EstimationError, match="vo_outages"):
        EstimatorParams(vo_outages=((2.0, 1.0),))


def test_odometry_restarts_at_the_estimate_after_a_blackout() -> None:
    sc = dataclasses.replace(scenarios.get("wall"), duration=8.0)
    params = EstimatorParams(vo_outages=((3.0, 4.0),))
    s = (
        Simulation(sc, ControllerConfig(), SimOptions(seed=1, state="estimated", estimator=params))
        .run()
        .series
    )
    # unhealthy during the blackout, healthy again once the odometry restarted at the estimate
    assert np.any(s["healthy"][(s["t"] > 3.5) & (s["t"] < 4.0)] == 0.0)
    assert np.all(s["healthy"][s["t"] > 4.5] == 1.0)
    statuses = s["vo_status"][s["t"] >= 4.0 - 1e-6]
    assert VO_STATUS_CODES["keyframe"] in statuses and VO_STATUS_CODES["tracking"] in statuses
    # the dead-reckoning error is kept (the odometry cannot undo it), and the covariance says so
    err = np.abs(np.column_stack([s["est_x"] - s["x"], s["est_y"] - s["y"], s["est_z"] - s["z"]]))
    std = np.column_stack([s["std_x"], s["std_y"], s["std_z"]])
    after = s["t"] > 4.5
    assert np.all(err[after] <= 3 * std[after])
    assert np.min(s["covariance_trace"][after]) > s["covariance_trace"][s["t"] < 3.0][-1]
    # while the local uncertainty is back to what the odometry gives
    assert np.max(s["local_covariance_trace"][s["t"] > 5.0]) < 0.01
