import numpy as np
import pytest

from hardware.sim.plant import PlantParams, QuadrotorPlant
from hardware.sim.world import Box, Cylinder, World
from mpc_teleop.state import AttitudeCommand


def test_signed_distances_by_hand():
    b = Box((0, 0, 0), (1, 1, 1))
    assert b.signed_distance(np.array([[2.0, 0.5, 0.5]]))[0] == pytest.approx(1.0)
    assert b.signed_distance(np.array([[2.0, 2.0, 0.5]]))[0] == pytest.approx(np.sqrt(2))
    assert b.signed_distance(np.array([[0.5, 0.5, 0.5]]))[0] == pytest.approx(-0.5)
    c = Cylinder(0, 0, 1.0, 0, 2)
    assert c.signed_distance(np.array([[3.0, 0, 1]]))[0] == pytest.approx(2.0)
    assert c.signed_distance(np.array([[0, 0, 3.0]]))[0] == pytest.approx(1.0)


def test_grid_field_matches_exact_geometry_within_a_voxel():
    world = World((Box((2, -1, 0), (3, 1, 2)), Cylinder(-2, 0, 0.5, 0, 2)), ((-4, -3, -1), (5, 3, 3)))
    field = world.distance_field(0.1)
    rng = np.random.default_rng(0)
    pts = rng.uniform([-4, -3, -1], [5, 3, 3], size=(2000, 3))
    exact = np.maximum(world.signed_distance(pts), 0)
    d, nearest = field.query(pts)
    assert np.percentile(np.abs(d - exact), 99) < 0.1
    hit = exact > 0.2
    # the nearest point reported lies on the surface of the real obstacle (within a voxel)
    assert np.abs(world.signed_distance(nearest[hit])).max() < 0.1


def hover_command(p):
    return AttitudeCommand(p.mass * p.gravity, 0.0, 0.0, 0.0)


def test_hover_is_an_equilibrium():
    p = PlantParams()
    plant = QuadrotorPlant(p, np.array([0, 0, 2.0]))
    for _ in range(200):
        plant.step(hover_command(p), 0.01)
    assert np.allclose(plant.position, [0, 0, 2.0], atol=1e-6)


def test_attitude_lags_the_command_and_drag_limits_speed():
    p = PlantParams()
    plant = QuadrotorPlant(p, np.zeros(3))
    cmd = AttitudeCommand(p.mass * p.gravity / np.cos(0.1), 0.0, 0.1, 0.0)
    plant.step(cmd, 0.01)
    assert 0 < plant.pitch < 0.1  # second-order lag: not there after one step
    for _ in range(3000):
        plant.step(cmd, 0.01)
    # terminal speed: g tan(0.1) / c
    assert plant.velocity[0] == pytest.approx(p.gravity * np.tan(0.1) / p.drag, rel=0.02)
    assert abs(plant.velocity[2]) < 1e-3


def test_gusts_and_noise_are_seeded():
    p = PlantParams(gust_std=0.5, position_noise=0.02)
    a = QuadrotorPlant(p, np.zeros(3), seed=3)
    b = QuadrotorPlant(p, np.zeros(3), seed=3)
    for _ in range(100):
        a.step(hover_command(p), 0.01)
        b.step(hover_command(p), 0.01)
    assert np.array_equal(a.position, b.position)
    assert not np.allclose(a.position, 0)
    assert np.array_equal(a.measured_state().position, b.measured_state().position)


def test_distance_field_cache_gives_the_same_field(tmp_path) -> None:
    from hardware.sim.scenarios import warehouse

    world = warehouse()
    region = ((2.0, 2.0, 0.0), (12.0, 9.0, 3.0))
    fresh = world.distance_field(0.1, region, cache=None)
    first = world.distance_field(0.1, region, cache=tmp_path)
    files = list(tmp_path.glob("edt-*.npy"))
    assert len(files) == 1  # computed once and kept
    again = world.distance_field(0.1, region, cache=tmp_path)
    assert np.array_equal(again.nearest, fresh.nearest) and np.array_equal(first.nearest, fresh.nearest)
    pts = np.random.default_rng(0).uniform((2, 2, 0), (12, 9, 3), (200, 3))
    assert np.array_equal(again.distance(pts), fresh.distance(pts))
    # another region is another entry; a damaged entry is recomputed, not trusted
    world.distance_field(0.1, ((2.0, 2.0, 0.0), (12.0, 9.0, 2.0)), cache=tmp_path)
    assert len(list(tmp_path.glob("edt-*.npy"))) == 2
    files[0].write_bytes(b"not an array")
    assert np.array_equal(world.distance_field(0.1, region, cache=tmp_path).nearest, fresh.nearest)


def test_rasterisation_matches_the_signed_distance_at_every_voxel_centre() -> None:
    world = World(
        (
            Box((1.0, 1.0, 0.0), (2.3, 1.7, 1.05)),
            Cylinder(3.0, 2.0, 0.45, 0.2, 1.6),
            Box((2.9, 1.9, 1.0), (4, 4, 2)),
        ),
        ((0.0, 0.0, 0.0), (5.0, 4.0, 2.0)),
    )
    occ, origin = world.rasterize(0.07)
    idx = np.stack(np.meshgrid(*(np.arange(n) for n in occ.shape), indexing="ij"), axis=-1).reshape(-1, 3)
    centres = origin + (idx + 0.5) * 0.07
    assert occ.sum() > 1000
    assert np.array_equal(occ.reshape(-1), world.signed_distance(centres) <= 0.0)
    # all obstacles at once give each obstacle's own distance, the smallest
    each = np.min([o.signed_distance(centres) for o in world.obstacles], axis=0)
    assert np.allclose(world.signed_distance(centres), each, atol=1e-12)
