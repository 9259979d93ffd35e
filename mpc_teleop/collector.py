"""Python's garbage collector set for a periodic control loop.

The cyclic collector runs when the count of container objects allocated minus those freed passes a
threshold (700 for the youngest generation by default). The controller's step allocates most of a
loop's containers (its records), so most collections start inside a step: on the wall mission
about one step in eighty carried a young collection (~0.2 ms CPU, on a 0.13 ms step) and a full
collection over the simulator's heap once (tens of ms). :func:`tune_for_control_loop`, called once
where a loop starts, collects, then moves every object alive at that point (the configuration,
the trajectory and its tables, the map, the simulator's world) to the collector's permanent
generation (:func:`gc.freeze`), so no later collection walks them, and raises the youngest
generation's threshold so that young collections are rare (a flight of the wall mission has none).
Objects freed by reference counting (nearly all of a step's) are freed at once as before; only
reference cycles wait for the rarer collections.

A second call (the next run in the same process) first releases what the first one froze, so a
finished run's objects are collected again and the frozen set stays that of the current run.
"""

from __future__ import annotations

import gc

YOUNG_THRESHOLD = 20_000  # container allocations (net) between young collections; CPython's default is 700


def tune_for_control_loop(young_threshold: int = YOUNG_THRESHOLD) -> None:
    """Collect, freeze what is alive, and raise the youngest generation's threshold to
    ``young_threshold`` (the older generations' thresholds are kept). Call once where the control
    loop starts, after its setup; it never raises."""
    threshold = max(1, int(young_threshold))
    gc.unfreeze()  # an earlier run's frozen objects become collectable again
    gc.collect()
    gc.freeze()
    _, older, oldest = gc.get_threshold()
    gc.set_threshold(threshold, older, oldest)
