"""small_gicp backend: one pyramid level at a time by ``small_gicp.align`` (small_gicp 1.0.1).

Mapping of our variants
-----------------------
``point_to_point`` -> ``registration_type="ICP"``, ``point_to_plane`` -> ``"PLANE_ICP"``,
``gicp`` -> ``"GICP"``; ``small_gicp.align(target, source, target_tree, init_T, ...)`` on
``small_gicp.PointCloud`` objects built once per level from the prepared, centred points, with
``max_correspondence_distance`` the level's gate (``None``: a gate larger than the clouds),
``max_iterations`` the level's cap, ``num_threads`` ``cfg.threads`` (None: all cores), and
``translation_epsilon`` / ``rotation_epsilon`` our ``translation_tolerance`` /
``rotation_tolerance``. small_gicp minimises with Levenberg-Marquardt and re-searches the
correspondences at every outer iteration.

``ICP`` and ``GICP`` minimise our costs. ``PLANE_ICP`` does not quite: its factor
(``plane_icp_factor.hpp``) minimises ``sum ||n * (q - T p)||^2`` with an *element-wise* product,
which equals the point-to-plane cost ``sum (n . (q - T p))^2`` only for axis-aligned normals and
otherwise also penalises in-plane offsets, so its optimum differs slightly from ours
(docs/measurements.md); the diagnostics at its pose are ours, in the true point-to-plane metric.

Features (``prepare``, called for each level's clouds): small_gicp 1.0.1's Python ``PointCloud``
has no way to take normals or covariances from arrays (its ``normals()`` / ``covs()`` return
copies; only ``estimate_normals`` / ``estimate_covariances`` fill them). So for this backend
small_gicp estimates them, once per level, with our neighbourhood size (the same PCA of the same
k-neighbourhoods; small_gicp regularises covariances to eigenvalues ``(1e-3, 1, 1)`` as we do), and
the copies are read back into our ``Cloud`` for the diagnostics. The ``PointCloud`` objects, the
target ``KdTree`` (and, for VGICP, the target's ``GaussianVoxelMap``) are kept as the clouds'
handles: ``run_level`` aligns with them and the diagnostics reuse the target tree, so nothing is
estimated or built twice. (With ``min_linearity > 0`` our own normals and thinning are used, and
``run_level`` builds its own objects.)

VGICP: with ``vgicp_resolution`` set (variant ``gicp`` only), the target is a
``GaussianVoxelMap`` of that cell size built from the target's points and covariances, and the
source is aligned to it (Koide et al., *Voxelized GICP for fast and accurate 3D point cloud
registration*, ICRA 2021); ``max_correspondence_distance`` is passed but VGICP's correspondences
are voxel look-ups.

Not supported (``RegistrationError`` naming the option, unless neutral): robust kernels
(``small_gicp.align`` exposes none), mutual check, normal gate, trimming, the Tikhonov prior,
projective association, 2D clouds.

Stopping
--------
small_gicp reports ``converged`` (its increment fell below the epsilons), and ``iterations``, the
0-based index of the last iteration, so ``iterations + 1`` were run. We map: fewer than 6
inliers -> ``TOO_FEW``; converged -> ``STEP_SIZE``; not converged after ``max_iterations``
iterations -> ``MAX_ITERATIONS``; not converged earlier -> ``COST_CHANGE``: the only other exit of
small_gicp's Levenberg-Marquardt loop is ten damped solves in a row that could not lower the error
of the current correspondences, i.e. the cost is at its minimum (this is what happens on
noise-free data once the increment is at rounding level). A non-finite pose is never returned: the
input pose comes back with ``BACKEND_NAN``. small_gicp returns no correspondences. After a
converged ``ICP`` / ``GICP`` / VGICP run the diagnostics use its own final Gauss-Newton system
instead (``our_system``: the same Hessian, inlier count and sum of squares as ours, no search);
otherwise (``PLANE_ICP``, whose cost is not ours, or a run that did not converge) they search
once, in the level's target tree (``LevelOutcome.matcher``). For VGICP that system is VGICP's own
cost (voxel Gaussians), which is the metric it minimised.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

import numpy as np

from ..correspondences.kdtree import KDTreeMatcher
from ..icp import criteria
from ..preprocess import FeatureNeeds, features, neighbours, plane_covariances
from ..types import Cloud, StopReason
from . import BACKENDS
from .base import GaussNewtonSystem, LevelBackend, LevelClouds, LevelOutcome, PreparedCloud, Role, RunContext
from .common import check_options, finite_gate

if TYPE_CHECKING:
    from ..config.schema import ICPConfig
    from ..icp.multiscale import Level

__all__ = ["SmallGICPBackend", "our_system"]

_TYPES = {"point_to_point": "ICP", "point_to_plane": "PLANE_ICP", "gicp": "GICP"}


def _sg() -> Any:
    import small_gicp  # imported on first use

    return small_gicp


def _threads(cfg: ICPConfig) -> int:
    return int(cfg.threads or os.cpu_count() or 1)


def _objects(points: np.ndarray, cfg: ICPConfig, k: int, want_normals: bool, want_cov: bool,
             is_target: bool) -> dict[str, Any]:
    """One cloud's small_gicp objects: ``PointCloud`` with its normals / covariances estimated from
    ``k`` neighbours (small_gicp cannot take ours), and for the target its ``KdTree`` and, for
    VGICP, its ``GaussianVoxelMap``."""
    sg = _sg()
    n = _threads(cfg)
    pc = sg.PointCloud(points)  # copies into small_gicp's own (N, 4) storage
    tree = sg.KdTree(pc, n) if (is_target or want_cov) else None
    if want_cov:
        sg.estimate_normals_covariances(pc, tree, k, n)  # one PCA per point fills both
    elif want_normals:
        sg.estimate_normals(pc, tree, k, n)
    voxelmap = None
    if is_target and want_cov and cfg.vgicp_resolution is not None:
        voxelmap = sg.GaussianVoxelMap(cfg.vgicp_resolution)
        voxelmap.insert(pc)
    return {"pc": pc, "tree": tree if is_target else None, "voxelmap": voxelmap}


def _own_handles(cfg: ICPConfig, source: Cloud, target: Cloud, level: Level) -> tuple[dict[str, Any], dict[str, Any]]:
    """small_gicp objects built here, for levels prepared without them (min_linearity, strides)."""
    k = neighbours(cfg, 3, level.voxel_size is not None)
    typ = _TYPES[cfg.variant]
    gicp = typ == "GICP"
    return (_objects(source.points, cfg, k, False, gicp, False),
            _objects(target.points, cfg, k, typ == "PLANE_ICP", gicp, True))


def _stop(res: Any, n_iter: int, max_iterations: int) -> StopReason:
    """Our stop reason for small_gicp's result (see "Stopping" in the module docstring)."""
    if res.num_inliers < 6:
        return criteria.TOO_FEW
    if res.converged:
        return criteria.STEP_SIZE
    if n_iter >= max_iterations:
        return criteria.MAX_ITERATIONS
    return criteria.COST_CHANGE


