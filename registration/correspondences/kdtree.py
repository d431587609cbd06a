"""Nearest-neighbour correspondences with a kd-tree built once per target (lesson, section 7)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

# Below this many query points a thread pool costs more than it saves (measured on 2 cores).
_PARALLEL_FROM = 20000


class KDTreeMatcher:
    """Exact Euclidean nearest neighbour in the target, via ``scipy.spatial.cKDTree``.

    Parameters
    ----------
    target_points : (M, d) array
        Target points in the target frame. The tree is built here, once.
    """

    def __init__(self, target_points: np.ndarray) -> None:
        self.tree = cKDTree(target_points, balanced_tree=False, compact_nodes=False)
        self.n_target = int(target_points.shape[0])

    def match(self, query: np.ndarray, max_distance: float | None) -> tuple[np.ndarray, np.ndarray]:
        """Nearest target point of each query point.

        Parameters
        ----------
        query : (N, d) array
            Source points already transformed into the target frame.
        max_distance : float or None
            Distance gate (same units as the points). Pairs farther than this are not returned;
            passing it to the tree as ``distance_upper_bound`` also prunes the search.

        Returns
        -------
        dist : (N,) array
            Euclidean distance to the match, ``inf`` where there is none.
        idx : (N,) int array
            Target index of the match, ``-1`` where there is none.
        """
        bound = np.inf if max_distance is None else float(max_distance)
        workers = -1 if query.shape[0] >= _PARALLEL_FROM else 1
        dist, idx = self.tree.query(query, k=1, distance_upper_bound=bound, workers=workers)
        idx = np.where(idx >= self.n_target, -1, idx)
        return dist, idx
