"""Our own loop, the ``native`` backend: associate -> weight -> solve -> check, at every pyramid level.

The only backend with every layer: any variant in 2D and 3D, trimming, the normal gate, the mutual
check, projective correspondences, IRLS kernels with a MAD scale annealed from the voxel size, the
Tikhonov term and a prior pose.
"""

from __future__ import annotations

import numpy as np

from .. import lie
from ..correspondences import associate, make_matcher
from ..icp import criteria
from ..icp.hooks import IterationState
from ..solvers import VARIANTS, make_pairs
from ..types import IterationRecord
from ..weighting import IRLS, kernel_scale_floor
from . import BACKENDS
from .base import LevelBackend, LevelClouds, LevelOutcome, RunContext

__all__ = ["NativeBackend"]


class NativeBackend(LevelBackend):
    """Our numpy loop (the reference every other backend is compared against)."""

    name = "native"
    description = "our own loop: every variant, gate, kernel and prior, 2D and 3D"
    order = 0
    dims = (2, 3)
    supports_prior = True
    # one BLAS thread inside our loop on large clouds (see registration._threads)
    single_blas_thread_from = 20000

    @property
    def variants(self) -> tuple[str, ...]:  # type: ignore[override]
        return VARIANTS.names()

    def run_level(self, lc: LevelClouds, T: np.ndarray, ctx: RunContext, first_iteration: int) -> LevelOutcome:
        """One level: associate -> weight -> solve -> check, until a criterion stops it."""
        cfg, solver, add_prior = ctx.cfg, ctx.solver, ctx.prior
        src, tgt, level, li = lc.source, lc.target, lc.level, lc.index
        matcher = make_matcher(cfg.correspondence, tgt, cfg.projective_window, ctx.frame.sensor_origin, cfg)
        k = lie.dof(src.dim)
        insp = ctx.inspector
        dmax = level.max_correspondence_distance
        records: list[IterationRecord] = []
        prev_cost = np.inf
        prev_dT = None
        stop = criteria.MAX_ITERATIONS
        sel: np.ndarray | None = None
        tidx: np.ndarray | None = None
        packed = None
        if solver.needs_normals and not solver.needs_covariances and tgt.normals is not None:
            packed = np.hstack([tgt.points, tgt.normals])  # one gather per iteration instead of two
        weigh = IRLS(cfg.kernel, cfg.kernel_scale)
        thr = cfg.degeneracy_threshold if cfg.remap_degenerate else None
        floor_start, floor_end = kernel_scale_floor(cfg, level.voxel_size)
        if li > 0:  # later levels start near the solution: no annealing (see kernel_scale_floor)
            floor_start = floor_end
        for _ in range(level.max_iterations):
            # associate (distance gate inside the search; normal gate, mutual check, trimming)
            src_t, sel, tidx = associate(matcher, src, tgt, T, dmax, cfg)
            if sel.size < k:
                stop = criteria.TOO_FEW
                break
            pairs = make_pairs(solver, src, tgt, src_t, sel, tidx, T, packed)
            # weight (IRLS kernel; gates and trimming already removed the zero-weight pairs)
            r = solver.residuals(pairs)
            w, scale = weigh(r, max(floor_end, floor_start * 0.5 ** len(records)))
            wsum = float(w.sum())
            if wsum <= 0.0:
                stop = criteria.TOO_FEW
                break
            cost = float(w @ (r * r)) / wsum
            # solve
            prior = None if add_prior is None else (lambda H, g, _T=T: add_prior(H, g, _T))
            dT = solver.step(pairs, w, prior, r, thr)
            if dT is None:
                stop = criteria.SINGULAR
                break
            T = dT @ T
            # check
            reason, st, sr = criteria.check(dT, prev_dT, cost, prev_cost, cfg)
            records.append(IterationRecord(li, cost, int(sel.size), st, sr, scale))
            if insp is not None:
                insp.on_iteration(IterationState(li, first_iteration + len(records) - 1, ctx.frame.original(T),
                                                 sel, tidx, w, r, cost, scale, st, sr))
            prev_cost, prev_dT = cost, dT
            if reason is not None:
                stop = reason
                break
        # after a step below the tolerances the last correspondences are those of the final pose
        # up to that step: the diagnostics re-score them instead of searching again
        pairs_kept = (sel, tidx) if (stop in (criteria.STEP_SIZE, criteria.CYCLE) and sel is not None
                                     and tidx is not None) else None
        return LevelOutcome(T, stop, records, len(records), pairs_kept, matcher)


BACKENDS.register(NativeBackend())
