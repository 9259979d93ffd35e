"""Compiled kernels (numba) built once per process, with a numpy path where numba is missing.

A kernel module gives :func:`compiled_once` a function that builds the Python function and its
explicit signatures from the ``numba`` module; the kernel is compiled (or loaded from numba's
on-disk cache, ``cache=True``, where a cache directory is writable) on the first call, eagerly for
those signatures, so a caller that fetches it at construction never compiles in a control step.
Arithmetic stays IEEE without fused multiply-adds (``fastmath=False``), so a kernel that performs
a numpy path's operations in the same order gives the same bits.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

Builder = Callable[[Any], tuple[Callable[..., Any], list[Any]]]


def compiled_once(build: Builder) -> Callable[[], Callable[..., Any] | None]:
    """A function returning the kernel ``build`` describes (compiled on its first call), or None
    without numba."""
    made: list[Callable[..., Any] | None] = []

    def kernel() -> Callable[..., Any] | None:
        if not made:
            made.append(_make(build))
        return made[0]

    return kernel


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
