"""Compile every compiled kernel of the product once, ahead of a flight.

The control step, the map and the simulated cameras run numba kernels. Each is compiled on its
first use in a process, or loaded from numba's on-disk cache (``__pycache__`` next to its module)
when an earlier process compiled it: a few seconds on a fresh install, well under one once cached.
Run this once after installing, so that the first ``fly`` or ``sitl`` starts as fast as the next::

    python -m hardware.warmup

It prints the seconds each kernel took (compiled, or loaded from the cache). Without numba every
kernel has a numpy path, and there is nothing to do.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np


def _kernels() -> list[tuple[str, Callable[[], Any]]]:
    from mpc_teleop import cells_kernel, scan_kernel
    from mpc_teleop.laws import mpc_kernel
    from perception import field_kernel, ray_kernel, surface_kernel

    return [
        ("MPC boundary refinement", mpc_kernel.refine_kernel),
        ("MPC margin", mpc_kernel.margin_kernel),
        ("MPC bounds", mpc_kernel.bounds_kernel),
        ("path scan ahead", scan_kernel.ahead_kernel),
        ("path scan inside", scan_kernel.inside_kernel),
        ("obstacle memory cells", cells_kernel.cells_kernel),
        ("map surface refinement", surface_kernel.refine_kernel),
        ("map surface gather", surface_kernel.gather_kernel),
        ("map surface insertion", surface_kernel.add_kernel),
        ("distance-field query", field_kernel.query_kernel),
        ("ray carving", ray_kernel.carve_kernel),
        ("stereo rendering", _render_once),
    ]


def _render_once() -> Any:
    """One small stereo pair of a box ahead: the renderer compiles its kernels on its first pair."""
    from hardware.sim.camera import StereoCamera, StereoRig
    from hardware.sim.world import Box, World

    world = World((Box((3.0, -2.0, 0.0), (3.5, 2.0, 4.0), "box"),), ((-1.0, -3.0, -1.0), (5.0, 3.0, 5.0)), "warm-up")
    return StereoCamera(world, StereoRig(width=32, height=24)).render(np.array([0.0, 0.0, 2.0]), 0.0)


def compile_kernels() -> list[tuple[str, float]]:
    """Compile (or load from numba's cache) every kernel; the seconds each took, in order."""
    out = []
    for name, build in _kernels():
        t0 = time.perf_counter()
        build()
        out.append((name, time.perf_counter() - t0))
    return out


def main() -> int:
    try:
        import numba  # noqa: F401
    except ImportError:
        print("numba is not installed: every kernel runs its numpy path, nothing to compile")
        return 0
    total = 0.0
    for name, seconds in compile_kernels():
        total += seconds
        print(f"{name:<28} {seconds:6.2f} s", flush=True)
    print(f"{'all kernels':<28} {total:6.2f} s (numba's cache: __pycache__ next to each module)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
