"""The simulated stereo rig's per-pixel work in one compiled kernel (numba), on every core.

For each image row of each camera of a pair: Embree casts the row's rays sixteen (or eight) at a time
as coherent packets (``rtcIntersect16`` / ``rtcIntersect8``, :mod:`hardware.sim.embree`), each hit is moved onto the exact primitive in float64
(the plane of a box face or cap, the quadratic of a cylinder side), then the procedural texture, the
Lambert shading, the camera's Gaussian noise (counter-based draws: a hash of each pixel's index and
the camera's frame keys, :func:`hardware.sim.camera.normal_draws`) and the rounding to grey levels. The
arithmetic is that of the numpy path of :mod:`hardware.sim.camera` operation for operation (float32
where it is float32 there, no fused multiply-adds: ``fastmath=False``), so the two give the same
images from the same hits.

Rows run in parallel (``prange``) without the GIL. Compiled code is cached on disk
(``cache=True``; numba picks ``__pycache__`` beside this file, else its user-wide cache directory or
``NUMBA_CACHE_DIR``): compiling takes about 10 s, once; a fresh process loads the cached code
with its first pair (about 0.6 s with numba's import). Where no cache directory is writable the
kernel is compiled in memory at every start instead.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any

import numba as nb
import numpy as np

from mpc_teleop.compiled import registered

# Embree 4's RTCRayHit16/8 and RTCIntersectArguments (see hardware/sim/embree.py): word offsets, in
# units of a packet's lanes for the rays. They are defined here, not imported: numba's cache keys on
# this file only, and the constants are compiled in.
MAX_PACKET = 16  # rays per rtcIntersect16 call (rtcIntersect8: 8)
RAY_WORDS = 21
ORG, TNEAR, DIR, TIME, TFAR, MASK, ID, FLAGS = 0, 3, 4, 7, 8, 9, 10, 11
PRIM_ID, GEOM_ID, INST_ID = 17, 18, 19
ARGS_WORDS = 16  # 32-bit words of RTCIntersectArguments, with room to spare
ARGS_FLAGS, ARGS_FEATURES = 0, 1
RAY_QUERY_FLAG_COHERENT = 1 << 16
# the image noise's draws (hardware.sim.camera.normal_draws): uniform bits, table bins per octave (log2)
NOISE_BITS = 24
NOISE_SUB = 6

BLOCK = 8  # image rows per parallel job (work arrays allocated once per job)

# one parallel launch at a time: numba's workqueue threading layer (the fallback where OpenMP and TBB
# are missing) aborts the process on concurrent launches, and one launch already uses every core
LAUNCH_LOCK = threading.Lock()


def launch(kernel: Any, *args: Any, threads: int | None = None) -> None:
    """Run a parallel kernel of this module on ``threads`` of numba's threads (None: all of them),
    one launch at a time."""
    with LAUNCH_LOCK:
        previous = nb.get_num_threads()
        if threads is not None:
            most = nb.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]
            nb.set_num_threads(max(1, min(threads, most)))
        try:
            kernel(*args)
        finally:
            nb.set_num_threads(previous)


def _jit(**options: Any) -> Callable[[Any], Any]:
    """``numba.njit`` with the on-disk cache where a cache directory is writable, without it elsewhere."""

    def wrap(fn: Any) -> Any:
        try:
            return nb.njit(cache=True, fastmath=False, error_model="numpy", **options)(fn)
        except RuntimeError:  # "no locator available": nowhere to write the cache
            return nb.njit(cache=False, fastmath=False, error_model="numpy", **options)(fn)

    return wrap


@_jit(nogil=True)
def _cylinder(
    t: float, lam: Any, c: int, x: float, y: float, origin: Any, R: Any, cylinders: Any, light: Any
) -> tuple[float, Any]:
    """The camera ray r = (x, y, 1) that hit a side of cylinder ``c``'s inscribed prism at ``t``, moved
    onto the true side (the quadratic, in float64): its ray parameter, m, and float32 Lambert term."""
    dx = x * R[0, 0] + y * R[0, 1] + R[0, 2]
    dy = x * R[1, 0] + y * R[1, 1] + R[1, 2]
    ox = origin[0] - cylinders[c, 0]
    oy = origin[1] - cylinders[c, 1]
    r = cylinders[c, 2]
    qa = dx * dx + dy * dy
    qb = ox * dx + oy * dy
    qc = ox * ox + oy * oy - r * r
    disc = qb * qb - qa * qc
    ts = (-qb - math.sqrt(max(disc, 0.0))) / qa
    # the prism lies inside the cylinder: its hits always meet the true side first
    if disc >= 0 and qa > 1e-12 and ts > 0 and qc > 0:
        t = ts
    px = ox + t * dx
    py = oy + t * dy
    rr = max(math.hypot(px, py), 1e-9)
    return t, np.float32(abs((px * light[0] + py * light[1]) / rr))


@_jit(nogil=True, inline="always")
def _octave(t: Any, k: Any, x: Any, y: Any, z: Any, sx: Any, sy: Any) -> Any:
    """One octave's trilinear value at flat lattice index ``k`` (the cell's low corner) for float32
    smoothstep weights (x, y, z): along z at the cell's four (x, y) corners, then y, then x."""
    one = np.uint32(1)
    lo = t[k]
    c0 = lo + z * (t[k + one] - lo)
    lo = t[k + sy]
    c1 = lo + z * (t[k + sy + one] - lo)
    lo = t[k + sx]
    c2 = lo + z * (t[k + sx + one] - lo)
    lo = t[k + sx + sy]
    c3 = lo + z * (t[k + sx + sy + one] - lo)
    v0 = c0 + y * (c1 - c0)
    v1 = c2 + y * (c3 - c2)
    return v0 + x * (v1 - v0)


