"""The source cloud as it should be saved after a registration: its valid points, in the target frame.

``registration align SRC TGT --save-aligned out.ply`` writes :func:`aligned_cloud`'s cloud: the
points registration used (not the NaN rows or the ``(0, 0, 0)`` "no return" points, which a
transform would turn into plausible-looking points at the sensor's moved origin), with their
normals and per-point attributes (intensity, colour, ring, time stamps, ...), which the PCD, PLY
and KITTI ``.bin`` writers write back.
"""

from __future__ import annotations

import numpy as np

from ..preprocess import valid_mask
from ..types import Cloud

__all__ = ["aligned_cloud"]


def aligned_cloud(result_T: np.ndarray, source: Cloud) -> tuple[Cloud, int]:
    """The source's valid points moved into the target frame, and how many invalid ones were left out.

    Parameters
    ----------
    result_T : (d+1, d+1) float array
        ``T_target_source`` of a registration (``Result.T_target_source``): maps source-frame
        points into the target frame, ``x_target = R @ x_source + t``.
    source : Cloud
        The source cloud as loaded (before preprocessing), in its sensor's frame.

    Returns
    -------
    cloud : Cloud
        The points that :func:`registration.preprocess.valid_mask` accepts (finite, not exactly
        at the origin, finite normals when there are normals), in their order, transformed by
        ``result_T`` (``Cloud.transformed``: normals and covariances rotated); ``attributes``
        row-aligned with them. Empty (0 points) when no point is valid.
    n_invalid : int
        Points left out (NaN/inf rows, ``(0, 0, 0)`` points, non-finite normals).

    Raises
    ------
    RegistrationError
        When ``result_T`` is not a finite ``(d+1, d+1)`` array for the source's dimension.
    """
    keep = valid_mask(source)
    n_invalid = int(len(source) - np.count_nonzero(keep))
    valid = source.subset(keep) if n_invalid else source
    return valid.transformed(result_T), n_invalid
