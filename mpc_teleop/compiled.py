"""Compiled kernels (numba) built once per process, with a numpy path where numba is missing.

A kernel module gives :func:`compiled_once` a function that builds the Python function and its
explicit signatures from the ``numba`` module; the kernel is compiled (or loaded from numba's
on-disk cache, ``cache=True``, where a cache directory is writable) on the first call, eagerly for
those signatures, so a caller that fetches it at construction never compiles in a control step.
Arithmetic stays IEEE without fused multiply-adds (``fastmath=False``), so a kernel that performs
a numpy path's operations in the same order gives the same bits.

Every kernel is registered by name in :data:`KERNELS` when its module is imported, so the warm-up
(``python -m hardware.warmup``) compiles all of them without a list of its own. A kernel loader
that is not made by :func:`compiled_once` (one that compiles on a sample call, or a whole renderer
that compiles on its first frame) registers itself with :func:`registered`. Kernel modules are
named ``*_kernel.py``: that is how the warm-up finds them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

Builder = Callable[[Any], tuple[Callable[..., Any], list[Any]]]
Loader = Callable[[], Any]


@dataclass(frozen=True)
class Kernel:
    """One registered kernel: what it is, the module that defines it, and the call that compiles it
    (or loads it from numba's cache) and returns it."""

    name: str
    module: str
    load: Loader


#: every registered kernel by name, in the order their modules were imported
KERNELS: dict[str, Kernel] = {}


def registered(name: str, module: str | None = None) -> Callable[[Loader], Loader]:
    """A decorator registering a kernel loader under ``name`` (``module``: the defining module's
    name, by default the loader's own)."""

    def register(load: Loader) -> Loader:
        known = KERNELS.get(name)
        where = module or load.__module__
        if known is not None and known.module != where:
            raise ValueError(f"kernel name {name!r} is taken by {known.module}")
        KERNELS[name] = Kernel(name, where, load)
        return load

    return register


def compiled_once(build: Builder, name: str) -> Callable[[], Callable[..., Any] | None]:
    """A function returning the kernel ``build`` describes (compiled on its first call), or None
    without numba; registered as ``name``."""
    made: list[Callable[..., Any] | None] = []

    def kernel() -> Callable[..., Any] | None:
        if not made:
            made.append(_make(build))
        return made[0]

    return registered(name, build.__module__)(kernel)


def _make(build: Builder) -> Callable[..., Any] | None:
    try:
        import numba as nb
    except ImportError:
        return None
    fn, signatures = build(nb)
    options: dict[str, Any] = {"nogil": True, "fastmath": False, "error_model": "numpy"}
    try:
        return nb.njit(signatures, cache=True, **options)(fn)
    except RuntimeError:  # "no locator available": nowhere to write the cache
        return nb.njit(signatures, cache=False, **options)(fn)