@_jit(nogil=True)
def _texture_row(
    px: Any, py: Any, pz: Any, fp: Any, tables: Any, inv_scales: Any, half_scales: Any, mask: int, tex: Any,
    scratch: Any,
) -> None:
    """The world texture at a row's float32 points (px, py, pz), m, for float32 pixel footprints
    ``fp``, m, into ``tex``: the octaves' trilinear smoothstep value noise, each faded out below two
    pixels per cell. First, per octave, a loop without branches that the compiler vectorises: the
    cell's flat lattice index, the smoothstep weights and the octave's fade weight; then, per point,
    the corner lookups and the interpolation (scalar: the CPU's gathers are no faster), skipping the
    octaves faded out (weight 0, which add exactly 0, as the numpy path's skipping them does).
    ``scratch``: five (octaves, >= n) work arrays, float32 but the last uint32."""
    n = len(px)
    one = np.float32(1.0)
    zero = np.float32(0.0)
    n_oct = tables.shape[0]
    s1 = tables.shape[1]
    fx, fy, fz, ww, cell = scratch
    for o in range(n_oct):
        s = inv_scales[o]
        h = half_scales[o]
        first = o * s1 * s1 * s1  # the octave's lattice in the flat array
        for j in range(n):
            qx = px[j] * s
            qy = py[j] * s
            qz = pz[j] * s
            bx = np.float32(np.floor(qx))
            by = np.float32(np.floor(qy))
            bz = np.float32(np.floor(qz))
            ix = np.int32(bx) & mask
            iy = np.int32(by) & mask
            iz = np.int32(bz) & mask
            cell[o, j] = np.uint32((ix * s1 + iy) * s1 + iz + first)
            f = qx - bx
            fx[o, j] = (f * np.float32(-2.0) + np.float32(3.0)) * (f * f)  # smoothstep: C1 texture
            f = qy - by
            fy[o, j] = (f * np.float32(-2.0) + np.float32(3.0)) * (f * f)
            f = qz - bz
            fz[o, j] = (f * np.float32(-2.0) + np.float32(3.0)) * (f * f)
            ww[o, j] = min(max(h / fp[j] - one, zero), one)
    flat = tables.ravel()
    sy = np.uint32(s1)  # flat offsets of the next lattice point along y, x and z
    sx = np.uint32(s1 * s1)
    if n_oct == 3:  # the rig's texture: the octaves written out (about 10 % faster than the loop)
        k0, k1, k2 = cell[0], cell[1], cell[2]
        w0, w1, w2 = ww[0], ww[1], ww[2]
        for j in range(n):
            total = zero
            weight_sum = zero
            w = w0[j]
            if w > zero:
                total += _octave(flat, k0[j], fx[0, j], fy[0, j], fz[0, j], sx, sy) * w
                weight_sum += w
            w = w1[j]
            if w > zero:
                total += _octave(flat, k1[j], fx[1, j], fy[1, j], fz[1, j], sx, sy) * w
                weight_sum += w
            w = w2[j]
            if w > zero:
                total += _octave(flat, k2[j], fx[2, j], fy[2, j], fz[2, j], sx, sy) * w
                weight_sum += w
            tex[j] = total / max(weight_sum, np.float32(1e-9)) if weight_sum > zero else np.float32(0.5)
        return
    for j in range(n):
        total = zero
        weight_sum = zero
        for o in range(n_oct):
            w = ww[o, j]
            if w > zero:
                total += _octave(flat, cell[o, j], fx[o, j], fy[o, j], fz[o, j], sx, sy) * w
                weight_sum += w
        tex[j] = total / max(weight_sum, np.float32(1e-9)) if weight_sum > zero else np.float32(0.5)


