"""Open3D's Fast Global Registration on FPFH features (Zhou, Park, Koltun, ECCV 2016).

A graduated non-convex (Geman-McClure) least-squares on feature matches filtered by reciprocity
and tuple tests, inside Open3D. A baseline in the studies; it returns one pose.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ...types import Cloud
from ..base import GLOBAL_METHODS, GlobalMethod, Hypothesis, MethodOutput, SearchWindow
from ..features import matched

if TYPE_CHECKING:
    from ...config.schema import ICPConfig

NAME = "fgr"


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
    res = reg.registration_fgr_based_on_correspondence(
        src, tgt, corr, reg.FastGlobalRegistrationOption(maximum_correspondence_distance=bound))
    T = np.asarray(res.transformation, dtype=float)
    # FGR's own fitness counts the keypoints with a neighbour within the bound: recount the matches
    moved = feats.source.points[feats.src_idx] @ T[:3, :3].T + T[:3, 3]
    n_in = int(np.sum(np.linalg.norm(moved - feats.target.points[feats.tgt_idx], axis=1) <= bound))
    return MethodOutput((Hypothesis(T, float(n_in)),), {**details, "noise_bound": bound})


GLOBAL_METHODS.register(GlobalMethod(
    name=NAME,
    description="Open3D Fast Global Registration on mutual FPFH matches; one pose",
    order=30,
    dims=(3,),
    run=run,
))
