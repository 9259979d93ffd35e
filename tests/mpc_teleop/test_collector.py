"""The garbage collector's setting for the control loop."""

from __future__ import annotations

import gc
from collections.abc import Iterator

import pytest

from mpc_teleop.collector import YOUNG_THRESHOLD, tune_for_control_loop


@pytest.fixture
def restore_gc() -> Iterator[None]:
    before = gc.get_threshold()
    yield
    gc.unfreeze()
    gc.set_threshold(*before)


class _Cycle:
    def __init__(self) -> None:
        self.me = self


@pytest.mark.usefixtures("restore_gc")
def test_freezes_what_is_alive_and_raises_the_young_threshold() -> None:
    gc.set_threshold(700, 11, 12)
    tune_for_control_loop()
    assert gc.get_threshold() == (YOUNG_THRESHOLD, 11, 12)
    assert gc.get_freeze_count() > 0
    tune_for_control_loop(50)
    assert gc.get_threshold() == (50, 11, 12)


@pytest.mark.usefixtures("restore_gc")
def test_a_later_call_collects_what_an_earlier_one_froze() -> None:
    import weakref

    cycle = _Cycle()
    ref = weakref.ref(cycle)
    tune_for_control_loop()  # the cycle is alive: frozen
    del cycle
    gc.collect()
    assert ref() is not None  # frozen objects are never collected
    tune_for_control_loop()  # the next run releases and collects it
    assert ref() is None
