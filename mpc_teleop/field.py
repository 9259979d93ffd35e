"""The distance-field interface the controller reads the map through.

Implemented by the simulator's ground truth, the on-board voxel map's EDT and any reference backend
(see ``perception``). Queries are batched: one call for all the points scanned along the path.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Hashable

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class DistanceField(ABC):
    """Distance and nearest obstacle point for batches of positions (world frame ENU, m)."""

    @abstractmethod
    def query(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Distance to the closest obstacle and that obstacle point, for (N, 3) points.

        Returns:
            (distance (N,), nearest (N, 3)): d_obs and h_obs of section III, m. A point with no
            obstacle within the field's range gets ``inf`` and a nearest point of ``nan``.
        """

    @property
    def stamp(self) -> float:
        """Time of the newest data in the field, s (simulation or system clock). The controller
        compares it with its own clock: a field that stops updating brings the MAV to a stop."""
        return float("inf")

    @property
    def version(self) -> Hashable | None:
        """What the field's answers are: while one field object reports the same version (not
        None), it answers every :meth:`query` and :meth:`observed` of the same points the same, so
        the controller may reuse an answer from an earlier step (the path scan and the hold point
        while the progress index stands still). A field fixed at construction reports a constant; a
        map updated in place must report a new version with each update (its stamp alone does not
        change the answers). None, the default: unknown, nothing is reused between steps."""
        return None

    def observed(self, points: FloatArray) -> NDArray[np.bool_]:
        """Which of the (N, 3) points lie in space the map has observed (seen free or occupied).

        The controller bounds the speed so that the MAV can stop d_des before the first point of
        the path ahead that is not observed (unknown space fails closed). The default, every point
        observed, is for fields that know the whole world (the simulator's ground truth); a map
        built from sensors overrides it.
        """
        return np.ones(len(np.atleast_2d(points)), dtype=bool)

    def distance(self, points: FloatArray) -> FloatArray:
        """d_obs for (N, 3) points, m."""
        return self.query(points)[0]

    def nearest_obstacle(self, points: FloatArray) -> FloatArray:
        """h_obs, the closest obstacle point, for (N, 3) points, m."""
        return self.query(points)[1]


class EmptyField(DistanceField):
    """No obstacle anywhere (free space), always fresh."""

    @property
    def version(self) -> Hashable | None:
        return 0  # never changes

    def query(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        return np.full(len(pts), np.inf), np.full((len(pts), 3), np.nan)