class SmallGICPBackend(LevelBackend):
    """One pyramid level at a time by ``small_gicp.align``, on small_gicp's own features and trees."""

    name = "small_gicp"
    description = "small_gicp's align (ICP, PLANE_ICP, GICP; VGICP with vgicp_resolution), level by level"
    order = 3
    dims = (3,)
    variants = tuple(_TYPES)
    # small_gicp has no robust kernel, so the gate is its only outlier rejection (docs/measurements.md):
    # point-to-plane gets 2 voxels (at 0.25 m voxels with a 1 m gate it ended at the least-squares
    # optimum, 1.9 cm / 0.91 deg off the LiDAR pair's reference; with 0.5 m, 1.5 cm / 0.25 deg)
    recommended = {
        "point_to_point": {"kernel": "none"},
        "point_to_plane": {"kernel": "none", "gate_voxels": 2.0},
        "gicp": {"kernel": "none"},
    }

    def check(self, cfg: ICPConfig, dim: int) -> None:
        check_options(self, cfg, dim, (), why=": small_gicp.align has no robust kernel")

    def prepare(self, cloud: Cloud, role: Role, needs: FeatureNeeds, cfg: ICPConfig) -> PreparedCloud:
        """Normals / covariances of one level's cloud estimated by small_gicp, and its small_gicp objects.

        Returns
        -------
        PreparedCloud
            ``cloud`` with the normals ``(N, 3)`` / covariances ``(N, 3, 3)`` read back from small_gicp,
            and as handle ``{"pc": PointCloud, "tree": KdTree or None, "voxelmap": GaussianVoxelMap or
            None}`` (None when our own features are needed: ``min_linearity > 0``, or 2D).
        """
        if cloud.dim != 3 or cfg.min_linearity > 0.0:
            return PreparedCloud(features(cloud, needs, cfg))
        k = neighbours(cfg, 3, needs.voxelised)
        handle = _objects(cloud.points, cfg, k, needs.normals, needs.covariances, role == "target")
        changes = {}
        if needs.normals or needs.covariances:
            normals = handle["pc"].normals()[:, :3]
            if needs.covariances and cloud.covariances is None:
                # small_gicp's covariance is V diag(1e-3, 1, 1) V^T, i.e. exactly plane_covariances(normal)
                # (reading ``covs()`` back would cost a Python list of N arrays)
                changes["covariances"] = plane_covariances(normals)
            if needs.normals and cloud.normals is None:
                changes["normals"] = np.ascontiguousarray(normals)
        return PreparedCloud(cloud.with_(**changes) if changes else cloud, handle)

    def run_level(self, lc: LevelClouds, T: np.ndarray, ctx: RunContext, first_iteration: int) -> LevelOutcome:
        """Run one pyramid level with ``small_gicp.align``.

        Returns
        -------
        LevelOutcome
            Final centred pose, ``stop_reason`` (see the module docstring), ``iterations`` as run,
            no per-iteration records, no pairs, the target tree as ``matcher``, and small_gicp's
            own Gauss-Newton system after a converged ICP / GICP / VGICP run.
        """
        cfg, source, target, level = ctx.cfg, lc.source, lc.target, lc.level
        n = _threads(cfg)
        T = np.asarray(T, dtype=np.float64)
        typ = _TYPES[cfg.variant]
        hs, ht = lc.source_handle, lc.target_handle
        if hs is None or ht is None:
            hs, ht = _own_handles(cfg, source, target, level)
        opts = dict(
            init_T_target_source=T,
            max_correspondence_distance=finite_gate(level.max_correspondence_distance, source.points, target.points,
                                                    T),
            num_threads=n,
            max_iterations=level.max_iterations,
            rotation_epsilon=cfg.rotation_tolerance,
            translation_epsilon=criteria.translation_tolerance(cfg),
        )
        if ht.get("voxelmap") is not None:
            res = _sg().align(ht["voxelmap"], hs["pc"], **opts)
        else:
            res = _sg().align(ht["pc"], hs["pc"], ht["tree"], registration_type=typ, **opts)
        matcher = KDTreeMatcher.from_small_gicp(ht["tree"], len(target), cfg.threads)
        T_new = np.asarray(res.T_target_source)
        n_iter = int(res.iterations) + 1
        if not np.all(np.isfinite(T_new)):
            return LevelOutcome(T, criteria.BACKEND_NAN, [], n_iter, None, matcher)
        stop = _stop(res, n_iter, level.max_iterations)
        system = None
        if stop == criteria.STEP_SIZE and typ != "PLANE_ICP":
            system = our_system(np.asarray(res.H), T_new, float(res.error), int(res.num_inliers))
        return LevelOutcome(T_new, stop, [], n_iter, None, matcher, system=system)


