"""Trimmed ICP: keep the share alpha of the pairs with the smallest distance.

Chetverikov et al., *The Trimmed Iterative Closest Point algorithm*, ICPR 2002. Trimming ranks by
Euclidean pair distance, whatever the metric, as libpointmatcher's TrimmedDistOutlierFilter
does: a wrong pair sliding along a line can have a tiny point-to-line
residual but not a tiny distance.
"""

from __future__ import annotations

import numpy as np


def trim(candidates: np.ndarray, distances: np.ndarray, ratio: float, min_keep: int = 3) -> np.ndarray:
    """Indices of the kept pairs.

    Parameters
    ----------
    candidates : (K,) int array
        Source indices of the pairs that passed the gates.
    distances : (K,) array
        Their pair distances.
    ratio : float
        Share kept, in (0, 1]; ``floor(ratio * K)`` pairs, at least ``min_keep``.

    Returns
    -------
    (K',) int array
        The kept source indices, in increasing order.
    """
    k_total = candidates.size
    if ratio >= 1.0 or k_total <= min_keep:
        return candidates
    k = max(min_keep, int(np.floor(ratio * k_total + 1e-9)))  # 0.29 * 100 is 28.999...
    if k >= k_total:
        return candidates
    part = np.argpartition(distances, k - 1)[:k]
    return np.sort(candidates[part])
