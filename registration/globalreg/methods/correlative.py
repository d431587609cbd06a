"""Ours, 2D: correlative scan matching by exhaustive branch and bound over (x, y, theta)
(Olson, *Real-time correlative scan matching*, ICRA 2009; Hess et al., *Real-time loop closure
in 2D LIDAR SLAM*, ICRA 2016; the search is ``registration.globalreg.correlative``).

Within the window it returns the best-scoring pose of the whole lattice (not a sample), and every
distinct pose scoring close to it: a symmetric room shows its several answers. Where the target's
sensor origin is known (``verify.sensor_origin``) the candidates are rescored with a free-space
penalty, and the hypothesis score is the mean likelihood minus the share of source points in the
target's observed free space. The whole space
(``init="global"``) is the target's bounding box for the source's sensor origin, any heading.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ... import lie
from ...types import Cloud
from ..base import GLOBAL_METHODS, GlobalMethod, Hypothesis, MethodOutput, SearchWindow

if TYPE_CHECKING:
    from ...config.schema import ICPConfig

NAME = "correlative"
#: the search returns this many times ``global_alignment.hypotheses`` candidates for the free-space rescoring
CANDIDATES = 3


def grid_resolution(target: np.ndarray) -> float:
    """The target's median point spacing (m, ``quality.verify.base.median_spacing``); 5 cm when it is 0."""
    from ...quality.verify.base import median_spacing  # not at import: the registry loads this module early

    spacing = median_spacing(target)
    return spacing if spacing > 0 else 0.05


def run(source: Cloud, target: Cloud, window: SearchWindow, cfg: ICPConfig) -> MethodOutput:
    opts = cfg.global_alignment
    from ..correlative import correlative_search

    res = opts.resolution if opts.resolution is not None else grid_resolution(target.points)
    center, half = window.center, window.max_translation
    if half is None:
        # the whole space: the source's sensor origin anywhere over the target's bounding box
        lo, hi = target.points.min(axis=0), target.points.max(axis=0)
        center = np.eye(3)
        center[:2, 2] = 0.5 * (lo + hi)
        half = float(0.5 * np.max(hi - lo)) + res
    search = correlative_search(
        source.points, target.points, center, max_translation=half,
        max_rotation=float(np.radians(window.max_rotation_deg)), resolution=res,
        max_hypotheses=CANDIDATES * opts.hypotheses, keep=opts.min_relative_score,
        separation=(opts.separation * res, float(np.radians(opts.separation_deg))))
    details = {"resolution": search.resolution, "angular_step_deg": float(np.degrees(search.angular_step)),
               "lattice_poses": int(search.n_poses), "evaluated": int(search.n_evaluated), "levels": search.levels}
    hyps = [Hypothesis(m.T, float(m.score)) for m in search.matches]
    from ...quality.diagnostics import sensor_origin

    origin = sensor_origin(cfg, 2)
    if origin is not None and hyps:
        hyps = _with_free_space(hyps, source, target, origin, res, cfg.verify.free_space_margin * res)
    return MethodOutput(tuple(hyps[:opts.hypotheses]), details)


def _with_free_space(hyps: list[Hypothesis], source: Cloud, target: Cloud, origin: np.ndarray, res: float,
                     margin: float) -> list[Hypothesis]:
    """The hypotheses rescored as likelihood minus the share of source points in the target's
    observed free space, best first.

    The likelihood alone rewards a pose that lays the scan over many target points even when it
    puts others through walls the target saw through (a turn in place in a room: the scan's
    walls onto parallel walls). A probability grid with misses (Hess et al. 2016) penalises that;
    here the penalty is the verification's free-space test at the hypothesis, applied to the
    search's candidates (the search itself stays exhaustive for the likelihood).
    """
    from ...quality.verify.signals.free_space import FreeSpaceImage

    image = FreeSpaceImage(target, origin, res)  # the target's side once, for every candidate
    out = []
    for h in hyps:
        counted = image.count(lie.transform_points(h.T, source.points), margin)
        share = counted[0] / len(source) if isinstance(counted, tuple) else 0.0
        out.append(Hypothesis(h.T, h.score - share))
    return sorted(out, key=lambda h: -h.score)


GLOBAL_METHODS.register(GlobalMethod(
    name=NAME,
    description="ours: correlative scan matching, exhaustive multi-resolution branch and bound over "
                "x, y, heading; several hypotheses",
    order=5,
    dims=(2,),
    run=run,
))
