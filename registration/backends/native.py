"""Our own loop, the ``native`` backend: associate -> weight -> solve -> check, at every pyramid level.

The only backend with every layer: any variant in 2D and 3D, trimming, the normal gate, the mutual
check, projective correspondences, IRLS kernels with a MAD scale annealed from the voxel size, the
Tikhonov term and a prior pose.

Two implementations of one level give the same numbers: the compiled core's ``_core.run_level``
(``src/core/loop.cpp``, when ``registration.compiled.core()`` has it and the matcher has a compiled
counterpart) and the numpy loop below, the reference, which also runs when an inspector needs
every iteration's state (``REGISTRATION_PURE_PYTHON=1`` forces it).
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np

from .. import compiled, lie
from ..correspondences import Matcher, associate, make_matcher
from ..icp import criteria
from ..icp.hooks import IterationState
from ..solvers import VARIANTS, make_pairs
from ..solvers.prior import PosePrior
from ..types import IterationRecord, StopReason
from ..weighting import IRLS, kernel_scale_floor
from . import BACKENDS
from .base import LevelBackend, LevelClouds, LevelOutcome, RunContext

__all__ = ["NativeBackend"]


def _c(a: np.ndarray | None) -> np.ndarray | None:
    """``a`` as the core takes it (``compiled.c_array``), or None."""
    return None if a is None else compiled.c_array(a)


def _pairs_kept(stop: StopReason, sel: np.ndarray | None, tidx: np.ndarray | None
                ) -> tuple[np.ndarray, np.ndarray] | None:
    """The last correspondences, when they are those of the final pose up to a step below the tolerances.

    After a ``STEP_SIZE`` or ``CYCLE`` stop the diagnostics re-score them instead of searching again.
    """
    if stop in (criteria.STEP_SIZE, criteria.CYCLE) and sel is not None and tidx is not None:
        return sel, tidx
    return None


class NativeBackend(LevelBackend):
    """Our numpy loop (the reference every other backend is compared against), or its compiled twin."""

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
        """One level: associate -> weight -> solve -> check, until a criterion stops it.

        Parameters
        ----------
        lc : LevelClouds
            The level's clouds (centred frames) with the features the variant needs.
        T : (d+1, d+1) array
            Centred initial pose of the level (source into target).
        ctx : RunContext
            Configuration, solver, prior, inspector and progress hook.
        first_iteration : int
            Number of the level's first iteration in the whole run (the inspector's and the
            progress hook's numbering).

        Returns
        -------
        LevelOutcome
            The final pose, why the level stopped, its records, and the final pairs after a
            converged step (``pairs``) or the matcher (for the diagnostics' search).
        """
        cfg = ctx.cfg
        if cfg.correspondence == "kdtree" and lc.target_tree is not None:
            matcher: Matcher = lc.target_tree  # preparation's tree of these very points
        else:
            matcher = make_matcher(cfg.correspondence, lc.target, cfg.projective_window, ctx.frame.sensor_origin, cfg)
        floor_start, floor_end = kernel_scale_floor(cfg, lc.level.voxel_size)
        if lc.index > 0:  # later levels start near the solution: no annealing (see kernel_scale_floor)
            floor_start = floor_end
        core = compiled.core()
        core_matcher = getattr(matcher, "core", None) if core is not None else None
        prior_ok = ctx.prior is None or isinstance(ctx.prior, PosePrior)
        if core is not None and core_matcher is not None and ctx.inspector is None and prior_ok:
            return self._run_core(core, core_matcher, matcher, lc, T, ctx, first_iteration, (floor_start, floor_end))
        return self._run_numpy(matcher, lc, T, ctx, first_iteration, (floor_start, floor_end))

    @staticmethod
    def _run_core(core: ModuleType, core_matcher: Any, matcher: Matcher, lc: LevelClouds, T: np.ndarray,
                  ctx: RunContext, first_iteration: int, floors: tuple[float, float]) -> LevelOutcome:
        """The level in one call of the compiled core (``_core.run_level``, the GIL released)."""
        cfg, solver = ctx.cfg, ctx.solver
        src, tgt, level, li = lc.source, lc.target, lc.level, lc.index
        gate = cfg.normal_gate_deg
        thr = cfg.degeneracy_threshold if cfg.remap_degenerate else None
        # exactly weighting.gates.normal_gate's bound
        gate_min = None if gate is None else float(np.cos(np.deg2rad(gate)) - 1e-12)
        tgt_normals = tgt.normals if (solver.needs_normals or gate is not None) else None
        cov = solver.needs_covariances
        prior = ctx.prior
        terms: dict[str, Any] = {}
        if isinstance(prior, PosePrior):
            terms = {"tikhonov": prior.tikhonov, "init_inv": _c(prior.init_inv), "prior_inv": _c(prior.prior_inv),
                     "prior_information": _c(prior.information)}
        dmax = level.max_correspondence_distance
        T_out, stop_value, rows, sel, tidx = core.run_level(
            _c(src.points), _c(src.normals) if gate is not None else None, _c(src.covariances) if cov else None,
            _c(tgt.points), _c(tgt_normals), _c(tgt.covariances) if cov else None, core_matcher, _c(T),
            variant=solver.name, kernel=cfg.kernel, kernel_scale=cfg.kernel_scale,
            floor_start=float(floors[0]), floor_end=float(floors[1]), max_iterations=int(level.max_iterations),
            max_correspondence_distance=None if dmax is None else float(dmax), normal_gate_min=gate_min,
            mutual=bool(cfg.mutual), trim_ratio=-1.0 if cfg.trim_ratio == "auto" else float(cfg.trim_ratio),
            degeneracy_threshold=thr,
            translation_tolerance=criteria.translation_tolerance(cfg), rotation_tolerance=float(cfg.rotation_tolerance),
            cost_tolerance=float(cfg.cost_tolerance), threads=compiled.threads_arg(cfg.threads), level=li,
            first_iteration=first_iteration, progress=ctx.progress, **terms,
        )
        records = [IterationRecord(li, *row) for row in rows]
        stop = StopReason(stop_value)
        return LevelOutcome(T_out, stop, records, len(records), _pairs_kept(stop, sel, tidx), matcher)

    @staticmethod
    def _run_numpy(matcher: Matcher, lc: LevelClouds, T: np.ndarray, ctx: RunContext, first_iteration: int,
                   floors: tuple[float, float]) -> LevelOutcome:
        """The numpy loop: the reference implementation, and the inspector's (per-iteration states)."""
        cfg, solver, add_prior = ctx.cfg, ctx.solver, ctx.prior
        src, tgt, level, li = lc.source, lc.target, lc.level, lc.index
        k = lie.dof(src.dim)
        insp, progress = ctx.inspector, ctx.progress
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
        floor_start, floor_end = floors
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
            if progress is not None:
                progress(li, first_iteration + len(records) - 1, cost, int(sel.size))
            prev_cost, prev_dT = cost, dT
            if reason is not None:
                stop = reason
                break
        return LevelOutcome(T, stop, records, len(records), _pairs_kept(stop, sel, tidx), matcher)


BACKENDS.register(NativeBackend())