@_jit(nogil=True)
def _mix32(x: Any) -> Any:
    """The 32-bit integer hash of :func:`hardware.sim.camera._mix32`, in int64 (values < 2**32)."""
    x ^= x >> 16
    x = (x * 0x7FEB352D) & 0xFFFFFFFF
    x ^= x >> 15
    x = (x * 0x846CA68B) & 0xFFFFFFFF
    return x ^ (x >> 16)


@_jit(nogil=True)
def _noise_row(key0: int, key1: int, start: int, table: Any, z: Any, signs: Any, kf: Any) -> None:
    """The standard normal draws of pixels ``start .. start + len(z) - 1`` of one camera's frame
    (keys ``key0``, ``key1``) into float32 ``z``: :func:`hardware.sim.camera.normal_draws`, operation
    for operation. ``signs`` (int64) and ``kf`` (float32): work arrays of len(z)."""
    n = len(z)
    sub = NOISE_SUB
    bits = kf.view(np.int32)
    for j in range(n):
        h = _mix32(((start + j) & 0xFFFFFFFF) ^ key0)
        h = _mix32((h + key1) & 0xFFFFFFFF)
        signs[j] = h >> 31
        kf[j] = np.float32((h & ((1 << NOISE_BITS) - 1)) + 1)
    for j in range(n):
        b = np.int64(bits[j])
        idx = (b >> (23 - sub)) - (127 << sub)
        frac = np.float32(b & ((1 << (23 - sub)) - 1)) * np.float32(2.0 ** -(23 - sub))
        v = table[0, idx] + frac * table[1, idx]
        z[j] = -v if signs[j] != 0 else v


@_jit(nogil=True)
def _scratch(W: int, octaves: int) -> Any:
    """One thread's work arrays for :func:`_row` on rows of ``W`` pixels (allocated once per block of
    rows: an allocation per row and array cost a millisecond or two per pair)."""
    ts = np.empty(W)
    owners = np.empty(W, np.int64)
    flt = np.empty((8, W), np.float32)  # lams, lit, px, py, pz, fp, tex, kf
    z = np.zeros(W, np.float32)
    signs = np.empty(W, np.int64)
    tex = (
        np.empty((octaves, W), np.float32),
        np.empty((octaves, W), np.float32),
        np.empty((octaves, W), np.float32),
        np.empty((octaves, W), np.float32),
        np.empty((octaves, W), np.uint32),
    )
    return ts, owners, flt, z, signs, tex


