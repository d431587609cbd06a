"""Associate: find, for each transformed source point, a target point (and drop pairs that fail a gate)."""

from .associate import Matcher, associate, make_matcher
from .kdtree import KDTreeMatcher
from .mutual import mutual_mask
from .projective import ProjectiveMatcher, SphericalProjectiveMatcher

__all__ = ["KDTreeMatcher", "Matcher", "ProjectiveMatcher", "SphericalProjectiveMatcher", "associate",
           "make_matcher", "mutual_mask"]
