"""small_gicp backend: one pyramid level run by ``small_gicp.align`` (small_gicp 1.0.1).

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

``ICP`` and ``GICP`` minimise our costs (GICP reaches our loop's pose to 1e-16 on the same
covariances). ``PLANE_ICP`` does not quite: its factor (``plane_icp_factor.hpp``) minimises
``sum ||n * (q - T p)||^2`` with an *element-wise* product, which equals the point-to-plane cost
``sum (n . (q - T p))^2`` only for axis-aligned normals and otherwise also penalises in-plane
offsets. Its optimum differs from ours (3.6e-5 m on the tests' room corner with one oblique
panel, 6.5 mm / 0.09 deg on the lidar pair at 0.25 m voxels, both without a kernel); the
diagnostics at its pose are ours, in the true point-to-plane metric.

Features: small_gicp 1.0.1's Python ``PointCloud`` has no way to take normals or covariances
from arrays (its ``normals()`` / ``covs()`` return copies; only ``estimate_normals`` /
``estimate_covariances`` fill them). They are therefore estimated by small_gicp from the same
points with our ``normal_k`` neighbours: the same PCA of the same k-neighbourhoods, and
small_gicp regularises covariances to eigenvalues ``(1e-3, 1, 1)`` as we do. On the lidar pair
they agree with ours to 4e-8 (covariances) and 1e-15 (normal directions). Our own normals and
covariances are still used for the diagnostics the loop computes at the final pose. (Where the
target was thinned by ``min_linearity`` the neighbourhoods are those of the thinned cloud.)

Not supported (``RegistrationError`` naming the option, unless neutral): robust kernels
(``small_gicp.align`` exposes none), mutual check, normal gate, trimming, the Tikhonov prior,
projective association, 2D clouds. VGICP is not offered: it ignores the correspondence distance
and needs its own voxel resolution, which ``ICPConfig`` has no field for.

Stopping
--------
small_gicp reports ``converged`` (its increment fell below the epsilons), and ``iterations``, the
0-based index of the last iteration, so ``iterations + 1`` were run. We map: fewer than 6
inliers -> ``"too_few_correspondences"``; converged -> ``"step_size"``; not converged after
``max_iterations`` iterations -> ``"max_iterations"``; not converged earlier ->
``"cost_change"``: the only other exit of small_gicp's Levenberg-Marquardt loop is ten damped
solves in a row that could not lower the error of the current correspondences, i.e. the cost is
at its minimum (this is what happens on noise-free data once the increment is at rounding
level). A non-finite pose is never returned: the input pose comes back with ``"backend_nan"``.
small_gicp returns no correspondences, so ``pairs`` is None and the loop searches once for its
diagnostics.
"""

from __future__ import annotations

import os

import numpy as np
import small_gicp

from ..config.schema import neighbours
from ..icp import criteria
from ..icp.loop import LevelOutcome
from .common import check_options, finite_gate

__all__ = ["run_level"]

NAME = "small_gicp"
_TYPES = {"point_to_point": "ICP", "point_to_plane": "PLANE_ICP", "gicp": "GICP"}


def run_level(icp, level_index: int, level, source, target, T: np.ndarray) -> LevelOutcome:
    """Run one pyramid level with ``small_gicp.align``.

    Parameters
    ----------
    icp : ICP
        The calling registration (its ``cfg``).
    level_index : int
        Index of the level (0 = coarsest); unused.
    level : Level
        The level's ``max_correspondence_distance`` and ``max_iterations``.
    source, target : Cloud
        The level's prepared, centred 3D clouds.
    T : (4, 4) array
        Centred initial pose.

    Returns
    -------
    LevelOutcome
        Final centred pose, ``stop_reason`` (see the module docstring), ``iterations`` as run,
        no per-iteration records, no pairs.

    Raises
    ------
    RegistrationError
        For an option small_gicp does not support.
    """
    cfg = icp.cfg
    check_options(cfg, source.dim, NAME, (), why=": small_gicp.align has no robust kernel")
    threads = int(cfg.threads or os.cpu_count() or 1)
    T = np.asarray(T, dtype=np.float64)
    typ = _TYPES[cfg.variant]
    k = neighbours(cfg, 3, level.voxel_size is not None)
    tgt = small_gicp.PointCloud(target.points)  # copies into small_gicp's own (N, 4) storage
    src = small_gicp.PointCloud(source.points)
    tree = small_gicp.KdTree(tgt, threads)
    if typ == "PLANE_ICP":
        small_gicp.estimate_normals(tgt, tree, k, threads)
    elif typ == "GICP":
        small_gicp.estimate_covariances(tgt, tree, k, threads)
        small_gicp.estimate_covariances(src, small_gicp.KdTree(src, threads), k, threads)
    res = small_gicp.align(
        tgt,
        src,
        tree,
        init_T_target_source=T,
        registration_type=typ,
        max_correspondence_distance=finite_gate(level.max_correspondence_distance, source.points, target.points, T),
        num_threads=threads,
        max_iterations=level.max_iterations,
        rotation_epsilon=cfg.rotation_tolerance,
        translation_epsilon=cfg.translation_tolerance,
    )
    T_new = np.asarray(res.T_target_source)
    n_iter = int(res.iterations) + 1
    if not np.all(np.isfinite(T_new)):
        return LevelOutcome(T, "backend_nan", [], n_iter, None)
    if res.num_inliers < 6:
        stop = criteria.TOO_FEW
    elif res.converged:
        stop = criteria.STEP_SIZE
    elif n_iter >= level.max_iterations:
        stop = criteria.MAX_ITERATIONS
    else:
        stop = criteria.COST_CHANGE
    return LevelOutcome(T_new, stop, [], n_iter, None)
