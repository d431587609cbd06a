"""Trimmed ICP: keep the share alpha of the pairs with the smallest distance.

Chetverikov et al., *The Trimmed Iterative Closest Point algorithm*, ICPR 2002. Trimming ranks by
Euclidean pair distance, whatever the metric, as libpointmatcher's TrimmedDistOutlierFilter
does: a wrong pair sliding along a line can have a tiny point-to-line
residual but not a tiny distance.
"""

from __future__ import annotations

import math

import numpy as np

#: ``trim_ratio: auto`` keeps a share in [AUTO_MIN, 1] ...
AUTO_MIN = 0.25
#: ... minimising the fractional RMSD f^-AUTO_LAMBDA * RMSD(f) ...
AUTO_LAMBDA = 5
#: ... of at most this many of the pairs (an even stride through them)
AUTO_SAMPLE = 4096


def auto_ratio(distances: np.ndarray) -> float:
    """The share of pairs to keep, estimated from their distances: the overlap (Phillips, Liu &
    Tomasi, *Outlier robust ICP for minimizing fractional RMSD*, 3DIM 2007; the automatic overlap of
    Chetverikov et al.'s trimmed ICP).

    With the K pair distances sorted, f = k / K and RMSD(f) the RMS of the k smallest, the share
    minimising ``RMSD(f) / f^AUTO_LAMBDA`` over f in [AUTO_MIN, 1] (the largest one on ties): the
    pairs of the overlap have small, similar distances, those outside it grow with the gate, and
    the penalty ``f^-5`` keeps as many as the residuals allow -- a pair is dropped when its squared
    distance exceeds 11 times the mean of those kept. (Phillips et al.'s ``f^-3`` dropped a third
    of the right pairs between two voxelised samplings of one room corner, and cost the LiDAR pair
    1.5 mm at 0.25 m voxels; ``f^-5`` dropped none there, and kept 15 of 16 simulated room pairs
    started at their truth within 2 cm, against 14 without trimming.) Estimated on an even stride
    of at most ``AUTO_SAMPLE`` pairs (the share, not the cut, comes from the sample).

    Parameters
    ----------
    distances : (K,) array
        The gated pairs' distances.

    Returns
    -------
    float
        The share in [AUTO_MIN, 1]; 1 for fewer than 10 pairs.
    """
    K = distances.size
    if K < 10:
        return 1.0
    d = distances if K <= AUTO_SAMPLE else distances[np.linspace(0, K - 1, AUTO_SAMPLE).astype(np.int64)]
    d2 = np.sort(d * d)
    n = d2.size
    k = np.arange(1, n + 1, dtype=np.float64)
    f = k / n
    obj = np.sqrt(np.cumsum(d2) / k) / (f * f * f * f * f)
    lo = max(int(math.ceil(AUTO_MIN * n)) - 1, 0)
    tail = obj[lo:]
    best = lo + int(np.flatnonzero(tail <= tail.min())[-1])
    return float(f[best])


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
