"""A synthetic stereo rig: ray-cast images of the world's primitives, like the paper's on-board pair.

The rig (section IV-A) is two synchronised cameras with a 22 cm baseline and about 100 degrees of
field of view, looking along the body +x axis (optionally pitched). Each pixel's ray is cast against
the world's :class:`~hardware.sim.world.Box` and :class:`~hardware.sim.world.Cylinder` primitives
by Intel Embree over a triangle mesh of the world, the hit refined exactly on the primitive it
belongs to; a numpy caster over the primitives themselves is kept as the reference
(``backend="numpy"``, with the image model in numpy). The grey level is a procedural texture
evaluated at the 3-D hit point (so it is fixed to the world's surfaces and stable from frame to
frame, as feature tracking needs), shaded by a directional light, plus Gaussian image noise. With
Embree, the rays, the refinement, texture, shading and noise of both images run in one compiled
kernel on every core (:mod:`hardware.sim.render_kernel`), operation for operation the numpy image
model of :meth:`StereoCamera._image`. The images come out rectified (ideal pinholes with parallel axes, no
distortion); the calibration is written in OpenCV's FileStorage format so the stereo chain loads it
as it would a real rig's.

Frames: world ENU; body FLU (x forward, y left, z up); camera as OpenCV (x right, y down, z
forward). The rig's centre is the body origin; the left camera sits ``baseline / 2`` to the left
(body +y), the right camera ``baseline / 2`` to the right.
"""

from __future__ import annotations

import math
import warnings
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from mpc_teleop.state import rotation
from perception.stereo import StereoCalibration

from .world import Box, Cylinder, World

FloatArray = NDArray[np.float64]

# camera axes (OpenCV: x right, y down, z forward) expressed in the body FLU frame
_BODY_FROM_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


class CameraError(ValueError):
    """A stereo rig was configured with bad values."""


@dataclass(frozen=True)
class StereoRig:
    """The stereo pair's geometry and image model.

    Attributes:
        width: image width, px.
        height: image height, px.
        fov_deg: horizontal field of view, deg (the paper's rig: about 100).
        baseline: distance between the optical centres, m (the paper's rig: 0.22).
        pitch: mount pitch about body y, rad, positive nose down (as the body's pitch).
        yaw: mount yaw about body z, rad, positive to the left (0: looking forward along body +x,
            pi: backwards); the pair's baseline turns with it. Applied after the pitch (body from
            mount = Rz(yaw) Ry(pitch)).
        noise_std: standard deviation of the additive Gaussian image noise, grey levels.
        texture_scale: cell size of the finest texture octave, m (the coarser two are 2.9x and 8.4x).
    """

    width: int = 640
    height: int = 480
    fov_deg: float = 100.0
    baseline: float = 0.22
    pitch: float = 0.0
    yaw: float = 0.0
    noise_std: float = 2.0
    texture_scale: float = 0.04

    def __post_init__(self) -> None:
        if not (
            isinstance(self.width, int)
            and isinstance(self.height, int)
            and self.width >= 16
            and self.height >= 16
        ):
            raise CameraError(
                f"StereoRig: width and height must be integers >= 16, got {self.width}x{self.height}"
            )
        if not 10.0 <= self.fov_deg <= 160.0:
            raise CameraError(f"StereoRig.fov_deg = {self.fov_deg}: allowed range is [10, 160]")
        if not 0.01 <= self.baseline <= 2.0:
            raise CameraError(f"StereoRig.baseline = {self.baseline}: allowed range is [0.01, 2] m")
        if not abs(self.pitch) <= 1.5:
            raise CameraError(f"StereoRig.pitch = {self.pitch}: allowed range is [-1.5, 1.5] rad")
        if not abs(self.yaw) <= math.pi:
            raise CameraError(f"StereoRig.yaw = {self.yaw}: allowed range is [-pi, pi] rad")
        if not 0.0 <= self.noise_std <= 50.0:
            raise CameraError(f"StereoRig.noise_std = {self.noise_std}: allowed range is [0, 50]")
        if not 0.001 <= self.texture_scale <= 1.0:
            raise CameraError(
                f"StereoRig.texture_scale = {self.texture_scale}: allowed range is [0.001, 1] m"
            )

    @property
    def focal(self) -> float:
        """f, focal length, px (square pixels)."""
        return 0.5 * self.width / math.tan(math.radians(self.fov_deg) / 2)

    @property
    def K(self) -> FloatArray:  # noqa: N802 - the usual name of the intrinsic matrix
        """3x3 intrinsic matrix (principal point at the image centre, OpenCV pixel convention)."""
        f = self.focal
        return np.array([[f, 0.0, (self.width - 1) / 2], [0.0, f, (self.height - 1) / 2], [0.0, 0.0, 1.0]])

    def scaled(self, factor: float) -> StereoRig:
        """The same rig with images ``factor`` times smaller per side (same field of view)."""
        return replace(self, width=int(round(self.width / factor)), height=int(round(self.height / factor)))


@dataclass(frozen=True)
class StereoFrame:
    """One synchronised stereo pair.

    Attributes:
        left: (H, W) uint8 grey image of the left camera.
        right: (H, W) uint8 grey image of the right camera.
        depth: (H, W) float32 ground-truth depth along the left camera's optical axis, m (inf: no hit).
        K: 3x3 intrinsics of both cameras, px.
        baseline: m.
        T_world_cam: 4x4 pose of the left camera in the world (camera axes x right, y down, z forward).
        time: image time, s.
    """

    left: NDArray[np.uint8]
    right: NDArray[np.uint8]
    depth: NDArray[np.float32]
    K: FloatArray
    baseline: float
    T_world_cam: FloatArray
    time: float
    extras: dict[str, object] = field(default_factory=dict)


