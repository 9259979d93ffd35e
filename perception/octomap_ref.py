"""Reference backend: OctoMap and DynamicEDT3D through ``pyoctomap`` (what the paper used).

Fed the same clouds as :class:`perception.occupancy.OccupancyMap`, it gives the occupied voxels,
the voxel states and the distances that the tests and ``benchmarks/perception.py`` compare with
ours, and the time OctoMap's C++ takes for the same work.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import MapError
from .occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyParams

FloatArray = NDArray[np.float64]


class OctomapReference:
    """An OctoMap ``OcTree`` with OctoMap's default sensor model and the map's resolution/range.

    Args:
        params: resolution and max range (the probabilities are OctoMap's defaults, as ours).
        discretize: insert with ``discretize=True`` (one ray per end voxel, as our map does).
    """

    def __init__(self, params: OccupancyParams | None = None, discretize: bool = True) -> None:
        try:
            import pyoctomap
        except ImportError as exc:  # pragma: no cover - declared in the perception extra
            raise MapError(
                "the OctoMap reference needs the 'pyoctomap' package (pip install pyoctomap)"
            ) from exc
        self.params = params or OccupancyParams()
        self.tree = pyoctomap.OcTree(self.params.resolution)
        self.discretize = discretize
        self._edt_ready = False

    def insert(self, points: ArrayLike, origin: ArrayLike) -> float:
        """Insert a world cloud seen from ``origin``; returns the seconds it took."""
        pts = np.ascontiguousarray(np.asarray(points, dtype=np.float64))
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise MapError(f"a point cloud must be (N, 3), got shape {pts.shape}")
        o = np.asarray(origin, dtype=np.float64).reshape(3)
        mr = self.params.max_range if self.params.max_range > 0 else -1.0
        t0 = time.perf_counter()
        self.tree.insertPointCloud(pts, o, max_range=mr, lazy_eval=False, discretize=self.discretize)
        self._edt_ready = False
        return time.perf_counter() - t0

    def state_at(self, points: ArrayLike) -> NDArray[np.int8]:
        """UNKNOWN/FREE/OCCUPIED at each point (a Python loop: for tests and evaluation)."""
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        out = np.full(len(pts), UNKNOWN, dtype=np.int8)
        for i, p in enumerate(pts):
            node = self.tree.search(p)
            if node is not None:
                out[i] = OCCUPIED if self.tree.isNodeOccupied(node) else FREE
        return out

    def occupied_centres(self) -> FloatArray:
        """Centres of the occupied voxels at the finest resolution (pruned leaves expanded), m."""
        res = self.params.resolution
        out = []
        for leaf in self.tree.begin_leafs():
            node = leaf.current_node
            if node is None or not self.tree.isNodeOccupied(node):
                continue
            c = np.asarray(leaf.getCoordinate(), dtype=float)
            size = float(leaf.getSize())
            if size <= res * 1.01:
                out.append(c[None, :])
            else:
                n = int(round(size / res))
                g = (np.arange(n) + 0.5) * res - size / 2
                gx, gy, gz = np.meshgrid(g, g, g, indexing="ij")
                out.append(c + np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1))
        return np.vstack(out) if out else np.zeros((0, 3))

    def edt(
        self, lo: ArrayLike, hi: ArrayLike, max_distance: float = 3.0, unknown_as_occupied: bool = False
    ) -> float:
        """Build and update DynamicEDT3D over the box [lo, hi]; returns the seconds it took."""
        t0 = time.perf_counter()
        self.tree.dynamicEDT_generate(
            float(max_distance),
            np.asarray(lo, dtype=np.float64),
            np.asarray(hi, dtype=np.float64),
            treatUnknownAsOccupied=unknown_as_occupied,
        )
        self.tree.dynamicEDT_update(True)
        self._edt_ready = True
        return time.perf_counter() - t0

    def distance(self, points: ArrayLike) -> FloatArray:
        """DynamicEDT3D's distance to the closest occupied voxel, m (nan outside its box)."""
        if not self._edt_ready:
            raise MapError("call edt() after the last insertion before reading distances")
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        d = np.array([self.tree.dynamicEDT_getDistance(p) for p in pts], dtype=float)
        return np.where(d < 0, np.nan, d)