@_jit(nogil=True)
def _row(cam: int, row: int, prim: Any, W: int, geometry: Any, model: Any, out: Any, scratch: Any) -> None:
    """Refine, texture, shade, add noise and round one row of camera ``cam`` given its triangle ids
    (the tuples are those of :func:`render_embree`)."""
    rx, ry, rx32, ry32, origins, origins32, Rs, Rs32, n_cams, nums, tri_owner, tri_lambert = geometry[:12]
    tri_cylinder, cylinders, light = geometry[12:]
    albedo, tables, inv_scales, half_scales, mask, inv_focal, shade, keys, table, noise_std = model
    images, depth, owner_out, lambert_out = out
    origin = origins[cam]
    R = Rs[cam]
    o32 = origins32[cam]
    R32 = Rs32[cam]
    n_cam = n_cams[cam]
    num = nums[cam]
    ts, owners, flt, z, signs, tex_scratch = scratch
    lams = flt[0]
    lit = flt[1]  # albedo times the ambient-plus-Lambert term; 0 where nothing is hit
    for col in range(W):
        i = row * W + col
        # the exact hit on the primitive behind triangle p, in float64 (written out here: an inlined
        # helper with several returns compiled to code several times slower)
        p = prim[col]
        t = np.inf
        owner = -1
        lam = np.float32(0.0)
        if p >= 0:
            # the triangle's plane n . (o + t R r) = offset
            t = num[p] / (n_cam[p, 0] * rx[i] + n_cam[p, 1] * ry[i] + n_cam[p, 2])
            owner = tri_owner[p]
            lam = tri_lambert[p]
            if tri_cylinder[p] >= 0:
                t, lam = _cylinder(t, lam, tri_cylinder[p], rx[i], ry[i], origin, R, cylinders, light)
            if not t > 0:  # degenerate: a ray in a face's plane
                t = np.inf
                owner = -1
                lam = np.float32(0.0)
        ts[col] = t
        owners[col] = owner
        lams[col] = lam
        if shade:
            lit[col] = albedo[owner] * (np.float32(0.35) + np.float32(0.65) * lam) if owner >= 0 else np.float32(0.0)
        if cam == 0:
            depth[i] = t
            owner_out[i] = owner
            lambert_out[i] = lam
    if not shade:
        return
    # the hit points in float32 (the texture lattice needs ~1e-4 of a 4 cm cell); no hit: the
    # camera centre, a finite point whose texture is not used
    px, py, pz, fp = flt[2], flt[3], flt[4], flt[5]
    base = row * W
    for col in range(W):
        hit = owners[col] >= 0
        d32 = np.float32(ts[col]) if hit else np.float32(0.0)
        x = rx32[base + col]
        y = ry32[base + col]
        px[col] = o32[0] + d32 * (R32[0, 0] * x + R32[0, 1] * y + R32[0, 2])
        py[col] = o32[1] + d32 * (R32[1, 0] * x + R32[1, 1] * y + R32[1, 2])
        pz[col] = o32[2] + d32 * (R32[2, 0] * x + R32[2, 1] * y + R32[2, 2])
        fp[col] = np.float32(max(ts[col] * inv_focal, 1e-9)) if hit else np.float32(1.0)
    tex = flt[6]
    _texture_row(px, py, pz, fp, tables, inv_scales, half_scales, mask, tex, tex_scratch)
    if keys.shape[1] > 0:  # (else z stays 0)
        _noise_row(keys[cam, 0], keys[cam, 1], base, table, z, signs, flt[7])
    for col in range(W):  # without branches: where nothing is hit, lit is 0 and the texture finite
        grey = lit[col] * (np.float32(0.15) + np.float32(0.8) * tex[col])
        grey *= np.float32(255.0)
        grey += noise_std * z[col]
        grey = min(max(grey, np.float32(0.0)), np.float32(255.0))
        images[cam, row, col] = np.uint8(np.rint(grey))


