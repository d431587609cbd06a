"""Open3D's RANSAC on mutual FPFH matches, with its edge-length and distance checkers.

``registration_ransac_based_on_feature_matching`` (Open3D's global-registration pipeline, after
Rusu et al., ICRA 2009): 3 matches per sample, pruned by the edge-length checker (the triangle's
sides agree within 10 %) and the distance checker (every match within the inlier bound at the
candidate pose) before a candidate is scored. It returns one pose.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ...types import Cloud
from ..base import GLOBAL_METHODS, GlobalMethod, Hypothesis, MethodOutput, SearchWindow
from ..features import matched

if TYPE_CHECKING:
    from ...config.schema import ICPConfig

NAME = "ransac"


def run(source: Cloud, target: Cloud, window: SearchWindow, cfg: ICPConfig) -> MethodOutput:
    opts = cfg.global_alignment
    import open3d as o3d

    reg = o3d.pipelines.registration
    feats = matched(source.points, target.points, opts)
    if isinstance(feats, MethodOutput):
        return feats
    details = feats.details()
    bound = opts.noise_bound * feats.voxel
    src, tgt, corr = feats.open3d_inputs()
    res = reg.registration_ransac_based_on_correspondence(
        src, tgt, corr, bound, reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(bound)],
        reg.RANSACConvergenceCriteria(opts.ransac_iterations, opts.ransac_confidence))
    T = np.asarray(res.transformation, dtype=float)
    n_in = len(np.asarray(res.correspondence_set))
    if n_in < 3:
        return MethodOutput((), {**details, "why": "RANSAC found no pose consistent with 3 matches"})
    return MethodOutput((Hypothesis(T, float(n_in)),), {**details, "noise_bound": bound})


GLOBAL_METHODS.register(GlobalMethod(
    name=NAME,
    description="Open3D RANSAC on mutual FPFH matches (edge-length and distance checkers); one pose",
    order=20,
    dims=(3,),
    run=run,
))
