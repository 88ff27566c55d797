"""Neighbour index for a growing point set: a compiled k-d tree plus a scan of the new points.

Distances are Manhattan (L1) on coordinates the caller has already scaled (range-normalised and
weighted), so the index knows nothing about units. Neighbours come back ordered by
(distance, insertion index): the point stored first wins a tie, as in the Lazy Learning Toolbox.
The answer equals a brute-force scan exactly, ties included (surrogate.kernel: the tree prunes
only boxes strictly farther than the k-th distance, the points added since the last rebuild are
scanned). The tree is rebuilt every `rebuild_every` inserts; the scan keeps inserts cheap between.
"""

from __future__ import annotations

import numpy as np

from surrogate import kernel


class NeighbourIndex:
    """k nearest neighbours (L1) of query points among points appended over time."""

    def __init__(self, dim: int = 2, rebuild_every: int = 64) -> None:
        if rebuild_every < 1:
            raise ValueError(f"rebuild_every must be >= 1, got {rebuild_every}")
        if dim != 2:
            raise ValueError(f"the compiled index is two-dimensional, got dim={dim}")
        self.dim = dim
        self.rebuild_every = rebuild_every
        self._points = np.empty((1024, dim))
        self._n = 0
        self._tree = kernel.build_tree(self._points, 0)
        self.rebuilds = 0

    def __len__(self) -> int:
        return self._n

    @property
    def points(self) -> np.ndarray:
        """The stored points, float64[n, dim], in insertion order (a read-only view)."""
        view = self._points[: self._n]
        view.flags.writeable = False
        return view

    @property
    def arrays(self) -> tuple[np.ndarray, ...]:
        """(points buffer, tree-ordered points, their indices, node boxes, node info):
        what surrogate.kernel's knn takes; the tree covers the first len(indices) points."""
        return (self._points, *self._tree)

    def add(self, points: np.ndarray) -> None:
        points = np.asarray(points, dtype=float).reshape(-1, self.dim)
        need = self._n + len(points)
        if need > len(self._points):
            grown = np.empty((max(need, 2 * len(self._points)), self.dim))
            grown[: self._n] = self._points[: self._n]
            self._points = grown
        self._points[self._n : need] = points
        self._n = need
        if self._n - len(self._tree[1]) >= self.rebuild_every:
            self._tree = kernel.build_tree(self._points, self._n)
            self.rebuilds += 1

    def query(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Indices int64[n, k'] and distances float64[n, k'] of the k' = min(k, len) nearest."""
        queries = np.ascontiguousarray(queries, dtype=float).reshape(-1, self.dim)
        return kernel.knn_batch(queries, k, self._points, self._n, *self._tree)