@_jit(parallel=True, nogil=True)
def render_embree(
    intersect: Any, lanes: int, scene: int, H: int, W: int, geometry: Any, model: Any, out: Any
) -> None:
    """The images (and camera 0's hits) of C cameras, blocks of rows in parallel; Embree casts the rays.

    Args (N = H W pixels, T triangles):
        intersect: ``rtcIntersect16`` or ``rtcIntersect8`` (ctypes); lanes: its packet width, 16 or 8;
            scene: its RTCScene.
        H, W: image height and width, px.
        geometry: ``(rx, ry, rx32, ry32, origins, origins32, Rs, Rs32, n_cams, nums, tri_owner,
            tri_lambert, tri_cylinder, cylinders, light)``: (N,) camera rays (x, y, 1) in float64 and
            float32; (C, 3) camera centres, m, and (C, 3, 3) camera to world rotations, in float64 and
            float32; (C, T, 3) triangle plane normals in each camera's frame and (C, T) plane offsets
            minus ``normal . origin``, m; (T,) obstacle index, float32 ``|n . light|`` and cylinder
            row of each triangle (-1: planar); (K, 3) cylinder axes x, y and radii, m; (3,) unit
            light direction.
        model: ``(albedo, tables, inv_scales, half_scales, mask, inv_focal, shade, keys, table,
            noise_std)``: (O,) float32 albedo per obstacle; (octaves, S+1, S+1, S+1) float32 periodic
            lattices; float32 ``1 / s`` and ``s / 2`` per octave; S - 1; 1 / f, 1/px; False to
            compute the hits only; (C, 2) int64 noise keys of each camera's frame (or (C, 0): no
            noise, :func:`hardware.sim.camera.noise_keys`); the float32 quantile table of the noise
            (:func:`hardware.sim.camera.normal_table`); the float32 noise standard deviation, grey
            levels.
        out: ``(images, depth, owner, lambert)``: (C, H, W) uint8 images; camera 0's (N,) depth, m
            (inf: no hit), obstacle index (-1) and float32 Lambert term.
    """
    origins32, Rs32 = geometry[5], geometry[7]
    rx32, ry32 = geometry[2], geometry[3]
    octaves = model[1].shape[0]
    blocks = (H + BLOCK - 1) // BLOCK
    for job in nb.prange(len(origins32) * blocks):
        cam = job // blocks
        first = (job - cam * blocks) * BLOCK
        o32 = origins32[cam]
        R32 = Rs32[cam]
        scratch = _scratch(W, octaves)
        # 64-byte aligned RTCRayHit16/8 and valid mask inside plain arrays
        raw = np.empty(RAY_WORDS * MAX_PACKET + 16, np.float32)
        off = ((64 - raw.ctypes.data % 64) % 64) // 4
        ray = raw[off : off + RAY_WORDS * lanes]
        ray_i = ray.view(np.int32)
        raw_valid = np.empty(MAX_PACKET + 16, np.int32)
        voff = ((64 - raw_valid.ctypes.data % 64) % 64) // 4
        valid = raw_valid[voff : voff + lanes]
        # RTCIntersectArguments: coherent rays, every feature, no context or callbacks
        args = np.zeros(ARGS_WORDS // 2, np.int64)
        args_i = args.view(np.int32)
        args_i[ARGS_FLAGS] = RAY_QUERY_FLAG_COHERENT
        args_i[ARGS_FEATURES] = -1  # RTC_FEATURE_FLAG_ALL
        for j in range(lanes):  # the words every ray of the camera shares
            for k in range(3):
                ray[(ORG + k) * lanes + j] = o32[k]
            ray[TNEAR * lanes + j] = 0.0
            ray[TIME * lanes + j] = 0.0
            ray_i[MASK * lanes + j] = -1
            ray_i[ID * lanes + j] = 0
            ray_i[FLAGS * lanes + j] = 0
        prim = np.empty(W, np.int64)
        for row in range(first, min(first + BLOCK, H)):
            for c0 in range(0, W, lanes):
                for j in range(lanes):
                    col = c0 + j
                    if col >= W:
                        valid[j] = 0
                        continue
                    valid[j] = -1
                    i = row * W + col
                    for k in range(3):  # the direction as CameraRays.world computes it
                        d = rx32[i] * R32[k, 0]
                        d += ry32[i] * R32[k, 1]
                        d += R32[k, 2]
                        ray[(DIR + k) * lanes + j] = d
                    ray[TFAR * lanes + j] = np.inf
                    ray_i[PRIM_ID * lanes + j] = -1
                    ray_i[GEOM_ID * lanes + j] = -1
                    ray_i[INST_ID * lanes + j] = -1
                intersect(valid.ctypes.data, scene, ray.ctypes.data, args.ctypes.data)
                for j in range(min(lanes, W - c0)):
                    hit = ray_i[GEOM_ID * lanes + j] != -1
                    prim[c0 + j] = ray_i[PRIM_ID * lanes + j] if hit else -1
            _row(cam, row, prim, W, geometry, model, out, scratch)


@_jit(parallel=True, nogil=True)
def render_given(prims: Any, H: int, W: int, geometry: Any, model: Any, out: Any) -> None:
    """As :func:`render_embree`, from triangle ids already cast: ``prims`` (C, N), -1 where none."""
    octaves = model[1].shape[0]
    blocks = (H + BLOCK - 1) // BLOCK
    for job in nb.prange(len(prims) * blocks):
        cam = job // blocks
        first = (job - cam * blocks) * BLOCK
        scratch = _scratch(W, octaves)
        for row in range(first, min(first + BLOCK, H)):
            _row(cam, row, prims[cam, row * W : (row + 1) * W], W, geometry, model, out, scratch)


@registered("stereo rendering")
def warm_up() -> Any:
    """One small stereo pair of a box ahead: the renderer's kernels compile (or load from numba's
    cache) on their first pair, typed by its arguments."""
    from .camera import StereoCamera, StereoRig
    from .world import Box, World

    world = World((Box((3.0, -2.0, 0.0), (3.5, 2.0, 4.0), "box"),), ((-1.0, -3.0, -1.0), (5.0, 3.0, 5.0)), "warm-up")
    return StereoCamera(world, StereoRig(width=32, height=24)).render(np.array([0.0, 0.0, 2.0]), 0.0)
