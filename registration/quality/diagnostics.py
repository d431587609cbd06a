"""Diagnostics of a pose: inliers, RMSE, the Gauss-Newton Hessian, its degeneracy, the covariance, the verdict.

``diagnose_level`` computes them on one pyramid level's prepared clouds (the finest, on which the
registration ended) at a centred pose, for every backend alike: from the correspondences the
backend handed back (re-scored at the pose), from the library's own Gauss-Newton system, or from
one fresh association. ``registration.diagnose`` (``ICP.diagnose``) runs the same preparation as
a registration first, so any pose -- another library's, a pose-graph edge's, a guess -- gets
exactly the figures our loop would report at its own final pose.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import lie
from ..correspondences import make_matcher
from ..correspondences.associate import associate
from ..correspondences.kdtree import KDTreeMatcher
from ..icp import criteria
from ..scene.resolution import Resolution, resolution_model, sensor_origin
from ..solvers import Truncation, make_pairs, solve_increment
from ..solvers.base import rotation_scales
from ..types import Cloud, StopReason
from ..weighting import IRLS, kernel_scale_floor
from .covariance import covariance_from_hessian
from .degeneracy import Degeneracy, analyse_degeneracy
from .gates import evaluate_gates
from .verify import VerifyContext, combine, run_signals
from .verify.base import median_spacing

if TYPE_CHECKING:
    from ..backends.base import GaussNewtonSystem, LevelOutcome
    from ..config.schema import ICPConfig
    from ..icp.multiscale import Level
    from ..preprocess import CentredFrame
    from ..scene.distances import SceneReport
    from ..solvers import Solver

__all__ = ["Rerun", "diagnose_level", "scene_resolution", "sensor_origin"]


@dataclass(frozen=True, eq=False)
class _Measure:
    """The statistics of one set of pairs at the pose."""

    n_inliers: int
    rmse: float
    H: np.ndarray
    degeneracy: Degeneracy
    covariance: np.ndarray
    sigma2: float
    fixed_point: StopReason | None = None
    #: eigenvalues and eigenvectors of ``H`` (the degeneracy may come from another matrix)
    eig: tuple[np.ndarray, np.ndarray] | None = None


@dataclass(frozen=True)
class Rerun:
    """What the thorough verification signals may run (``VerifyContext.rerun`` / ``swap``)."""

    rerun: Callable[[np.ndarray], LevelOutcome] | None = None
    swap: Callable[[np.ndarray], tuple[np.ndarray, bool]] | None = None
    #: a better alignment the restarts find becomes the result (registrations) or fails the pose (diagnose)
    adopt: bool = False


def diagnose_level(
    source: Cloud, target: Cloud, level: Level, T: np.ndarray, cfg: ICPConfig, solver: Solver,
    frame: CentredFrame, evidence: LevelOutcome | None = None, T_init: np.ndarray | None = None,
    reruns: Rerun | None = None, scene: SceneReport | None = None,
    trees: tuple[KDTreeMatcher | None, KDTreeMatcher | None] = (None, None),
) -> tuple[dict[str, Any], StopReason | None, LevelOutcome | None]:
    """Our diagnostics at the centred pose ``T`` on one level's prepared, centred clouds.

    Parameters
    ----------
    source, target : Cloud
        The level's clouds (centred frames) with the features the variant needs.
    level : Level
        The level (its distance gate and voxel size: the kernel-scale floor).
    T : (d+1, d+1) array
        Centred pose ``T_target_source`` to diagnose.
    cfg : ICPConfig
        Variant, gates, kernel, degeneracy threshold and quality gates.
    solver : Solver
        The variant's solver (residuals and Hessian of the minimised metric).
    frame : CentredFrame
        The centroids (the pose is reported in the original frames).
    evidence : LevelOutcome, optional
        What a backend handed back for this pose: its system (used as is), its final pairs
        (re-scored at ``T``), its matcher (searched once), or nothing (a fresh association).
    T_init : (d+1, d+1) array, optional
        The initial guess (original frames), for the jump gates; default: the pose itself.
    reruns : Rerun, optional
        Registrations the thorough verification may run (restarts, swap); without them those
        signals say they were skipped.
    scene : SceneReport, optional
        The clouds' profiles: the verification's resolution model (``resolution_model``); without
        it, the level's voxel or the target's median spacing.
    trees : (KDTreeMatcher or None, KDTreeMatcher or None)
        Kd-trees of exactly the source's and the target's points, when preparation built them
        (``LevelClouds.source_tree`` / ``target_tree``): searched instead of new ones.

    Returns
    -------
    dict
        The fields of ``Diagnostics`` (keyword arguments of ``Diagnostics`` and ``Result``).
    StopReason or None
        When the evidence asked for a fixed-point test (``LevelOutcome.fixed_point_test``): whether
        one more Gauss-Newton step at the pose is below the tolerances (``STEP_SIZE``) or not
        (``BACKEND``); None otherwise.
    LevelOutcome or None
        A better alignment the restarts found (the caller takes it and diagnoses it), or None.
    """
    T_final = frame.original(T)
    tree = _target_tree(target, cfg, evidence, trees[1])
    # a library's own system is the metric's Hessian: where the scene's constraint is read from
    # another one (point-to-point: ``Solver.geometry_hessian``), the pairs are searched instead
    if evidence is not None and evidence.system is not None and not solver.scene_from_normals:
        m = _from_system(evidence.system, source, T, cfg)
    else:
        m = _from_pairs(source, target, level, T, cfg, solver, frame, evidence, tree)
    deg = m.degeneracy
    fitness = m.n_inliers / max(len(source), 1)
    gates = evaluate_gates(
        cfg.quality,
        n_inliers=m.n_inliers,
        fitness=fitness,
        rmse=m.rmse,
        condition_number=deg.condition_number,
        degenerate_directions=deg.degenerate_directions,
        T_init=T_final if T_init is None else T_init,
        T_final=T_final,
    )
    sensor = _sensor_origin(cfg, frame, source.dim)
    if scene is None:
        res = Resolution(scene_resolution(target, level, tree))
    else:
        res = resolution_model(cfg, level, scene.target, sensor)
    resolution = res.base
    ctx = None
    if cfg.verify.mode != "off":
        why = scene.setting("verify.sensor_origin") if scene is not None else None
        ctx = _verify_context(source, target, level, T, cfg, sensor, tree(), res, T_final, reruns, trees[0],
                              "" if why is None else why.rule)
    checks = () if ctx is None else run_signals(ctx, cfg.verify.mode)
    verdict = combine(gates, checks)
    fields = dict(
        T_target_source=T_final,
        n_inliers=m.n_inliers,
        fitness=fitness,
        inlier_rmse=m.rmse,
        hessian=m.H,
        linearization_point=frame.target_centroid,
        eigenvalues=deg.eigenvalues if m.eig is None else m.eig[0],
        eigenvectors=deg.eigenvectors if m.eig is None else m.eig[1],
        condition_number=deg.condition_number,
        rotation_scale=deg.rotation_scale,
        degenerate_directions=deg.degenerate_directions,
        covariance=m.covariance,
        sigma2=m.sigma2,
        quality=verdict,
        n_source=len(source),
        n_target=len(target),
        resolution=resolution,
        verification=checks,
    )
    return fields, m.fixed_point, None if ctx is None else ctx.better()


def _target_tree(target: Cloud, cfg: ICPConfig, evidence: LevelOutcome | None,
                 prepared: KDTreeMatcher | None = None) -> Callable[[], KDTreeMatcher]:
    """``() -> KDTreeMatcher`` of the target, built on first use: the backend's own when it is one,
    else preparation's (``prepared``).

    One tree serves the verification, the resolution and (kd-tree correspondences, no evidence
    from the backend) the association; nothing builds it when none of them needs it.
    """
    held: list[KDTreeMatcher] = []
    if evidence is not None and isinstance(evidence.matcher, KDTreeMatcher):
        held.append(evidence.matcher)
    elif prepared is not None:
        held.append(prepared)

    def tree() -> KDTreeMatcher:
        if not held:
            held.append(KDTreeMatcher(target.points, cfg.threads))
        return held[0]

    return tree


def scene_resolution(target: Cloud, level: Level, tree: Callable[[], KDTreeMatcher]) -> float:
    """The scene's length scale (m): the level's voxel size, else the target's median point spacing.

    The spacing is the median nearest-neighbour distance of up to ``verify.base.SAMPLE`` target
    points (an even stride through the cloud) to the rest of the target (``tree()`` indexes it).
    """
    if level.voxel_size:
        return float(level.voxel_size)
    if len(target) < 2:
        return 1.0
    spacing = median_spacing(target.points, tree())
    return spacing if spacing > 0.0 else 1.0


def _sensor_origin(cfg: ICPConfig, frame: CentredFrame, d: int) -> np.ndarray | None:
    """The target sensor's origin in the centred target frame, or None."""
    o = sensor_origin(cfg, d)
    return None if o is None else o - frame.target_centroid


