"""The kernels' warm-up (``python -m hardware.warmup``) and the kernel registry it reads."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from hardware import warmup
from mpc_teleop.compiled import KERNELS, registered

ROOT = Path(__file__).resolve().parents[2]


def test_every_kernel_is_compiled_or_loaded(capsys) -> None:
    timings = warmup.compile_kernels()
    names = [name for name, _ in timings]
    assert len(names) == len(set(names)) == len(KERNELS)
    assert all(math.isfinite(s) and s >= 0.0 for _, s in timings)
    assert warmup.main() == 0
    out = capsys.readouterr().out
    assert all(name in out for name in names) and "all kernels" in out


def test_the_registry_holds_every_kernel_the_sources_define() -> None:
    """Each ``compiled_once(...)`` or ``@registered(...)`` in the product's sources is one kernel of
    the registry, from that module; and every module compiling with numba is a kernel module the
    warm-up imports (a kernel defined elsewhere would be compiled in a control step)."""
    kernels = warmup.kernels()
    modules = set(warmup.kernel_modules())
    for package in warmup.PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            text = path.read_text()
            module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            if module == "mpc_teleop.compiled":
                continue
            defined = len(re.findall(r"(?:= compiled_once\(|^@registered\()", text, re.MULTILINE))
            assert defined == sum(k.module == module for k in kernels), module
            if "njit(" in text or defined:
                assert module in modules, f"{module} compiles a kernel but is not a *_kernel.py module"


def test_a_kernel_name_is_taken_once() -> None:
    warmup.kernels()
    with pytest.raises(ValueError, match="taken"):
        registered("MPC margin", module="elsewhere")(lambda: None)
    assert KERNELS["MPC margin"].module == "mpc_teleop.laws.mpc_kernel"
