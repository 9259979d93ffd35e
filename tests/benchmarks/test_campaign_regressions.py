"""Campaign cases that failed (2000-flight campaign, 2026-12-13), kept as regression tests.

Every failing case started inside d_safe *and* flew in wind: the PD of eq. (9) has no integral
action, so a steady wind leaves a position offset of about c w / K_p (0.15 m at 1.2 m/s with the
simulator's drag), which carries a MAV that is already too close further in. Nominal cases (no
wind, noise, latency or late map) had no breach for either law. These tests are expected to fail
until the guidance rejects steady disturbances; they turn into failures of the suite (strict) the
day they pass, so the marker is removed then.
"""

import dataclasses

import pytest

from benchmarks.campaign import fly_case
from mpc_teleop.params import ControllerConfig

WIND_INSIDE_SAFE = [694, 390, 834]  # collision, collision, breach (analytic)


@pytest.mark.xfail(
    strict=True, reason="no integral action in eq. (9): wind pushes a MAV that starts inside d_safe deeper"
)
@pytest.mark.parametrize("seed", WIND_INSIDE_SAFE)
def test_start_inside_d_safe_in_wind_never_goes_deeper(seed):
    (record,) = fly_case(seed, [("analytic", ControllerConfig(law="analytic"))])
    assert not record.get("failed"), record.get("error")
    assert not record["breach"] and record["collisions"] == 0


def test_the_same_case_without_wind_is_safe():
    """Seed 694 flown without wind, gusts, noise or latency (its obstacle inside d_safe at the start
    kept): no breach, no collision. What fails above is the disturbance rejection, not the start."""
    from benchmarks import campaign_worlds

    spec = dataclasses.replace(
        campaign_worlds.make_case(694),
        wind_mean=(0.0, 0.0, 0.0),
        gust_std=0.0,
        position_noise=0.0,
        velocity_noise=0.0,
        command_latency=0.0,
    )
    record, _ = campaign_worlds.fly(
        spec, ControllerConfig(law="analytic"), "analytic", campaign_worlds.prepare(spec)
    )
    assert not record["breach"] and record["collisions"] == 0
