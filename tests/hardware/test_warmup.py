"""The kernels' warm-up (``python -m hardware.warmup``)."""

from __future__ import annotations

import math

from hardware import warmup


def test_every_kernel_is_compiled_or_loaded(capsys) -> None:
    timings = warmup.compile_kernels()
    names = [name for name, _ in timings]
    assert len(names) == len(set(names)) == len(warmup._kernels())
    assert all(math.isfinite(s) and s >= 0.0 for _, s in timings)
    assert warmup.main() == 0
    out = capsys.readouterr().out
    assert all(name in out for name in names) and "all kernels" in out
