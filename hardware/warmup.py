"""Compile every compiled kernel of the product once, ahead of a flight.

The control step, the map and the simulated cameras run numba kernels. Each is compiled on its
first use in a process, or loaded from numba's on-disk cache (``__pycache__`` next to its module)
when an earlier process compiled it: a few seconds on a fresh install, well under one once cached.
Run this once after installing, so that the first ``fly`` or ``sitl`` starts as fast as the next::

    python -m hardware.warmup

It imports every kernel module (``*_kernel.py`` in the product's packages), whose kernels register
themselves in :data:`mpc_teleop.compiled.KERNELS`, and prints the seconds each kernel took
(compiled, or loaded from the cache). Without numba every kernel has a numpy path, and there is
nothing to do.
"""

from __future__ import annotations

import importlib
import sys
import time
from pathlib import Path

from mpc_teleop.compiled import KERNELS, Kernel

#: the packages whose ``*_kernel.py`` modules hold the kernels
PACKAGES = ("mpc_teleop", "perception", "hardware")


def kernel_modules() -> list[str]:
    """The dotted names of every kernel module of :data:`PACKAGES`, sorted."""
    names = []
    for package in PACKAGES:
        root = Path(importlib.import_module(package).__file__ or "").parent
        for path in root.rglob("*_kernel.py"):
            parts = path.relative_to(root.parent).with_suffix("").parts
            names.append(".".join(parts))
    return sorted(names)


def kernels() -> list[Kernel]:
    """Every registered kernel, once all kernel modules are imported."""
    for name in kernel_modules():
        importlib.import_module(name)
    return list(KERNELS.values())


def compile_kernels() -> list[tuple[str, float]]:
    """Compile (or load from numba's cache) every kernel; the seconds each took, in order."""
    out = []
    for kernel in kernels():
        t0 = time.perf_counter()
        kernel.load()
        out.append((kernel.name, time.perf_counter() - t0))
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
