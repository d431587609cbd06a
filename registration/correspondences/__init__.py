"""Associate: find, for each transformed source point, a target point (and drop pairs that fail a gate)."""

import numpy as np

from .kdtree import KDTreeMatcher
from .mutual import mutual_mask
from .projective import ProjectiveMatcher, SphericalProjectiveMatcher

__all__ = ["KDTreeMatcher", "ProjectiveMatcher", "SphericalProjectiveMatcher", "mutual_mask", "make_matcher"]


def make_matcher(kind: str, target, window: int = 4, sensor_origin=None, cfg=None):
    """Build the matcher named ``kind`` ("kdtree" or "projective") for a target ``Cloud``, once.

    ``projective`` is beam projection for ordered 2D scans and spherical (range-image) projection
    for 3D clouds, whose image size comes from ``cfg.projective_rows`` / ``cfg.projective_cols``.
    """
    origin = np.zeros(target.dim) if sensor_origin is None else sensor_origin
    if kind == "kdtree":
        return KDTreeMatcher(target.points, threads=None if cfg is None else cfg.threads)
    if kind == "projective":
        if target.dim == 2:
            return ProjectiveMatcher(target, window=window, sensor_origin=origin)
        rows = 64 if cfg is None else cfg.projective_rows
        cols = 1024 if cfg is None else cfg.projective_cols
        row_window = 1 if cfg is None else cfg.projective_row_window
        return SphericalProjectiveMatcher(target, rows, cols, window, row_window, sensor_origin=origin)
    raise ValueError(f"unknown correspondence kind {kind!r}")