def our_system(H_sg: np.ndarray, T: np.ndarray, error: float, n_inliers: int) -> GaussNewtonSystem:
    """small_gicp's final Gauss-Newton system in our coordinates, for ``LevelOutcome.system``.

    small_gicp perturbs on the right, ``T exp(delta)`` with ``delta = (omega, v)``; our Hessian is
    for a left perturbation ``exp(xi) T`` with ``xi = (v, omega)``. Since
    ``exp(xi) T = T exp(Ad(T^-1) xi)``, ``delta = P Ad(T^-1) xi`` (``P`` swaps the blocks) and
    ``H_ours = M^T H_sg M`` with ``M = P Ad(T^-1)``. small_gicp's ``error`` is half the sum of
    squared residuals. (Checked against our own diagnostics in ``tests/test_backends.py``.)

    Parameters
    ----------
    H_sg : (6, 6) array
        ``RegistrationResult.H`` at the last linearisation of a converged run (the final pose up to
        a step below the tolerances).
    T : (4, 4) array
        The final centred pose ``T_target_source``.
    error : float
        ``RegistrationResult.error`` (half the sum of squared residuals, units squared).
    n_inliers : int
        ``RegistrationResult.num_inliers``.

    Returns
    -------
    GaussNewtonSystem
    """
    Ti = np.linalg.inv(T)
    R, p = Ti[:3, :3], Ti[:3, 3]
    px = np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])
    M = np.zeros((6, 6))
    M[:3, 3:] = R  # omega_R = R omega_L      (R, p: of T^-1)
    M[3:, :3] = R  # v_R = R v_L + [p]x R omega_L
    M[3:, 3:] = px @ R
    H = M.T @ H_sg @ M
    return GaussNewtonSystem(0.5 * (H + H.T), 2.0 * error, n_inliers)


BACKENDS.register(SmallGICPBackend())
