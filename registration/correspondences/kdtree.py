"""Nearest-neighbour correspondences with a kd-tree built once per target (Zhang, *Iterative point
matching for registration of free-form curves and surfaces*, IJCV 1994; Friedman, Bentley & Finkel 1977).

Two indexes, chosen by dimension (the measurements: docs/measurements.md, "Association"):

* 3D: small_gicp's ``KdTree.batch_knn_search``, the fastest of scipy, Open3D and small_gicp here.
  Falls back to cKDTree when small_gicp is missing.
* 2D: scipy's ``cKDTree`` (small_gicp and Open3D are 3D only; lifting to z = 0 costs more than
  it saves on a few hundred points).

With the compiled core (``registration.compiled.core()`` not None) both dimensions use its
``_core.KdTree`` instead (src/core/kdtree.hpp): the same exact nearest neighbours (its speed against
both: README, "Compiled core"); the compiled loop searches the same tree (``KDTreeMatcher.core``),
warm-started from its previous matches. Exact ties go to the smallest target index there;
small_gicp and cKDTree leave them undefined.
"""

from __future__ import annotations

import os

import numpy as np

from .. import compiled

# Below this many query points a thread pool costs more than it saves (docs/measurements.md).
_PARALLEL_FROM = 20000
_PARALLEL_BUILD_FROM = 4000

try:  # optional fast 3D index
    import small_gicp as _sg
except ImportError:  # pragma: no cover - small_gicp is a dependency, but keep working without it
    _sg = None


class KDTreeMatcher:
    """Exact Euclidean nearest neighbour in the target.

    Parameters
    ----------
    target_points : (M, d) array
        Target points in the target frame. The tree is built here, once.
    threads : int or None
        Threads for batch queries (None: 1 below 20k query points, else all cores; with the
        compiled core, 1 below 2000 query points, else all cores).

    Attributes
    ----------
    core : _core.KdTree or None
        The compiled tree (2D and 3D) when ``compiled.core()`` is available, else None (then
        ``sg_tree`` / ``tree`` hold the small_gicp / cKDTree index). The compiled loop searches it.
    """

    def __init__(self, target_points: np.ndarray, threads: int | None = None) -> None:
        self.n_target = int(target_points.shape[0])
        self.threads = threads
        self.dim = int(target_points.shape[1])
        self.core = None
        mod = compiled.core()
        # (a developer's build of some parts only, CORE_PARTS, may lack the association part)
        if mod is not None and hasattr(mod, "KdTree") and self.dim in (2, 3):
            self.core = mod.KdTree(compiled.c_array(target_points), compiled.threads_arg(threads))
            self.sg_tree, self.tree = None, None
        elif self.dim == 3 and _sg is not None:
            # a parallel build pays from a few thousand points
            nb = threads or ((os.cpu_count() or 1) if self.n_target >= _PARALLEL_BUILD_FROM else 1)
            self.sg_tree = _sg.KdTree(np.asarray(target_points, dtype=np.float64), int(nb))
            self.tree = None
        else:
            self.sg_tree = None
            from scipy.spatial import cKDTree  # here, not at import: only the numpy path uses it (CLI start-up)
            self.tree = cKDTree(target_points, balanced_tree=False, compact_nodes=False)

    @classmethod
    def from_small_gicp(cls, tree, n_target: int, threads: int | None = None) -> KDTreeMatcher:
        """A matcher on an existing 3D ``small_gicp.KdTree`` of ``n_target`` points (no rebuild)."""
        self = cls.__new__(cls)
        self.n_target, self.threads, self.dim = int(n_target), threads, 3
        self.sg_tree, self.tree, self.core = tree, None, None
        return self

    def neighbour_spacing(self, query: np.ndarray) -> np.ndarray:
        """(N,) distance of each query point (a point *of the target*) to its nearest other target point."""
        if self.core is not None:
            return self.core.neighbour_spacing(compiled.c_array(query))
        n = query.shape[0]
        threads = self.threads or (-1 if n >= _PARALLEL_FROM else 1)
        if self.sg_tree is not None:
            _, d2 = self.sg_tree.batch_knn_search(query, 2, threads if threads > 0 else 2)
            return np.sqrt(d2[:, 1])
        dist, _ = self.tree.query(query, k=2, workers=threads)
        return dist[:, 1]

    def match(self, query: np.ndarray, max_distance: float | None) -> tuple[np.ndarray, np.ndarray]:
        """Nearest target point of each query point.

        Parameters
        ----------
        query : (N, d) array
            Source points already transformed into the target frame.
        max_distance : float or None
            Distance gate (same units as the points). Pairs farther than this are not returned.

        Returns
        -------
        dist : (N,) array
            Euclidean distance to the match, ``inf`` where there is none.
        idx : (N,) int array
            Target index of the match, ``-1`` where there is none.
        """
        if self.core is not None:  # same contract: dist <= max_distance kept, else inf / -1
            return self.core.match(compiled.c_array(query), max_distance)
        n = query.shape[0]
        threads = self.threads or (-1 if n >= _PARALLEL_FROM else 1)
        if self.sg_tree is not None:
            nt = threads if threads > 0 else 2
            # batch_knn_search returns arrays (batch_nearest_neighbor_search returns Python lists);
            # indices come as uint64 with -1 for "none"
            idx, d2 = self.sg_tree.batch_knn_search(query, 1, nt)
            idx = idx[:, 0].astype(np.int64)
            dist = np.sqrt(d2[:, 0])
            if max_distance is not None:
                far = ~(dist <= max_distance)
                dist[far] = np.inf
                idx[far] = -1
            return dist, idx
        bound = np.inf if max_distance is None else float(max_distance)
        dist, idx = self.tree.query(query, k=1, distance_upper_bound=bound, workers=threads)
        idx = np.where(idx >= self.n_target, -1, idx)
        return dist, idx