def _verify_context(source: Cloud, target: Cloud, level: Level, T: np.ndarray, cfg: ICPConfig,
                    sensor: np.ndarray | None, matcher: KDTreeMatcher, resolution: Resolution, T_final: np.ndarray,
                    reruns: Rerun | None, source_tree: KDTreeMatcher | None, sensor_why: str = "") -> VerifyContext:
    """What the verification signals read at the pose (``matcher``: the kd-tree of the target;
    ``source_tree``: the source's, when preparation built it)."""
    gate = level.max_correspondence_distance
    return VerifyContext(source=source, target=target, T=T, cfg=cfg, resolution=resolution.base,
                         resolution_of=resolution.of, source_matcher=source_tree, sensor_why=sensor_why,
                         gate=float("inf") if gate is None else float(gate), sensor_origin=sensor,
                         matcher=matcher, T_original=T_final,
                         rerun=None if reruns is None else reruns.rerun,
                         swap=None if reruns is None else reruns.swap,
                         adopt=reruns is not None and reruns.adopt)


def _from_pairs(source: Cloud, target: Cloud, level: Level, T: np.ndarray, cfg: ICPConfig, solver: Solver,
                frame: CentredFrame, evidence: LevelOutcome | None,
                tree: Callable[[], KDTreeMatcher]) -> _Measure:
    """From the backend's final pairs re-scored at ``T``, or one association (the backend's matcher,
    ``tree()`` for kd-tree correspondences, or a new projective one)."""
    d = source.dim
    k = lie.dof(d)
    if evidence is not None and evidence.pairs is not None:
        sel, tidx = evidence.pairs
        src_t = source.points @ T[:d, :d].T + T[:d, d]
    else:
        matcher = None if evidence is None else evidence.matcher
        if matcher is None:
            matcher = tree() if cfg.correspondence == "kdtree" else make_matcher(
                cfg.correspondence, target, cfg.projective_window, frame.sensor_origin, cfg)
        src_t, sel, tidx = associate(matcher, source, target, T, level.max_correspondence_distance, cfg)
    if sel.size < 1:
        H = np.zeros((k, k))
        deg = analyse_degeneracy(H, 1.0, cfg.degeneracy_threshold)
        return _Measure(0, float("inf"), H, deg, np.full((k, k), np.inf), float("inf"))
    pairs = make_pairs(solver, source, target, src_t, sel, tidx, T)
    r = solver.residuals(pairs)
    w, _ = IRLS(cfg.kernel, cfg.kernel_scale)(r, kernel_scale_floor(cfg, level.voxel_size)[1])
    inl = w > 0
    H, g = solver.linearize(pairs, w, r)
    fixed = None
    if evidence is not None and evidence.fixed_point_test:
        thr = cfg.degeneracy_threshold if cfg.remap_degenerate else None
        fixed = criteria.fixed_point(solve_increment(H, g, None, Truncation.for_pairs(thr, pairs.src)), cfg)
    n_in = int(inl.sum())
    rmse = float(np.sqrt(np.mean(r[inl] ** 2))) if n_in else float("inf")
    L = rotation_scales(pairs.src[inl]) if n_in else 1.0
    # point-to-point: what the scene constrains is read from the point-to-plane Hessian of the same
    # pairs (its own never looks weak); the covariance follows the same matrix
    H_scene = solver.geometry_hessian(pairs, w)
    H_scene = H if H_scene is None else H_scene
    deg = analyse_degeneracy(H_scene, L, cfg.degeneracy_threshold)
    cov, sigma2 = covariance_from_hessian(H_scene, r, w, deg)
    eig = None if H_scene is H else np.linalg.eigh(H)
    return _Measure(n_in, rmse, H, deg, cov, sigma2, fixed, eig)


def _from_system(system: GaussNewtonSystem, source: Cloud, T: np.ndarray, cfg: ICPConfig) -> _Measure:
    """From a library's own Gauss-Newton system (``LevelOutcome.system``), no search.

    ``rotation_scale`` then comes from *all* the level's aligned source points (the inliers are
    not known); ``Result.rotation_scale`` says so.
    """
    k = lie.dof(source.dim)
    H = np.asarray(system.H, dtype=float)
    n_in = int(system.n_inliers)
    sse = float(system.sse)
    rmse = float(np.sqrt(sse / n_in)) if n_in else float("inf")
    d = source.dim
    src_t = source.points @ T[:d, :d].T + T[:d, d]
    L = rotation_scales(src_t)
    deg = analyse_degeneracy(H, L, cfg.degeneracy_threshold)
    cov, sigma2 = covariance_from_hessian(H, None, None, deg,
                                          sigma2=sse / max(n_in - k, 1.0))
    return _Measure(n_in, rmse, H, deg, cov, sigma2)
