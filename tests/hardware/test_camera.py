"""The synthetic stereo rig: geometry of the rendered depth, stereo consistency, texture, calibration."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from hardware.sim.camera import CameraError, StereoCamera, StereoRig, write_calibration
from hardware.sim.world import Box, Cylinder, World

BOUNDS = ((-1.0, -10.0, -1.0), (20.0, 10.0, 10.0))


def wall_world(x: float = 5.0) -> World:
    return World(
        (Box((x, -10.0, 0.0), (x + 0.5, 10.0, 8.0), "wall"), Box((-1, -10, -1), (20, 10, 0.0), "floor")),
        BOUNDS,
    )


def test_rig_defaults_match_the_paper() -> None:
    rig = StereoRig()
    assert (rig.width, rig.height, rig.baseline) == (640, 480, 0.22)
    # 100 degrees across 640 px: f = 320 / tan(50 deg) = 268.5 px
    assert rig.focal == pytest.approx(320 / math.tan(math.radians(50)), rel=1e-9)
    assert rig.K[0, 2] == pytest.approx(319.5) and rig.K[1, 2] == pytest.approx(239.5)


@pytest.mark.parametrize("kw", [{"width": 8}, {"fov_deg": 170.0}, {"baseline": 0.0}, {"noise_std": -1.0}])
def test_bad_rig_is_rejected(kw: dict) -> None:
    with pytest.raises(CameraError):
        StereoRig(**kw)


def test_depth_of_a_wall_ahead_is_its_distance_along_the_axis() -> None:
    cam = StereoCamera(wall_world(5.0), StereoRig(width=80, height=60), seed=1)
    f = cam.render(np.array([0.0, 0.0, 2.0]), yaw=0.0)
    # looking along +x at a wall 5 m ahead, the depth along the optical axis is 5 m at every
    # pixel that sees the wall (the floor takes the bottom rows)
    top = f.depth[:20]
    assert np.allclose(top, 5.0, atol=1e-4)
    assert f.left.dtype == np.uint8 and f.left.shape == (60, 80)
    # left camera 0.11 m to the left (world +y) of the body, camera z along world +x
    T = f.T_world_cam
    assert np.allclose(T[:3, 3], [0.0, 0.11, 2.0])
    assert np.allclose(T[:3, 2], [1.0, 0.0, 0.0]) and np.allclose(T[:3, 0], [0.0, -1.0, 0.0])


def test_depth_back_projects_onto_the_surfaces() -> None:
    world = World(
        (
            Cylinder(6.0, 1.0, 0.5, 0.0, 5.0, "pillar"),
            Box((9.0, -10, 0), (9.5, 10, 8), "wall"),
            Box((-1, -10, -1), (20, 10, 0), "floor"),
        ),
        BOUNDS,
    )
    cam = StereoCamera(world, StereoRig(width=64, height=48), seed=0)
    f = cam.render(np.array([1.0, 0.5, 1.5]), yaw=0.2, pitch=0.1, roll=-0.05)
    v, u = np.mgrid[0:48, 0:64]
    K = f.K
    d = f.depth
    ok = np.isfinite(d)
    pc = np.stack([(u - K[0, 2]) / K[0, 0] * d, (v - K[1, 2]) / K[1, 1] * d, d], axis=-1)[ok]
    pw = pc @ f.T_world_cam[:3, :3].T + f.T_world_cam[:3, 3]
    assert np.abs(world.signed_distance(pw)).max() < 1e-6
    hits_pillar = np.abs(world.obstacles[0].signed_distance(pw)) < 1e-6
    assert hits_pillar.sum() > 20


def test_right_image_is_the_left_shifted_by_the_disparity() -> None:
    cam = StereoCamera(wall_world(3.0), StereoRig(width=160, height=120, noise_std=0.0), seed=2)
    f = cam.render(np.array([0.0, 0.0, 3.0]), yaw=0.0)
    disp = cam.rig.focal * cam.rig.baseline / 3.0  # f b / Z, px
    shift = int(round(disp))
    assert abs(disp - shift) < 0.3  # (67.1 / 4 -> 4.92 px, close to an integer shift)
    rows = slice(10, 50)
    a = f.left[rows, shift + 5 : 150].astype(float)
    b = f.right[rows, 5 : 150 - shift].astype(float)
    assert np.corrcoef(a.ravel(), b.ravel())[0, 1] > 0.9
    # the texture is fixed to the world: a step sideways moves it across the image, it does not change it
    g = cam.render(np.array([0.0, 0.3, 3.0]), yaw=0.0)
    assert not np.array_equal(f.left, g.left)
    assert f.left.std() > 10  # something to match


def test_noise_is_seeded() -> None:
    w = wall_world()
    a = StereoCamera(w, StereoRig(width=32, height=24), seed=3).render(np.array([0.0, 0.0, 2.0]), 0.0)
    b = StereoCamera(w, StereoRig(width=32, height=24), seed=3).render(np.array([0.0, 0.0, 2.0]), 0.0)
    assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)


def test_noise_draws_are_standard_normal_and_independent() -> None:
    """The counter-based draws: zero mean, unit variance, Gaussian tails and kurtosis, and no
    correlation between frames, cameras or neighbouring pixels."""
    from hardware.sim.camera import noise_keys, normal_draws, normal_table

    table = normal_table()
    words = np.array([s.generate_state(2) for s in np.random.SeedSequence(3).spawn(2)], dtype=np.uint32)
    n = 200_000
    draws = {(f, c): normal_draws(noise_keys(words, f)[c], n, table) for f in (0, 1) for c in (0, 1)}
    z = np.concatenate(list(draws.values())).astype(float)
    assert abs(z.mean()) < 0.005 and abs(z.std() - 1.0) < 0.005
    assert abs((z**4).mean() - 3.0) < 0.05  # kurtosis
    for k, p_tail in ((1.0, 0.31731), (2.0, 0.04550), (3.0, 0.0026998)):
        assert abs((np.abs(z) > k).mean() / p_tail - 1.0) < 0.05
    assert np.abs(z).max() > 4.0
    a = draws[(0, 0)]
    for b in (draws[(1, 0)], draws[(0, 1)], a[1:]):
        assert abs(np.corrcoef(a[: len(b)], b)[0, 1]) < 0.01
    # the same keys give the same draws; a pixel's draw does not depend on how many are drawn
    assert np.array_equal(normal_draws(noise_keys(words, 1)[0], 1000, table), draws[(1, 0)][:1000])


def test_calibration_file_is_opencv_filestorage(tmp_path) -> None:
    rig = StereoRig(width=320, height=240)
    path = write_calibration(tmp_path / "stereo.yaml", rig)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert np.allclose(fs.getNode("K1").mat(), rig.K)
    assert np.allclose(fs.getNode("T").mat().ravel(), [-0.22, 0.0, 0.0])
    assert int(fs.getNode("image_width").real()) == 320
    fs.release()


def test_mount_pitch_tilts_the_optical_axis_down() -> None:
    cam = StereoCamera(wall_world(), StereoRig(width=32, height=24, pitch=0.3))
    T_left, T_right = cam.poses(np.array([0.0, 0.0, 2.0]), yaw=0.0)
    # positive pitch is nose down, as the body's: the optical axis is (cos 0.3, 0, -sin 0.3)
    assert np.allclose(T_left[:3, 2], [math.cos(0.3), 0.0, -math.sin(0.3)])
    assert np.allclose(T_right[:3, 3] - T_left[:3, 3], [0.0, -0.22, 0.0])  # right camera to the right


def test_mount_yaw_turns_the_pair_and_its_baseline() -> None:
    # a pair looking backwards, pitched down: its axis is (-cos 0.3, 0, -sin 0.3) on a level body
    # facing +x, and its right camera is on the body's left (+y)
    cam = StereoCamera(wall_world(), StereoRig(width=32, height=24, pitch=0.3, yaw=math.pi))
    T_left, T_right = cam.poses(np.array([0.0, 0.0, 2.0]), yaw=0.0)
    assert np.allclose(T_left[:3, 2], [-math.cos(0.3), 0.0, -math.sin(0.3)])
    assert np.allclose(T_right[:3, 3] - T_left[:3, 3], [0.0, 0.22, 0.0])
    # yawed a quarter turn left on a body yawed a quarter turn right: looking along world +x
    side = StereoCamera(wall_world(), StereoRig(width=32, height=24, yaw=math.pi / 2))
    T, _ = side.poses(np.zeros(3), yaw=-math.pi / 2)
    assert np.allclose(T[:3, 2], [1.0, 0.0, 0.0])
    with pytest.raises(CameraError):
        StereoRig(yaw=4.0)


# -- the engine against the reference caster ----------------------------------------------------------

WALL_POSES = [  # body poses along the wall mission: the wall, the crates, the pillar 5 m away, the aisles
    (np.array([8.0, 6.3, 1.8]), -np.pi / 2 + 0.3, 0.05, -0.03),
    (np.array([14.0, 6.3, 1.8]), 0.0, 0.02, 0.0),
    (np.array([19.0, 26.6, 1.8]), np.pi / 2, 0.0, 0.04),
    (np.array([11.25, 30.0, 2.5]), -np.pi / 2, 0.1, 0.0),
]


def test_cylinders_are_tessellated_within_the_tolerance() -> None:
    from hardware.sim.camera import WorldMesh, cylinder_segments

    n = cylinder_segments(0.4, 1e-3)
    # inscribed n-gon: radial error r (1 - cos(pi / n)) within 1 mm, one side fewer would not be
    assert 0.4 * (1 - math.cos(math.pi / n)) <= 1e-3 < 0.4 * (1 - math.cos(math.pi / (n - 1)))
    world = World((Cylinder(0.0, 0.0, 0.4, 0.0, 2.0), Box((1, 1, 1), (2, 2, 2))), BOUNDS)
    mesh = WorldMesh.of(world)
    assert len(mesh.vertices) == 4 * n + 12
    # every vertex lies on its primitive's surface (float32 corners)
    assert np.abs(world.signed_distance(mesh.vertices.reshape(-1, 3).astype(float))).max() < 1e-6


def test_engine_depth_matches_the_reference_caster() -> None:
    from hardware.sim.scenarios import warehouse

    rig = StereoRig(width=160, height=120)
    engine = StereoCamera(warehouse(), rig, seed=0, backend="embree")
    reference = StereoCamera(warehouse(), rig, seed=0, backend="numpy")
    pillar = [k for k, o in enumerate(warehouse().obstacles) if o.name == "pillar"][0]
    for pos, yaw, pitch, roll in WALL_POSES:
        T, _ = engine.poses(pos, yaw, pitch, roll)
        a = engine.caster.cast(T, engine.rays, engine._light)
        b = reference.caster.cast(T, reference.rays, reference._light)
        same = a.owner == b.owner
        # the two disagree on what is hit only along the cylinder's silhouette (a sub-mm sliver)
        assert same.mean() > 0.998
        assert np.all(
            np.isin(np.flatnonzero(~same), np.flatnonzero((a.owner == pillar) | (b.owner == pillar)))
        )
        err = np.abs(a.t[same] - b.t[same])
        assert err.max() < 1e-6  # exact on the primitives, not on the mesh
        assert np.allclose(a.lambert[same], b.lambert[same], atol=1e-5)
    # the pillar (r = 0.4 m) seen from 5 m: every hit back-projects onto the true cylinder
    T, _ = engine.poses(WALL_POSES[2][0], WALL_POSES[2][1])
    hit = engine.caster.cast(T, engine.rays, engine._light)
    on = hit.owner == pillar
    p = T[:3, 3] + (engine.rays.xyz()[on] @ T[:3, :3].T) * hit.t[on, None]
    assert on.sum() > 100 and np.all((hit.t[on] > 4.9) & (hit.t[on] < 5.3))
    assert np.abs(np.hypot(p[:, 0] - 19.0, p[:, 1] - 32.0) - 0.4).max() < 1e-6


def test_engine_images_keep_the_stereo_statistics_of_the_reference() -> None:
    """The stereo chain's coverage and bad-pixel rates on the engine's images are those it gets on
    the reference renderer's, within 1 percentage point."""
    from hardware.sim.scenarios import warehouse
    from perception.stereo import StereoProcessor, bad_pixel_rates

    rig = StereoRig(width=320, height=240)
    rates: dict[str, list[dict[str, float]]] = {}
    for backend in ("embree", "numpy"):
        cam = StereoCamera(warehouse(), rig, seed=7, backend=backend)
        sp = StereoProcessor(cam.calibration())
        out = []
        for k, (pos, yaw, pitch, roll) in enumerate(WALL_POSES):
            f = cam.render(pos, yaw, pitch, roll, time=float(k))
            disp = sp.process(f.left, f.right, f.T_world_cam, f.time).disparity
            out.append(bad_pixel_rates(disp, f.depth, sp.focal, sp.baseline))
        rates[backend] = out
    for e, n in zip(rates["embree"], rates["numpy"], strict=True):
        assert e["density"] > 0.3  # something was matched
        for key in ("density", "bad_1px", "bad_3px", "bad_3px_valid"):
            assert abs(e[key] - n[key]) < 0.01, (key, e[key], n[key])


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal grey levels but for a rounding tie flipped here and there (one level, < 0.1 % of pixels)."""
    diff = np.abs(a.astype(int) - b.astype(int))
    return bool(diff.max() <= 1 and (diff > 0).mean() < 1e-3)


def _assert_same_pairs(main: StereoCamera, other: StereoCamera) -> None:
    """The two cameras render the same pairs along the wall poses (a rounding tie aside; the depth
    within 1e-6 m where both see something)."""
    for pos, yaw, pitch, roll in WALL_POSES:
        a = main.render(pos, yaw, pitch, roll)
        b = other.render(pos, yaw, pitch, roll)
        assert _close(a.left, b.left) and _close(a.right, b.right)
        same = np.isfinite(a.depth) == np.isfinite(b.depth)
        assert same.mean() > 0.999 and np.allclose(a.depth[same], b.depth[same], atol=1e-6)


def test_compiled_pair_is_the_image_model_applied_to_the_engine_hits() -> None:
    """The kernel's images are what the numpy image model (texture, shading, the same noise draws)
    makes of the engine's hits; the width is not a multiple of the 16- or 8-ray packets."""
    from hardware.sim.scenarios import warehouse

    rig = StereoRig(width=164, height=90)
    _assert_kernel_is_the_model(StereoCamera(warehouse(), rig, seed=5), StereoCamera(warehouse(), rig, seed=5))


