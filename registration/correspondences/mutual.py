"""Mutual (reciprocal) nearest-neighbour check: keep i -> j only when j's nearest source point is i."""

from __future__ import annotations

import numpy as np


def mutual_mask(source_t: np.ndarray, target_points: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Boolean mask of the source points whose match is reciprocal.

    Parameters
    ----------
    source_t : (N, d) array
        Source points transformed into the target frame.
    target_points : (M, d) array
        Target points.
    idx : (N,) int array
        Target index matched to each source point, -1 for none.

    Returns
    -------
    (N,) bool array
        True where ``idx[i] >= 0`` and the nearest transformed source point of ``target[idx[i]]``
        is ``i`` itself.
    """
    ok = idx >= 0
    out = np.zeros(source_t.shape[0], dtype=bool)
    if not ok.any():
        return out
    from scipy.spatial import cKDTree  # here, not at import: only the numpy path uses it (CLI start-up)

    sel = np.flatnonzero(ok)
    _, back = cKDTree(source_t).query(target_points[idx[sel]], k=1)
    out[sel] = back == sel
    return out
