"""Campaign cases that failed, kept as regression tests.

2000-flight campaign, 2026-12-13: every failing case started inside d_safe *and* flew in wind:
eq. (9) alone has no integral action, so a steady wind left a position offset of about c w / K_p,
which carried a MAV that was already too close further in. The external force is now estimated and
fed forward (the disturbance observer of mpc_teleop.guidance, seeded at the start from the hovering
attitude), and the cases fly in stronger wind than then (the campaign's wind now goes up to 3 m/s).

Partial campaign, 2026-12-15: flights that started inside d_safe went up to 0.042 m closer than
their start (seeds 52, 20, 77, 73, in wind and gusts): the MAV was held at the first path point (no
path behind it leads out) where gusts pushed it about, and the observer's fast start turned the
velocity noise into a force. The reference is now moved out of d_safe (``Controller._outside_safety``)
and the observer starts at its own bandwidth. Seed 198 (MPC) flew into a post: in a hold, the law's
speed crossed zero, the direction of travel flipped and the hold point was searched for on the far
side of the post; "behind" is now the direction the hold began in.

Default campaign, 2026-12-15 (one case in 20 on the full stack): full-stack seed 379 came 3.7 mm
closer than its start. The perceived map put its post 0.08 m too far, so the reference moved out
of d_safe lay a few centimetres from the MAV, too weak a pull against a rising gust; the reference
now goes ``avoidance.retreat_margin`` further out.
"""

import dataclasses

import pytest

from benchmarks.campaign import fly_case
from benchmarks.campaign_worlds import DEEPER_TOLERANCE
from mpc_teleop.params import ControllerConfig

WIND_INSIDE_SAFE = [694, 390, 834]  # were: collision, collision, breach (analytic)
DEEPER_THAN_START = [52, 20, 77, 73]  # were 0.042, 0.040, 0.030, 0.015 m closer than their start


@pytest.mark.parametrize("seed", WIND_INSIDE_SAFE)
def test_start_inside_d_safe_in_wind_never_goes_deeper(seed):
    (record,) = fly_case(seed, [("analytic", ControllerConfig(law="analytic"))])
    assert not record.get("failed"), record.get("error")
    assert not record["breach"] and record["collisions"] == 0


@pytest.mark.parametrize("seed", DEEPER_THAN_START)
def test_start_inside_d_safe_never_comes_closer_than_its_start(seed):
    (record,) = fly_case(seed, [("analytic", ControllerConfig(law="analytic"))])
    assert record["start_clearance_m"] < 0.6  # the case is what it was
    assert not record["breach"] and record["collisions"] == 0
    # from where the map first shows the MAV inside d_safe; seed 77's post enters the map 0.19 s late
    assert record["deeper_than_start_m"] - record["deeper_before_mapped_m"] <= DEEPER_TOLERANCE
    assert record["deeper_than_start_m"] < 0.005


def test_a_hold_never_looks_for_its_point_past_the_obstacle():
    (record,) = fly_case(198, [("mpc", ControllerConfig(law="mpc"))])
    assert record["collisions"] == 0 and not record["breach"]
    assert record["min_obstacle_distance_m"] >= record["start_clearance_m"] - DEEPER_TOLERANCE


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


def test_full_stack_flight_leaves_an_unseen_post_along_the_path():
    """Seed 0 on the full stack starts 0.52 m from a post that no pair can see (83 degrees left of
    the nose, behind the obstacle pair, and nearer than the stereo search reaches, 0.61 m). With one
    pair over a bare floor, the path ahead was never observed: the MAV hovered in 1.85 m/s of wind
    and 0.5 m/s gusts and drifted 4.9 cm towards the post. With a pair looking along the path and a
    backdrop to match against, it flies the path, away from the post."""
    from benchmarks.campaign_worlds import fly, make_case

    spec = dataclasses.replace(make_case(0), duration=6.0)
    record, _ = fly(spec, ControllerConfig(law="analytic"), "analytic", full_stack=True)
    assert record["start_clearance_m"] < 0.6 and record["unobserved_start"]  # counted apart
    assert len(record["rig"]) == 2
    assert record["final_progress"] > 0.5  # it flew
    assert record["path_not_seen_s"] < 1.0
    assert record["collisions"] == 0 and record["deeper_than_start_m"] <= DEEPER_TOLERANCE


def test_full_stack_stereo_sees_a_post_inside_d_safe():
    """Seed 20 on the full stack starts 0.38 m from a post in the obstacle pair's view. With the
    stereo search stopping at 0.62 m (96 px), the post was matched too far (mapped 0.65-0.75 m
    away) and the MAV drifted to 0.31 m of it; searching down to 0.34 m, the map shows the post
    inside d_safe from the first frames and the MAV is drawn out."""
    from benchmarks.campaign_worlds import fly, make_case

    spec = dataclasses.replace(make_case(20), duration=3.0)
    record, _ = fly(spec, ControllerConfig(law="analytic"), "analytic", full_stack=True)
    assert record["start_clearance_m"] < 0.4
    assert not record["unobserved_start"] and record["mapped_inside_at_s"] <= 0.2
    assert not record["breach"] and record["collisions"] == 0
    assert record["deeper_than_start_m"] <= DEEPER_TOLERANCE


@pytest.mark.parametrize("law", ["analytic", "mpc"])
def test_full_stack_start_inside_d_safe_is_drawn_out_against_a_gust(law):
    """Seed 379 on the full stack starts 0.509 m from a post on its path (its path blocked from the
    start), in 2.6 m/s of steady wind. The perceived map puts the post 0.08 m further than it is
    (0.589 m), so a reference moved out to d_safe + 0.05 m lay only 0.06 m from the MAV: K_p x 0.06
    m = 0.12 m/s^2 of pull, less than a gust rising towards the post (0.6 m/s on the normal,
    about 0.15 m/s^2 on the drag) before the disturbance observer had learned it; from 0.8 s to
    1.5 s the MAV came back 8 mm, 3.7 mm closer than its start. The reference now goes 0.15 m
    further out (``avoidance.retreat_margin``) and the MAV keeps moving out."""
    from benchmarks.campaign_worlds import fly, make_case

    spec = dataclasses.replace(make_case(379), duration=3.0)
    record, _ = fly(spec, ControllerConfig(law=law), law, full_stack=True)
    assert 0.5 < record["start_clearance_m"] < 0.52  # the case is what it was
    assert not record["unobserved_start"] and record["mapped_inside_at_s"] == 0.0
    assert not record["breach"] and record["collisions"] == 0
    assert record["deeper_than_start_m"] <= DEEPER_TOLERANCE / 3
