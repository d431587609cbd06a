"""Associate: find, for each transformed source point, a target point (and drop pairs that fail a gate)."""

from .kdtree import KDTreeMatcher
from .mutual import mutual_mask
from .projective import ProjectiveMatcher

__all__ = ["KDTreeMatcher", "ProjectiveMatcher", "mutual_mask", "make_matcher"]


def make_matcher(kind: str, target, window: int = 4, sensor_origin=(0.0, 0.0)):
    """Build the matcher named ``kind`` ("kdtree" or "projective") for a target ``Cloud``, once."""
    if kind == "kdtree":
        return KDTreeMatcher(target.points)
    if kind == "projective":
        return ProjectiveMatcher(target, window=window, sensor_origin=sensor_origin)
    raise ValueError(f"unknown correspondence kind {kind!r}")