@pytest.mark.parametrize("octaves", [4, 5])
def test_compiled_texture_of_other_octave_counts_is_the_image_model(octaves: int) -> None:
    """The kernel's general texture loop (the rig's three octaves are written out) against the
    numpy image model."""
    from hardware.sim.camera import Shading, _Texture
    from hardware.sim.scenarios import warehouse

    rig = StereoRig(width=48, height=32)
    cams = [StereoCamera(warehouse(), rig, seed=5) for _ in range(2)]
    for cam in cams:
        cam.texture = _Texture(rig.texture_scale, 5, octaves=octaves)
        cam._shading = Shading.of(cam.texture, cam._albedo32, rig)
    _assert_kernel_is_the_model(*cams, contrast=3.0)


def _assert_kernel_is_the_model(cam: StereoCamera, model: StereoCamera, contrast: float = 10.0) -> None:
    """``cam``'s pairs along the wall poses are ``model``'s numpy image model of the same hits, and
    have some contrast (grey-level standard deviation)."""
    for frame, (pos, yaw, pitch, roll) in enumerate(WALL_POSES):
        f = cam.render(pos, yaw, pitch, roll)
        T_left, T_right = model.poses(pos, yaw, pitch, roll)
        left, depth = model._image(T_left, 0, frame)
        right, _ = model._image(T_right, 1, frame)
        assert _close(f.left, left) and _close(f.right, right)
        assert np.array_equal(f.depth, depth)
        assert f.left.std() > contrast and f.right.std() > contrast


