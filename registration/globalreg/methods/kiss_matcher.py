"""KISS-Matcher (Lim et al., *KISS-Matcher: Fast and Robust Point Cloud Registration Revisited*, ICRA 2025).

Its own pipeline: voxelisation, Faster-PFH features, graph-theoretic outlier pruning (ROBIN) and
a GNC-TLS solver, in C++ (pip ``kiss-matcher``, optional: installed by ``make install`` where a
wheel exists). It is given our feature voxel; it returns one pose.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ...types import Cloud
from ..base import GLOBAL_METHODS, GlobalMethod, Hypothesis, MethodOutput, SearchWindow
from ..features import auto_voxel

if TYPE_CHECKING:
    from ...config.schema import ICPConfig

NAME = "kiss_matcher"


def missing() -> str | None:
    """Why KISS-Matcher cannot run here, or None."""
    try:
        import kiss_matcher  # noqa: F401
    except ImportError:
        return "the optional package kiss-matcher is not installed (pip install kiss-matcher)"
    return None


def run(source: Cloud, target: Cloud, window: SearchWindow, cfg: ICPConfig) -> MethodOutput:
    opts = cfg.global_alignment
    import kiss_matcher

    voxel = auto_voxel(target.points, opts.feature_points) if opts.feature_voxel is None else opts.feature_voxel
    # KISS-Matcher refuses voxels below a few centimetres (it is built for LiDAR scale): an object
    # scan is scaled up so its voxel is KISS-Matcher's default 0.3 (a rigid motion commutes with a
    # uniform scaling: the rotation is unchanged and the translation scales back)
    scale = 1.0 if voxel >= 0.05 else 0.3 / float(voxel)
    matcher = kiss_matcher.KISSMatcher(kiss_matcher.KISSMatcherConfig(voxel_size=float(voxel) * scale))
    sol = matcher.estimate(np.ascontiguousarray(source.points * scale, dtype=np.float32),
                           np.ascontiguousarray(target.points * scale, dtype=np.float32))
    details = {"feature_voxel": float(voxel), "scaled_by": scale,
               "matches": int(len(matcher.get_initial_correspondences())),
               "inliers": int(matcher.get_num_final_inliers())}
    if not sol.valid:
        return MethodOutput((), {**details, "why": "KISS-Matcher found no valid solution"})
    T = np.eye(4)
    T[:3, :3] = np.asarray(sol.rotation, dtype=float)
    T[:3, 3] = np.asarray(sol.translation, dtype=float).ravel() / scale
    return MethodOutput((Hypothesis(T, float(details["inliers"])),), details)


GLOBAL_METHODS.register(GlobalMethod(
    name=NAME,
    description="KISS-Matcher (Faster-PFH, ROBIN pruning, GNC-TLS; optional package); one pose",
    order=40,
    dims=(3,),
    run=run,
    missing=missing,
))
