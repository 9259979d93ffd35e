"""Campaign cases that failed (2000-flight campaign, 2026-12-13), kept as regression tests.

Every failing case started inside d_safe *and* flew in wind: eq. (9) alone has no integral action,
so a steady wind left a position offset of about c w / K_p, which carried a MAV that was already too
close further in. The external force is now estimated and fed forward (the disturbance observer of
mpc_teleop.guidance, seeded at the start from the hovering attitude), and the cases fly in stronger
wind than then (the campaign's wind now goes up to 3 m/s).
"""

import dataclasses

import pytest

from benchmarks.campaign import fly_case
from mpc_teleop.params import ControllerConfig

WIND_INSIDE_SAFE = [694, 390, 834]  # were: collision, collision, breach (analytic)


@pytest.mark.parametrize("seed", WIND_INSIDE_SAFE)
def test_start_inside_d_safe_in_wind_never_goes_deeper(seed):
    (record,) = fly_case(seed, [("analytic", ControllerConfig(law="analytic"))])
    assert not record.get("failed"), record.get("error")
    assert not record["breach"] and record["collisions"] == 0


def test_the_same_case_without_wind_is_safe():
    """Seed 694 flown without wind, gusts, noise or latency (its obstacle inside d_safe at the start
    kept): no breach, no collision. What failed above was the disturbance rejection, not the start."""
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
