"""Ours, TEASER++-style: mutual FPFH matches -> maximum-clique inlier selection -> GNC-TLS rotation ->
TLS translation (Yang, Shi, Carlone, *TEASER: Fast and Certifiable Point Cloud Registration*,
T-RO 2020; the solver is ``registration.globalreg.clique``).

Scale is known (rigid scans), so only the rotation and translation are decoupled. Several cliques
give several hypotheses (symmetric scenes), ranked by the matches consistent with each pose.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ...types import Cloud
from ..base import GLOBAL_METHODS, GlobalMethod, Hypothesis, MethodOutput, SearchWindow
from ..features import matched

if TYPE_CHECKING:
    from ...config.schema import ICPConfig

NAME = "tls"
#: distinct cliques looked for (each further one is a search on the matches the others leave)
MAX_CLIQUES = 3


def run(source: Cloud, target: Cloud, window: SearchWindow, cfg: ICPConfig) -> MethodOutput:
    opts = cfg.global_alignment
    from ..clique import tls_register

    feats = matched(source.points, target.points, opts)
    if isinstance(feats, MethodOutput):
        return feats
    details = feats.details()
    bound = opts.noise_bound * feats.voxel
    sol = tls_register(feats.source.points[feats.src_idx], feats.target.points[feats.tgt_idx], bound,
                       max_hypotheses=min(opts.hypotheses, MAX_CLIQUES))
    details.update(noise_bound=bound, edges=sol.n_edges, max_clique_proven=sol.max_clique_proven,
                   cliques=[h.clique_size for h in sol.hypotheses])
    if not sol.hypotheses:
        return MethodOutput((), {**details, "why": "no 3 feature matches agree with one rigid motion"})
    return MethodOutput(tuple(Hypothesis(h.T, float(h.n_inliers)) for h in sol.hypotheses), details)


GLOBAL_METHODS.register(GlobalMethod(
    name=NAME,
    description="ours: mutual FPFH matches, maximum-clique inlier selection, GNC-TLS rotation and "
                "TLS translation (TEASER++-style); several hypotheses",
    order=10,
    dims=(3,),
    run=run,
))