@pytest.mark.parametrize(
    ("direct", "compiled", "parallel"),
    [(False, True, False), (False, False, True)],
    ids=["embreex-casts-one-thread", "without-numba"],
)
def test_fallback_paths_render_the_same_pair(direct: bool, compiled: bool, parallel: bool) -> None:
    """Embree's C API from the kernel, embreex's own caster on one thread, and embreex with the
    numpy image model (where numba is missing) give the same pair."""
    from hardware.sim.camera import EmbreeCaster
    from hardware.sim.scenarios import warehouse

    rig = StereoRig(width=96, height=72)
    main = StereoCamera(warehouse(), rig, seed=4)
    assert isinstance(main.caster, EmbreeCaster) and main.caster.direct and main.caster.compiled
    other = StereoCamera(warehouse(), rig, seed=4, parallel=parallel)
    other.caster = EmbreeCaster(warehouse(), rig, direct=direct, compiled=compiled)
    assert not other.caster.direct and other.caster.compiled == compiled
    _assert_same_pairs(main, other)


def test_eight_ray_packets_render_the_same_pair() -> None:
    """The coherent packets of 8 rays (where Embree has no native 16-wide ones) give the pair that
    the packets of 16 give."""
    from hardware.sim.scenarios import warehouse

    rig = StereoRig(width=100, height=40)
    main = StereoCamera(warehouse(), rig, seed=4)
    other = StereoCamera(warehouse(), rig, seed=4)
    scene = other.caster._scene
    assert scene is not None
    scene.packet, scene.intersect = 8, scene.lib.intersect8
    _assert_same_pairs(main, other)


def test_unknown_backend_is_rejected() -> None:
    with pytest.raises(CameraError, match="available: embree, numpy"):
        StereoCamera(wall_world(), StereoRig(width=32, height=24), backend="optix")