def _rotate(rays: FloatArray, R: FloatArray) -> FloatArray:
    """``rays @ R.T`` for (N, 3) rays (numpy's matmul is slow for a 3-wide inner dimension)."""
    out = np.empty_like(rays)
    for k in range(3):
        out[:, k] = rays[:, 0] * R[k, 0] + rays[:, 1] * R[k, 1] + rays[:, 2] * R[k, 2]
    return out


def ray_box(origin: FloatArray, inv: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Slab test for rays given by their inverse directions: entry ray parameter (inf: miss)."""
    t_near = np.full(len(inv), -np.inf, dtype=inv.dtype)
    t_far = np.full(len(inv), np.inf, dtype=inv.dtype)
    with np.errstate(invalid="ignore"):
        for k in range(3):
            a = (lo[k] - origin[k]) * inv[:, k]
            b = (hi[k] - origin[k]) * inv[:, k]
            # a ray parallel to a slab gives nan (0 * inf) when it grazes a face: count it as inside
            lo_k = np.fmin(a, b)
            hi_k = np.fmax(a, b)
            np.fmax(t_near, lo_k, out=t_near)
            np.fmin(t_far, hi_k, out=t_far)
    hit = (t_far >= np.maximum(t_near, 0.0)) & (t_far > 0)
    return np.where(hit, np.maximum(t_near, 0.0), np.inf)


def ray_cylinder(origin: FloatArray, dirs: FloatArray, c: Cylinder) -> FloatArray:
    """First hit of the rays with a vertical capped cylinder: ray parameter (inf: miss)."""
    ox, oy = origin[0] - c.x, origin[1] - c.y
    dx, dy, dz = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    a = dx * dx + dy * dy
    b = 2 * (ox * dx + oy * dy)
    cc = ox * ox + oy * oy - c.radius**2
    disc = b * b - 4 * a * cc
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
    if cc < 0:  # origin inside the infinite cylinder: only caps can be hit from here
        t_side = np.full_like(dx, np.inf)
    z_side = origin[2] + t_side * dz
    ok = (disc >= 0) & (a > 1e-12) & (t_side > 0) & (z_side >= c.z0) & (z_side <= c.z1)
    t_best = np.where(ok, t_side, np.inf)
    for zc in (c.z0, c.z1):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (zc - origin[2]) / dz
        px, py = ox + t * dx, oy + t * dy
        good = np.isfinite(t) & (t > 0) & (px * px + py * py <= c.radius**2) & (t < t_best)
        t_best = np.where(good, t, t_best)
    return t_best


def _normals(points: FloatArray, o: Box | Cylinder) -> FloatArray:
    """Outward unit normals of primitive ``o`` at surface ``points``."""
    n = np.zeros_like(points)
    if isinstance(o, Box):
        lo, hi = np.asarray(o.lo), np.asarray(o.hi)
        q = (points - (lo + hi) / 2) / ((hi - lo) / 2)
        axis = np.argmax(np.abs(q), axis=1)
        n[np.arange(len(points)), axis] = np.sign(q[np.arange(len(points)), axis])
    else:
        rx, ry = points[:, 0] - o.x, points[:, 1] - o.y
        rr = np.hypot(rx, ry)
        side = np.abs(rr - o.radius) < np.minimum(np.abs(points[:, 2] - o.z0), np.abs(points[:, 2] - o.z1))
        n[:, 0] = np.where(side, rx / np.maximum(rr, 1e-9), 0.0)
        n[:, 1] = np.where(side, ry / np.maximum(rr, 1e-9), 0.0)
        n[:, 2] = np.where(side, 0.0, np.where(points[:, 2] > (o.z0 + o.z1) / 2, 1.0, -1.0))
    return n


def _corners(o: Box | Cylinder) -> FloatArray:
    """The 8 corners of the primitive's bounding box, m."""
    if isinstance(o, Box):
        lo, hi = o.lo, o.hi
    else:
        lo = (o.x - o.radius, o.y - o.radius, o.z0)
        hi = (o.x + o.radius, o.y + o.radius, o.z1)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


_MASK32 = 0xFFFFFFFF
NOISE_BITS = 24  # uniform bits per draw (besides its sign bit)
NOISE_SUB = 6  # table bins per octave of the tail probability: 2**NOISE_SUB


def _mix32(x: int) -> int:
    """A 32-bit integer hash (xor-shift-multiply avalanche; Python ints, the constants of the
    kernel's and of :func:`_mix32_array`)."""
    x ^= x >> 16
    x = (x * 0x7FEB352D) & _MASK32
    x ^= x >> 15
    x = (x * 0x846CA68B) & _MASK32
    return x ^ (x >> 16)


def _mix32_array(x: NDArray[np.uint32]) -> NDArray[np.uint32]:
    """:func:`_mix32` of a uint32 array, in place."""
    x ^= x >> np.uint32(16)
    x *= np.uint32(0x7FEB352D)
    x ^= x >> np.uint32(15)
    x *= np.uint32(0x846CA68B)
    x ^= x >> np.uint32(16)
    return x


def noise_keys(words: NDArray[np.uint32], frame: int) -> NDArray[np.int64]:
    """The (C, 2) keys of frame ``frame``'s noise, from each camera's two seed words (C, 2)."""
    keys = np.empty((len(words), 2), dtype=np.int64)
    f = _mix32(frame & _MASK32)
    for c, (w0, w1) in enumerate(words.tolist()):
        keys[c, 0] = _mix32(w0 ^ f)
        keys[c, 1] = _mix32((w1 + f) & _MASK32)
    return keys


def normal_table() -> NDArray[np.float32]:
    """The quantile table of the image noise, (2, M) float32: row 0 |z| at tail probability
    b = P(|Z| > |z|) on the bin edges b = 2**e (1 + m / 2**NOISE_SUB) / 2**NOISE_BITS
    (e = 0 .. NOISE_BITS, m = 0 .. 2**NOISE_SUB - 1, then a pad), row 1 its differences to the next
    edge (for the interpolation)."""
    from statistics import NormalDist

    nd = NormalDist()
    sub = 1 << NOISE_SUB
    out = np.zeros((2, NOISE_BITS * sub + 2), dtype=np.float32)
    for idx in range(NOISE_BITS * sub + 1):
        b = 2.0 ** (idx // sub) * (1.0 + (idx % sub) / sub) / 2.0**NOISE_BITS
        out[0, idx] = nd.inv_cdf(1.0 - b / 2.0) if b < 1.0 else 0.0
    out[1, :-1] = out[0, 1:] - out[0, :-1]
    return out


def normal_draws(keys: NDArray[np.int64], n: int, table: NDArray[np.float32]) -> NDArray[np.float32]:
    """Standard normal draws of pixels 0 .. n - 1 for one camera's frame ``keys`` (2,): counter-based,
    so any pixel's draw is a function of the keys and its index alone (the compiled kernel makes the
    same ones where it needs them, operation for operation).

    Each pixel's counter is hashed twice (:func:`_mix32`); the top bit is the sign, the low
    NOISE_BITS bits a uniform tail probability b in (0, 1], and |z| its quantile, interpolated
    linearly in b in :func:`normal_table` (bins 1/64 of an octave of b wide, indexed by the exponent
    and the top mantissa bits of b as a float32: the quantile within 2e-4 of the exact one; |z| up
    to 5.4)."""
    h = np.arange(n, dtype=np.uint32)
    h ^= np.uint32(keys[0])
    _mix32_array(h)
    h += np.uint32(keys[1])
    _mix32_array(h)
    k = h & np.uint32((1 << NOISE_BITS) - 1)
    k += np.uint32(1)
    bits = k.astype(np.float32).view(np.int32)
    # the bin: exponent and top NOISE_SUB mantissa bits, from 0 at b = 2**-NOISE_BITS
    idx = bits >> (23 - NOISE_SUB)
    idx -= 127 << NOISE_SUB
    frac = (bits & ((1 << (23 - NOISE_SUB)) - 1)).astype(np.float32)
    frac *= np.float32(2.0 ** -(23 - NOISE_SUB))
    frac *= table[1].take(idx)
    z = table[0].take(idx)
    z += frac
    z.view(np.uint32)[:] ^= h & np.uint32(1 << 31)  # the sign
    return z


class _Texture:
    """Band-limited 3-D value noise fixed to the world (a periodic random lattice, trilinear with
    smoothstep weights, three octaves faded out where they would alias).

    Each octave's lattice is stored padded by one period-wrapped layer along x and y, with the two
    values along z of every cell packed side by side: the 8 corners of a cell are then 4 gathers at
    fixed offsets, with no wrap-around arithmetic per point.
    """

    def __init__(self, scale: float, seed: int, size: int = 32, octaves: int = 3) -> None:
        rng = np.random.default_rng(seed)
        tables = [rng.random(size**3, dtype=np.float32).reshape(size, size, size) for _ in range(octaves)]
        # incommensurate octave ratios keep the lattice's period from showing
        self.scales = [scale * 2.9**k for k in range(octaves)]
        self.size = size
        wrap = np.arange(size + 1) % size
        self.pairs = []
        # the padded lattices as they are, for the compiled kernel's three-index gathers
        self.padded = np.stack([t[np.ix_(wrap, wrap, wrap)] for t in tables])  # (octaves, S+1, S+1, S+1)
        for padded in self.padded:  # (S+1)^3, periodic
            pair = np.stack([padded[:, :, :-1], padded[:, :, 1:]], axis=-1)  # (S+1, S+1, S, 2)
            self.pairs.append(np.ascontiguousarray(pair).view(np.float64).reshape(-1))

    def _axis(
        self, c: NDArray[np.float32], live: NDArray[np.intp], full: bool, s: float, stride: int
    ) -> tuple[NDArray[np.int32], NDArray[np.float32]]:
        """Along one axis: the lattice cell (times its flat stride) and the smoothstep weight."""
        q = (c if full else c[live]) * np.float32(1.0 / s)
        base = np.floor(q)
        q -= base
        g = q * q
        q *= -2.0
        q += 3.0
        q *= g  # smoothstep keeps the interpolated texture C1
        i = base.astype(np.int32)
        i &= self.size - 1
        if stride != 1:
            i *= stride
        return i, q

    def __call__(
        self, x: NDArray[np.float32], y: NDArray[np.float32], z: NDArray[np.float32], footprint: FloatArray
    ) -> NDArray[np.float32]:
        """Texture value in [0, 1] at world points (x, y, z), m, filtered for a pixel ``footprint`` (m)."""
        n = len(x)
        total = np.zeros(n, dtype=np.float32)
        weight_sum = np.zeros(n, dtype=np.float32)
        S = self.size
        step_y, step_x = S, (S + 1) * S  # flat offsets of the next cell along y and x
        fp = np.maximum(footprint, 1e-9).astype(np.float32)
        for pairs, s in zip(self.pairs, self.scales, strict=True):
            # octaves finer than ~2 px alias: fade them out (a cheap mip-mapping)
            w = np.float32(s / 2.0) / fp
            w -= 1.0
            np.clip(w, 0.0, 1.0, out=w)
            live = np.flatnonzero(w)
            if live.size == 0:
                continue
            full = live.size == n
            ix, fx = self._axis(x, live, full, s, step_x)
            iy, fy = self._axis(y, live, full, s, step_y)
            index, fz = self._axis(z, live, full, s, 1)
            index += ix
            index += iy
            corners = []
            for offset in (0, step_y, step_x, step_x + step_y):
                zz = pairs[index + offset if offset else index].view(np.float32)
                lo = zz[0::2]
                corners.append(lo + fz * (zz[1::2] - lo))  # along z
            v0 = corners[0] + fy * (corners[1] - corners[0])  # along y, at x and x + 1
            v1 = corners[2] + fy * (corners[3] - corners[2])
            v = v0 + fx * (v1 - v0)  # along x
            amp = w if full else w[live]
            v *= amp
            if full:
                total += v
                weight_sum += amp
            else:
                total[live] += v
                weight_sum[live] += amp
        return np.where(weight_sum > 0, total / np.maximum(weight_sum, 1e-9), np.float32(0.5)).astype(
            np.float32, copy=False
        )


@dataclass(frozen=True)
class CameraRays:
    """The rig's pixel rays in the camera frame, r = (x, y, 1) (unit optical-axis component), kept
    as contiguous columns: strided (N, 3) arithmetic costs several times more in numpy.

    Attributes:
        x: (N,) ``(u - cx) / f`` of every pixel, row-major.
        y: (N,) ``(v - cy) / f``.
        x32: ``x`` as float32.
        y32: ``y`` as float32.
        width: image width, px (the rays are ``height`` rows of ``width``).
    """

    x: FloatArray
    y: FloatArray
    x32: NDArray[np.float32]
    y32: NDArray[np.float32]
    width: int

    @classmethod
    def of(cls, rig: StereoRig) -> CameraRays:
        K = rig.K
        u, v = np.meshgrid(np.arange(rig.width, dtype=float), np.arange(rig.height, dtype=float))
        x = ((u - K[0, 2]) / K[0, 0]).ravel()
        y = ((v - K[1, 2]) / K[1, 1]).ravel()
        return cls(x, y, x.astype(np.float32), y.astype(np.float32), rig.width)

    def xyz(self) -> FloatArray:
        """(N, 3) rays."""
        return np.stack([self.x, self.y, np.ones_like(self.x)], axis=-1)

    def world(self, R: FloatArray, out: NDArray[np.float32] | None = None) -> NDArray[np.float32]:
        """(N, 3) float32 ray directions ``R r`` (the camera's rotation R, camera to world)."""
        R32 = R.astype(np.float32)
        out = np.empty((len(self.x), 3), dtype=np.float32) if out is None else out
        for k in range(3):
            col = self.x32 * R32[k, 0]
            col += self.y32 * R32[k, 1]
            col += R32[k, 2]
            out[:, k] = col
        return out


@dataclass(frozen=True)
class Hits:
    """What the rays of one image hit.

    Attributes:
        t: (N,) ray parameter of the first hit, m along rays with a unit optical-axis component
            (so it is the depth); inf where the ray meets nothing.
        owner: (N,) index of the obstacle hit in ``world.obstacles``, -1 where nothing.
        lambert: (N,) ``|n . light|`` for the surface normal n at the hit (0 where nothing).
    """

    t: FloatArray
    owner: NDArray[np.intp]
    lambert: NDArray[np.float32]


class NumpyCaster:
    """The reference ray caster: every primitive's exact intersection in numpy, one primitive at a time
    over the pixels its bounding box covers (0.8-2 s per 640x480 image)."""

    def __init__(self, world: World, rig: StereoRig) -> None:
        self.world = world
        self.rig = rig
        self._all_pixels = np.arange(rig.width * rig.height)

    def _pixels_of(self, o: Box | Cylinder, T_wc: FloatArray) -> NDArray[np.intp] | None:
        """Flat indices of the pixels whose rays can meet ``o`` (all when unsure; None: none)."""
        r = self.rig
        c = (_corners(o) - T_wc[:3, 3]) @ T_wc[:3, :3]  # camera frame
        if np.all(c[:, 2] <= 0):
            return None
        if np.any(c[:, 2] <= 1e-3):
            return self._all_pixels
        K = r.K
        u = K[0, 0] * c[:, 0] / c[:, 2] + K[0, 2]
        v = K[1, 1] * c[:, 1] / c[:, 2] + K[1, 2]
        u0, u1 = max(int(np.floor(u.min())), 0), min(int(np.ceil(u.max())), r.width - 1)
        v0, v1 = max(int(np.floor(v.min())), 0), min(int(np.ceil(v.max())), r.height - 1)
        if u0 > u1 or v0 > v1:
            return None
        if u0 == 0 and v0 == 0 and u1 == r.width - 1 and v1 == r.height - 1:
            return self._all_pixels
        return (np.arange(v0, v1 + 1)[:, None] * r.width + np.arange(u0, u1 + 1)[None, :]).ravel()

    def cast(self, T_wc: FloatArray, rays: CameraRays, light: FloatArray) -> Hits:
        """Cast the camera-frame ``rays`` from pose ``T_wc``."""
        origin = T_wc[:3, 3]
        dirs = _rotate(rays.xyz(), T_wc[:3, :3])
        with np.errstate(divide="ignore"):
            inv = 1.0 / dirs
        n = len(dirs)
        best = np.full(n, np.inf)
        owner = np.full(n, -1, dtype=np.intp)
        for k, o in enumerate(self.world.obstacles):
            pix = self._pixels_of(o, T_wc)
            if pix is None:
                continue
            if isinstance(o, Box):
                t = ray_box(origin, inv[pix], np.asarray(o.lo), np.asarray(o.hi))
            else:
                t = ray_cylinder(origin, dirs[pix], o)
            closer = t < best[pix]
            sel = pix[closer]
            best[sel] = t[closer]
            owner[sel] = k
        hit = np.flatnonzero(owner >= 0)
        pts = origin + dirs[hit] * best[hit, None]
        own = owner[hit]
        normal = np.zeros_like(pts)
        for k in np.unique(own):
            m = own == k
            normal[m] = _normals(pts[m], self.world.obstacles[k])
        lambert = np.zeros(n, dtype=np.float32)
        lambert[hit] = np.abs(normal @ light)
        return Hits(best, owner, lambert)


def cylinder_segments(radius: float, tolerance: float = 1e-3) -> int:
    """Sides of the inscribed polygon whose radial error ``radius (1 - cos(pi / n))`` stays within
    ``tolerance`` (m); at least 16."""
    return max(16, math.ceil(math.pi / math.acos(max(1.0 - tolerance / radius, -1.0))))


@dataclass(frozen=True)
class WorldMesh:
    """The world's primitives as one triangle mesh, with what each triangle stands for.

    Boxes give 12 triangles each; a cylinder gives an inscribed prism of
    :func:`cylinder_segments` sides (2 triangles a side, a fan on each cap). Planar triangles carry
    their plane ``normal . x = offset`` (exact for box faces and caps); cylinder sides carry their
    cylinder's index so a hit is moved onto the true surface.

    Attributes:
        vertices: (T, 3, 3) triangle corners, m (float32, as the engine takes them).
        owner: (T,) obstacle index of each triangle.
        normal: (T, 3) unit outward normal of each triangle's plane.
        offset: (T,) plane offset, m.
        cylinder: (T,) for side triangles, the (x, y, radius) row in ``cylinders``; -1 elsewhere.
        cylinders: (C, 3) the cylinders' axis (x, y) and radius, m.
    """

    vertices: NDArray[np.float32]
    owner: NDArray[np.intp]
    normal: FloatArray
    offset: FloatArray
    cylinder: NDArray[np.intp]
    cylinders: FloatArray

    @classmethod
    def of(cls, world: World, tolerance: float = 1e-3) -> WorldMesh:
        """Tessellate ``world``: cylinders with an inscribed polygon within ``tolerance`` (m)."""
        tris: list[FloatArray] = []
        owner: list[int] = []
        normal: list[FloatArray] = []
        cyl_of: list[int] = []
        cylinders: list[tuple[float, float, float]] = []
        for k, o in enumerate(world.obstacles):
            if isinstance(o, Box):
                lo, hi = np.asarray(o.lo, dtype=float), np.asarray(o.hi, dtype=float)
                for axis in range(3):
                    u, v = (axis + 1) % 3, (axis + 2) % 3
                    for side, value in ((-1.0, lo[axis]), (1.0, hi[axis])):
                        quad = np.zeros((4, 3))
                        quad[:, axis] = value
                        quad[:, u] = [lo[u], hi[u], hi[u], lo[u]]
                        quad[:, v] = [lo[v], lo[v], hi[v], hi[v]]
                        n = np.zeros(3)
                        n[axis] = side
                        for tri in (quad[[0, 1, 2]], quad[[0, 2, 3]]):
                            tris.append(tri)
                            owner.append(k)
                            normal.append(n)
                            cyl_of.append(-1)
            else:
                m = cylinder_segments(o.radius, tolerance)
                a = 2 * math.pi * np.arange(m + 1) / m
                ring = np.c_[o.x + o.radius * np.cos(a), o.y + o.radius * np.sin(a)]
                c = len(cylinders)
                cylinders.append((o.x, o.y, o.radius))
                for i in range(m):
                    (x0, y0), (x1, y1) = ring[i], ring[i + 1]
                    mid = 0.5 * (a[i] + a[i + 1])
                    n = np.array([math.cos(mid), math.sin(mid), 0.0])
                    p00, p10 = [x0, y0, o.z0], [x1, y1, o.z0]
                    p01, p11 = [x0, y0, o.z1], [x1, y1, o.z1]
                    for tri in (np.array([p00, p10, p11]), np.array([p00, p11, p01])):
                        tris.append(tri)
                        owner.append(k)
                        normal.append(n)
                        cyl_of.append(c)
                    for z, nz in ((o.z0, -1.0), (o.z1, 1.0)):
                        tris.append(np.array([[o.x, o.y, z], [x0, y0, z], [x1, y1, z]]))
                        owner.append(k)
                        normal.append(np.array([0.0, 0.0, nz]))
                        cyl_of.append(-1)
        verts = np.asarray(tris, dtype=float).reshape(-1, 3, 3)
        nrm = np.asarray(normal, dtype=float).reshape(-1, 3)
        return cls(
            vertices=verts.astype(np.float32),
            owner=np.asarray(owner, dtype=np.intp),
            normal=nrm,
            offset=np.einsum("ij,ij->i", nrm, verts[:, 0, :]),
            cylinder=np.asarray(cyl_of, dtype=np.intp),
            cylinders=np.asarray(cylinders, dtype=float).reshape(-1, 3),
        )


@dataclass(frozen=True)
class Shading:
    """What the render kernel needs of the image model besides the hits.

    Attributes:
        albedo: (O,) float32 albedo of each obstacle.
        tables: (octaves, S+1, S+1, S+1) float32 periodic texture lattices (:attr:`_Texture.padded`).
        inv_scales: (octaves,) float32 ``1 / s`` of each octave's cell size s, 1/m.
        half_scales: (octaves,) float32 ``s / 2``, m.
        inv_focal: 1 / f, 1/px.
        noise_std: float32 standard deviation of the image noise, grey levels.
        normal: (2, M) float32 quantile table of the noise draws (:func:`normal_table`).
    """

    albedo: NDArray[np.float32]
    tables: NDArray[np.float32]
    inv_scales: NDArray[np.float32]
    half_scales: NDArray[np.float32]
    inv_focal: float
    noise_std: np.float32
    normal: NDArray[np.float32]

    @classmethod
    def unused(cls) -> Shading:
        """Placeholders for a launch that casts only."""
        one = np.ones(1, dtype=np.float32)
        tables = np.zeros((1, 2, 2, 2), dtype=np.float32)
        return cls(one, tables, one, one, 1.0, np.float32(0.0), np.zeros((2, 2), dtype=np.float32))

    @classmethod
    def of(cls, texture: _Texture, albedo: NDArray[np.float32], rig: StereoRig) -> Shading:
        return cls(
            albedo=albedo,
            tables=texture.padded,
            inv_scales=np.array([1.0 / s for s in texture.scales], dtype=np.float32),
            half_scales=np.array([s / 2.0 for s in texture.scales], dtype=np.float32),
            inv_focal=1.0 / rig.focal,
            noise_std=np.float32(rig.noise_std),
            normal=normal_table(),
        )


class EmbreeCaster:
    """Rays cast by Intel Embree against :class:`WorldMesh`; each hit is then moved onto the exact
    primitive in float64: a plane for box faces and caps, the quadratic for cylinder sides. Depth is
    exact wherever the mesh and the primitive agree on what is hit; they disagree only in the
    cylinders' silhouette slivers, thinner than the tessellation tolerance (1 mm).

    The rays, the refinement and (for images) the texture, shading and noise run in one compiled
    kernel over the image rows on every core (:mod:`hardware.sim.render_kernel`), with Embree's C
    API opened from the library that ``embreex`` ships (:mod:`hardware.sim.embree`). Where that
    library cannot be opened, ``embreex`` itself casts the rays (holding the GIL, one image at a
    time) and the kernel does the rest; ``direct`` says which. Where numba cannot be imported
    (``compiled`` False), embreex casts and numpy refines, several times slower.

    Args:
        world: the scene.
        rig: the stereo rig (the casters' common signature; the rays come with each call).
        tolerance: the cylinders' tessellation tolerance, m.
        direct: call Embree's C API from the kernel when the library opens (False: embreex casts).
        compiled: use the numba kernel (None: when numba imports).
    """

    def __init__(
        self,
        world: World,
        rig: StereoRig,
        tolerance: float = 1e-3,
        direct: bool = True,
        compiled: bool | None = None,
    ) -> None:
        from .embree import EmbreeScene, load_library

        if compiled is None:
            try:
                from . import render_kernel  # noqa: F401
            except ImportError as exc:
                warnings.warn(
                    f"{exc}: the stereo rig renders without its compiled kernel, several times slower "
                    "(numba is a dependency of this project: reinstall it)",
                    RuntimeWarning,
                    stacklevel=2,
                )
                compiled = False
            else:
                compiled = True
        self.compiled = compiled
        self.mesh = WorldMesh.of(world, tolerance)
        library = load_library() if direct and compiled else None
        self._scene = EmbreeScene(library, self.mesh.vertices) if library is not None else None
        self._embreex: Any = None
        if self._scene is None:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh

            self._embreex = rtcore_scene.EmbreeScene()
            if len(self.mesh.vertices):
                TriangleMesh(self._embreex, self.mesh.vertices)

    @property
    def direct(self) -> bool:
        """True when the kernel calls Embree itself (on every core), False when ``embreex`` casts."""
        return self._scene is not None

    def render(
        self,
        poses: list[FloatArray],
        rays: CameraRays,
        light: FloatArray,
        shading: Shading | None,
        keys: NDArray[np.int64] | None = None,
        images: NDArray[np.uint8] | None = None,
        threads: int | None = None,
    ) -> Hits:
        """Cast (and, with ``shading``, render into ``images``) the cameras at 4x4 ``poses``.

        Args:
            poses: camera to world poses, one per camera (camera axes x right, y down, z forward).
            rays: the camera-frame pixel rays.
            light: (3,) unit light direction.
            shading: the image model; None casts only.
            keys: (C, 2) noise keys of each camera's frame (:func:`noise_keys`; None: no noise).
            images: (C, H, W) uint8 output, written when ``shading`` is given.
            threads: numba threads for this call (None: all).

        Returns:
            The first camera's hits.
        """
        if not self.compiled:
            raise CameraError("EmbreeCaster.render needs the compiled kernel (numba is not installed)")
        from . import render_kernel as rk

        mesh = self.mesh
        n = len(rays.x)
        c = len(poses)
        origins = np.array([T[:3, 3] for T in poses], dtype=float)
        Rs = np.array([T[:3, :3] for T in poses], dtype=float)
        # per-triangle terms in each camera's frame: n . (o + t R r) = offset
        n_cams = np.ascontiguousarray(np.einsum("tk,ckj->ctj", mesh.normal, Rs))
        nums = np.ascontiguousarray(mesh.offset[None, :] - origins @ mesh.normal.T)
        tri_lambert = np.abs(mesh.normal @ light).astype(np.float32)
        height = n // rays.width
        sh = Shading.unused() if shading is None else shading
        keys = np.empty((c, 0), dtype=np.int64) if keys is None else keys
        images = np.empty((c, height, rays.width), dtype=np.uint8) if images is None else images
        depth = np.empty(n)
        owner = np.empty(n, dtype=np.intp)
        lam = np.empty(n, dtype=np.float32)
        geometry = (
            rays.x,
            rays.y,
            rays.x32,
            rays.y32,
            origins,
            origins.astype(np.float32),
            Rs,
            Rs.astype(np.float32),
            n_cams,
            nums,
            mesh.owner,
            tri_lambert,
            mesh.cylinder,
            mesh.cylinders,
            np.asarray(light, dtype=float),
        )
        shade = shading is not None
        mask = sh.tables.shape[1] - 2
        texture = (sh.albedo, sh.tables, sh.inv_scales, sh.half_scales, mask, sh.inv_focal)
        model = (*texture, shade, keys, sh.normal, sh.noise_std)
        out = (images, depth, owner, lam)
        common = (height, rays.width, geometry, model, out)
        if self._scene is not None:
            scene = self._scene
            rk.launch(rk.render_embree, scene.intersect, scene.packet, scene.handle, *common, threads=threads)
        else:  # embreex casts (holding the GIL), the kernel does the rest
            prims = np.stack([self._embreex_prims(T, rays) for T in poses])
            rk.launch(rk.render_given, prims, *common, threads=threads)
        return Hits(depth, owner, lam)

    def _embreex_prims(self, T_wc: FloatArray, rays: CameraRays) -> NDArray[np.intp]:
        """Triangle ids hit by the rays, cast by embreex (-1: none)."""
        n = len(rays.x)
        if not len(self.mesh.vertices):
            return np.full(n, -1, dtype=np.intp)
        origins = np.empty((n, 3), dtype=np.float32)
        origins[:] = T_wc[:3, 3]
        return np.asarray(self._embreex.run(origins, rays.world(T_wc[:3, :3])), dtype=np.intp)

    def cast(self, T_wc: FloatArray, rays: CameraRays, light: FloatArray) -> Hits:
        """Cast the camera-frame ``rays`` from pose ``T_wc``."""
        if self.compiled:
            return self.render([T_wc], rays, light, None)
        return self._refine_numpy(T_wc, rays, light, self._embreex_prims(T_wc, rays))

    def _refine_numpy(
        self, T_wc: FloatArray, rays: CameraRays, light: FloatArray, prim: NDArray[np.intp]
    ) -> Hits:
        """The exact hits behind triangle ids ``prim`` in numpy (where numba is missing)."""
        mesh = self.mesh
        origin, R = T_wc[:3, 3], T_wc[:3, :3]
        # per-triangle terms, with one extra row standing for "no hit" (index -1)
        n_cam = mesh.normal @ R  # triangle normals in the camera frame
        num = np.append(mesh.offset - mesh.normal @ origin, np.inf)
        a, b, c = (np.append(n_cam[:, k], 1.0) for k in range(3))
        owner = np.take(np.append(mesh.owner, -1), prim)
        lam = np.take(np.append(np.abs(mesh.normal @ light), 0.0).astype(np.float32), prim)
        # exact plane hit in float64: n . (o + t R r) = offset, with r = (x, y, 1) the camera ray
        den = np.take(a, prim) * rays.x
        den += np.take(b, prim) * rays.y
        den += np.take(c, prim)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.take(num, prim) / den
        side = np.flatnonzero(np.take(np.append(mesh.cylinder, -1), prim) >= 0)
        if side.size:
            cx, cy, r = mesh.cylinders[mesh.cylinder[prim[side]]].T
            d = _rotate(np.stack([rays.x[side], rays.y[side], np.ones(side.size)], axis=-1), R)
            ox, oy = origin[0] - cx, origin[1] - cy
            dx, dy = d[:, 0], d[:, 1]
            qa = dx * dx + dy * dy
            qb = ox * dx + oy * dy
            qc = ox * ox + oy * oy - r * r
            disc = qb * qb - qa * qc
            with np.errstate(divide="ignore", invalid="ignore"):
                ts = (-qb - np.sqrt(np.maximum(disc, 0.0))) / qa
            # the inscribed prism lies inside the cylinder: its hits always meet the true side first
            ok = (disc >= 0) & (qa > 1e-12) & (ts > 0) & (qc > 0)
            ts = np.where(ok, ts, t[side])
            t[side] = ts
            px, py = ox + ts * dx, oy + ts * dy
            rr = np.maximum(np.hypot(px, py), 1e-9)
            lam[side] = np.abs((px * light[0] + py * light[1]) / rr)
        bad = ~(t > 0) & (owner >= 0)  # degenerate: a ray in a face's plane
        if bad.any():
            t[bad], owner[bad], lam[bad] = np.inf, -1, 0.0
        t[owner < 0] = np.inf
        return Hits(t, owner, lam)


BACKENDS = ("embree", "numpy")


class StereoCamera:
    """Renders the stereo rig's images of ``world``.

    Args:
        world: the scene (its Box and Cylinder primitives).
        rig: the stereo geometry and image model.
        seed: seed of the texture and the image noise.
        backend: the ray caster: ``"embree"`` (Intel Embree over the world's mesh, the default) or
            ``"numpy"`` (the reference, exact on the primitives, several times slower).
        parallel: use every core: with ``"embree"`` the compiled kernel runs the pair's rows on all
            of numba's threads (else on one); with ``"numpy"`` the right image renders in a worker
            thread while this one renders the left (numpy's array operations release the GIL).
    """

    def __init__(
        self,
        world: World,
        rig: StereoRig | None = None,
        seed: int = 0,
        backend: str = "embree",
        parallel: bool = True,
    ) -> None:
        if backend not in BACKENDS:
            raise CameraError(f"unknown ray-casting backend '{backend}' (available: {', '.join(BACKENDS)})")
        self.world = world
        self.rig = rig or StereoRig()
        self.backend = backend
        # the noise: counter-based draws keyed by two seed words per camera and the frame's number
        self._noise_words = np.array(
            [s.generate_state(2) for s in np.random.SeedSequence(seed).spawn(2)], dtype=np.uint32
        )
        self._frame = 0
        self.parallel = parallel
        self._pool: ThreadPoolExecutor | None = None
        self.texture = _Texture(self.rig.texture_scale, seed)
        r = self.rig
        self.rays = CameraRays.of(r)
        self._albedo = np.array(
            [0.6 + 0.4 * (zlib.crc32(o.name.encode()) % 997) / 997.0 for o in world.obstacles]
        )
        self._albedo32 = self._albedo.astype(np.float32)
        self._light = np.array([0.3, 0.5, 0.81]) / np.linalg.norm([0.3, 0.5, 0.81])
        self.caster: EmbreeCaster | NumpyCaster = (
            EmbreeCaster(world, self.rig) if backend == "embree" else NumpyCaster(world, self.rig)
        )
        self._shading = Shading.of(self.texture, self._albedo32, self.rig)

    def poses(
        self, position: FloatArray, yaw: float, pitch: float = 0.0, roll: float = 0.0
    ) -> tuple[FloatArray, FloatArray]:
        """4x4 world poses of the left and right cameras for a body pose (ZYX Euler, rad)."""
        R_wb = rotation(roll, pitch, yaw)
        cm, sm = math.cos(self.rig.pitch), math.sin(self.rig.pitch)
        cy, sy = math.cos(self.rig.yaw), math.sin(self.rig.yaw)
        R_yaw = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        R_mount = R_yaw @ np.array([[cm, 0.0, sm], [0.0, 1.0, 0.0], [-sm, 0.0, cm]])
        R_wc = R_wb @ R_mount @ _BODY_FROM_CAM
        half = R_wb @ R_yaw @ np.array([0.0, self.rig.baseline / 2, 0.0])
        out = []
        for c in (np.asarray(position, dtype=float) + half, np.asarray(position, dtype=float) - half):
            T = np.eye(4)
            T[:3, :3] = R_wc
            T[:3, 3] = c
            out.append(T)
        return out[0], out[1]

    def _keys(self, frame: int) -> NDArray[np.int64] | None:
        """Both cameras' noise keys of frame number ``frame`` (None: the rig has no noise)."""
        return noise_keys(self._noise_words, frame) if self.rig.noise_std > 0 else None

    def _image(
        self, T_wc: FloatArray, camera: int, frame: int
    ) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """One camera's image and depth in numpy (the reference image model): camera 0 left, 1
        right; ``frame`` numbers the noise draws."""
        r = self.rig
        hits = self.caster.cast(T_wc, self.rays, self._light)
        depth = hits.t
        hit = hits.owner >= 0
        everywhere = bool(hit.all())
        idx = None if everywhere else np.flatnonzero(hit)
        d = depth if idx is None else depth[idx]
        rx = self.rays.x32 if idx is None else self.rays.x32[idx]
        ry = self.rays.y32 if idx is None else self.rays.y32[idx]
        # hit points in float32 (the texture lattice needs ~1e-4 of a 4 cm cell)
        R = T_wc[:3, :3].astype(np.float32)
        d32 = d.astype(np.float32)
        o = T_wc[:3, 3].astype(np.float32)
        x, y, z = (o[k] + d32 * (R[k, 0] * rx + R[k, 1] * ry + R[k, 2]) for k in range(3))
        tex = self.texture(x, y, z, d * (1.0 / r.focal))
        own = hits.owner if idx is None else hits.owner[idx]
        lam = hits.lambert if idx is None else hits.lambert[idx]
        shade = self._albedo32[own] * (np.float32(0.35) + np.float32(0.65) * lam)
        shade *= np.float32(0.15) + np.float32(0.8) * tex
        shade *= np.float32(255.0)
        if idx is None:
            grey = shade
        else:
            grey = np.zeros(len(depth), dtype=np.float32)
            grey[idx] = shade
        keys = self._keys(frame)
        if keys is not None:
            grey += self._shading.noise_std * normal_draws(keys[camera], len(grey), self._shading.normal)
        np.clip(grey, 0.0, 255.0, out=grey)
        img = np.rint(grey, out=grey).astype(np.uint8).reshape(r.height, r.width)
        return img, depth.astype(np.float32).reshape(r.height, r.width)

    def _pair(
        self, caster: EmbreeCaster, T_left: FloatArray, T_right: FloatArray, frame: int
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.float32]]:
        """Both images and the left depth from the compiled kernel, in one launch (the same image
        model as :meth:`_image`, operation for operation, and the same noise draws)."""
        r = self.rig
        images = np.empty((2, r.height, r.width), dtype=np.uint8)
        threads = None if self.parallel else 1
        poses = [T_left, T_right]
        keys = self._keys(frame)
        hits = caster.render(poses, self.rays, self._light, self._shading, keys, images, threads=threads)
        return images[0], images[1], hits.t.astype(np.float32).reshape(r.height, r.width)

    def render(
        self, position: FloatArray, yaw: float, pitch: float = 0.0, roll: float = 0.0, time: float = 0.0
    ) -> StereoFrame:
        """The stereo pair seen from a body pose (world ENU position, m; ZYX Euler angles, rad)."""
        T_left, T_right = self.poses(position, yaw, pitch, roll)
        frame = self._frame
        self._frame += 1
        if isinstance(self.caster, EmbreeCaster) and self.caster.compiled:
            left, right, depth = self._pair(self.caster, T_left, T_right, frame)
        elif self.parallel:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(1, thread_name_prefix="stereo-render")
            job = self._pool.submit(self._image, T_right, 1, frame)
            left, depth = self._image(T_left, 0, frame)
            right, _ = job.result()
        else:
            left, depth = self._image(T_left, 0, frame)
            right, _ = self._image(T_right, 1, frame)
        return StereoFrame(left, right, depth, self.rig.K, self.rig.baseline, T_left, float(time))

    def calibration(self) -> StereoCalibration:
        """The rig's calibration as the stereo chain reads it."""
        K = self.rig.K
        return StereoCalibration(
            K1=K,
            D1=np.zeros(5),
            K2=K.copy(),
            D2=np.zeros(5),
            R=np.eye(3),
            T=np.array([-self.rig.baseline, 0.0, 0.0]),
            image_size=(self.rig.width, self.rig.height),
        )

    def write_calibration(self, path: str | Path) -> Path:
        """Write the calibration in OpenCV FileStorage format (YAML or XML by the file's suffix)."""
        return write_calibration(path, self.rig)


def write_calibration(path: str | Path, rig: StereoRig) -> Path:
    """Write ``rig``'s calibration as OpenCV's stereo calibration: K1, D1, K2, D2, R, T (the right
    camera's pose in the left camera's frame, X_r = R X_l + T, m) and image_width/height (px)."""
    path = Path(path)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if not fs.isOpened():
        raise CameraError(f"cannot write the calibration to {path}")
    K = rig.K
    fs.write("image_width", rig.width)
    fs.write("image_height", rig.height)
    fs.write("K1", K)
    fs.write("D1", np.zeros((1, 5)))
    fs.write("K2", K)
    fs.write("D2", np.zeros((1, 5)))
    fs.write("R", np.eye(3))
    fs.write("T", np.array([[-rig.baseline], [0.0], [0.0]]))
    fs.release()
    return path
