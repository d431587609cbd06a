"""Open3D backend: one pyramid level at a time by Open3D's legacy ICP pipelines (Open3D 0.20).

Mapping of our variants
-----------------------
``point_to_point``
    ``registration_icp`` with ``TransformationEstimationPointToPoint()`` (Kabsch/Umeyama). Open3D's
    point-to-point estimator has no robust kernel: a kernel other than ``"none"`` is an error.
``point_to_plane``
    ``registration_icp`` with ``TransformationEstimationPointToPlane(kernel)`` on *our* target
    normals. The kernels are those with an ``"open3d"`` entry in ``Kernel.libraries``
    (``registration.weighting.kernels``: Huber, Cauchy, Tukey and Geman-McClure, whose weight
    functions are ours up to a constant factor); Welsch has no legacy counterpart and is an error.
    *Kernel scale*: with ``kernel_scale`` given it is used as is. With ``kernel_scale=None`` (our
    loop re-estimates it by MAD every iteration) Open3D cannot re-estimate it, so the scale is
    estimated **once**, by ``registration.weighting.mad_scale`` on the point-to-plane residuals
    of the nearest-neighbour pairs at the level's initial pose (one extra search), and then held
    fixed for the level. A far-off initial pose therefore gives a larger (less robust) scale than
    our loop ends with.
``gicp``
    ``registration_generalized_icp``. Our plane-regularised covariances ``C = I - (1 - eps) n n^T``
    are handed over as the normal ``n`` and ``TransformationEstimationForGeneralizedICP(eps)``,
    from which Open3D rebuilds exactly the same matrices (``Rx diag(eps, 1, 1) Rx^T``): this
    avoids ``Matrix3dVector``'s slow element-wise conversion (docs/measurements.md). Covariances of
    any other form are passed through ``PointCloud.covariances``, which Open3D 0.20 uses when
    present. Open3D applies a kernel to each whitened residual component, not to the Mahalanobis
    norm our loop weights, so a GICP kernel is an error rather than a silently different estimator.

Options Open3D does not have (mutual check, normal gate, trimming, the Tikhonov prior,
projective association) raise ``RegistrationError`` naming the option unless it is at its neutral
value (``backends.common.check_options``), before any work (``check``). Only 3D clouds are
accepted. ``max_correspondence_distance=None`` becomes a gate larger than any distance between the
two clouds. ``cfg.threads`` (None: all cores) is applied with ``open3d.utility.set_max_threads``
(process-wide; Open3D ignores ``OMP_NUM_THREADS``).

Stopping
--------
Open3D stops when both the fitness and the inlier RMSE change by less than
``ICPConvergenceCriteria(relative_fitness, relative_rmse)`` (absolute changes, despite the names;
we pass ``cfg.cost_tolerance`` for both) or after ``max_iteration`` (the level's cap), and reports
neither which nor the iteration count. We therefore return ``iterations=-1`` and decide
convergence ourselves with a fixed-point test: the step one more iteration would take at the
returned pose, computed from Open3D's own final correspondence set (which Open3D computes at the
final transformation) with the same estimator (Open3D's ``compute_transformation`` for
point-to-point / point-to-plane; for GICP, the Gauss-Newton system of our GICP solver on the
same covariances, which the diagnostics build at the final pose anyway:
``LevelOutcome.fixed_point_test``). Below ``translation_tolerance`` and ``rotation_tolerance`` it is
reported as ``STEP_SIZE`` (converged); otherwise ``BACKEND`` (not converged: Open3D stopped on its
own criterion or its iteration cap while the pose was still moving). The test needs no
nearest-neighbour search. A non-finite transformation (Open3D's GICP can return NaN on singular
covariances) is never returned: the level's input pose comes back with ``BACKEND_NAN``.

The final correspondence set is handed back as ``LevelOutcome.pairs`` (sorted by source index),
so the diagnostics do not search again.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

import numpy as np

from ..correspondences.kdtree import KDTreeMatcher
from ..icp import criteria
from ..types import Cloud, RegistrationError
from ..weighting import KERNELS, kernel_scale_floor, mad_scale
from . import BACKENDS
from .base import LevelBackend, LevelClouds, LevelOutcome, RunContext
from .common import check_options, finite_gate, library_kernels

if TYPE_CHECKING:
    from ..config.schema import ICPConfig

__all__ = ["Open3DBackend"]

_SCALE_SAMPLE = 2000


def _o3d() -> Any:
    import open3d  # imported on first use: the registry lists this backend without loading Open3D

    return open3d


def set_threads(threads: int | None) -> None:
    """Open3D's process-wide thread count (None: all cores; Open3D ignores ``OMP_NUM_THREADS``)."""
    o3d = _o3d()
    n = int(threads or os.cpu_count() or 1)
    if hasattr(o3d.utility, "set_max_threads") and o3d.utility.get_max_threads() != n:
        o3d.utility.set_max_threads(n)


def _vec3(a: np.ndarray) -> Any:
    # Open3D needs a writeable, C-contiguous float64 buffer; Cloud arrays are read-only: one copy
    return _o3d().utility.Vector3dVector(np.array(a, dtype=np.float64, order="C"))


def plane_normals(C: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, float] | None:
    """Normals ``n`` and ``eps`` with ``C_i = I - (1 - eps) n_i n_i^T`` for every i, or None.

    Our GICP covariances have this form (eigenvalues ``(eps, 1, 1)``). The normals are oriented
    with ``n_x >= 0``: Open3D's ``GetRotationFromE1ToX`` falls back to the identity when the
    normal is within ~8 degrees of ``-x``, which would misplace the disc.
    """
    N = C.shape[0]
    if N == 0:
        return None
    C9 = np.asarray(C, dtype=np.float64).reshape(N, 9)
    tr = C9[:, 0] + C9[:, 4] + C9[:, 8]
    eps = float(tr[0] - 2.0)
    if not (0.0 <= eps < 1.0) or np.abs(tr - tr[0]).max() > tol:
        return None
    rows = np.arange(N)
    i = C9[:, ::4].argmin(axis=1)  # the largest diagonal entry of (1 - eps) n n^T = I - C
    col = -C9.reshape(N, 3, 3)[rows, i]  # row i of -C; a column of I - C once symmetry is checked below
    col[rows, i] += 1.0
    n = col / np.sqrt(np.einsum("ij,ij->i", col, col))[:, None]
    if not np.all(np.isfinite(n)):
        return None
    np.negative(n, out=n, where=n[:, :1] < 0.0)
    rebuilt = np.eye(3).reshape(1, 9) - (1.0 - eps) * (n[:, [0, 0, 0, 1, 1, 1, 2, 2, 2]] * n[:, [0, 1, 2] * 3])
    if np.abs(rebuilt - C9).max() > tol:
        return None
    return n, eps


def _attach_covariances(source: Cloud, target: Cloud, src_o3d: Any, tgt_o3d: Any) -> float:
    """Hand both clouds' covariances to Open3D; returns the epsilon for its GICP estimator.

    As normals (cheap, exact) when both are plane-regularised with the same ``eps``, else as
    ``PointCloud.covariances`` (exact, but converted matrix by matrix).
    """
    o3d = _o3d()
    fs = plane_normals(np.asarray(source.covariances))
    ft = plane_normals(np.asarray(target.covariances)) if fs is not None else None
    if fs is not None and ft is not None and abs(fs[1] - ft[1]) <= 1e-12:
        src_o3d.normals = o3d.utility.Vector3dVector(fs[0])
        tgt_o3d.normals = o3d.utility.Vector3dVector(ft[0])
        return fs[1]
    m3 = o3d.utility.Matrix3dVector
    src_o3d.covariances = m3(np.array(source.covariances, dtype=np.float64, order="C"))
    tgt_o3d.covariances = m3(np.array(target.covariances, dtype=np.float64, order="C"))
    return 1e-3


def initial_scale(cfg: ICPConfig, source: Cloud, target: Cloud, T: np.ndarray, dmax: float,
                  voxel: float | None = None) -> float:
    """MAD kernel scale of the point-to-plane residuals of the nearest neighbours at pose ``T``.

    From at most ``_SCALE_SAMPLE`` source points (an even stride): the median of a few thousand
    residuals is within a few per cent of the full one, and the search is then a fraction of the
    cost (it is overhead Open3D itself does not have).
    """
    step = max(1, len(source) // _SCALE_SAMPLE)
    src_t = source.points[::step] @ T[:3, :3].T + T[:3, 3]
    _, idx = KDTreeMatcher(target.points, cfg.threads).match(src_t, dmax)
    ok = idx >= 0
    assert target.normals is not None  # point-to-plane: the pyramid prepared them
    r = np.einsum("ij,ij->i", src_t[ok] - target.points[idx[ok]], target.normals[idx[ok]])
    return mad_scale(r, cfg.kernel, kernel_scale_floor(cfg, voxel)[1])


def _loss(cfg: ICPConfig, scale: float) -> Any:
    """Open3D's legacy robust kernel for our kernel at scale ``c`` (``Kernel.libraries["open3d"]``)."""
    spec = KERNELS.get(cfg.kernel).libraries["open3d"]
    return getattr(_o3d().pipelines.registration, spec.loss)(spec.parameter(scale))


class Open3DBackend(LevelBackend):
    """One pyramid level at a time by Open3D's legacy ``registration_icp`` / ``registration_generalized_icp``."""

    name = "open3d"
    description = "Open3D's legacy pipeline (registration_icp, registration_generalized_icp), level by level"
    order = 1
    dims = (3,)
    variants = ("point_to_point", "point_to_plane", "gicp")
    recommended = {
        "point_to_point": {"kernel": "none"},
        "point_to_plane": {"kernel": "huber"},
        "gicp": {"kernel": "none"},
    }

    def check(self, cfg: ICPConfig, dim: int) -> None:
        kernels = library_kernels("open3d") if cfg.variant == "point_to_plane" else ()
        check_options(self, cfg, dim, kernels)

    def run_level(self, lc: LevelClouds, T: np.ndarray, ctx: RunContext, first_iteration: int) -> LevelOutcome:
        """Run one pyramid level with Open3D's legacy ICP.

        Returns
        -------
        LevelOutcome
            Final centred pose, ``stop_reason`` ``STEP_SIZE`` / ``BACKEND`` / ``BACKEND_NAN`` /
            ``TOO_FEW``, ``iterations=-1``, no per-iteration records, and Open3D's final
            correspondences.

        Raises
        ------
        RegistrationError
            When Open3D fails.
        """
        reg = _o3d().pipelines.registration
        cfg, source, target, level = ctx.cfg, lc.source, lc.target, lc.level
        variant = cfg.variant
        set_threads(cfg.threads)
        T = np.asarray(T, dtype=np.float64)
        dmax = finite_gate(level.max_correspondence_distance, source.points, target.points, T)
        crit = reg.ICPConvergenceCriteria(
            relative_fitness=cfg.cost_tolerance, relative_rmse=cfg.cost_tolerance, max_iteration=level.max_iterations
        )
        src = _o3d().geometry.PointCloud(_vec3(source.points))
        tgt = _o3d().geometry.PointCloud(_vec3(target.points))
        try:
            if variant == "point_to_point":
                est = reg.TransformationEstimationPointToPoint(False)
                res = reg.registration_icp(src, tgt, dmax, T, est, crit)
            elif variant == "point_to_plane":
                assert target.normals is not None  # the pyramid prepared them
                tgt.normals = _vec3(target.normals)
                if cfg.kernel == "none":
                    est = reg.TransformationEstimationPointToPlane()
                else:
                    c = cfg.kernel_scale
                    if c is None:
                        c = initial_scale(cfg, source, target, T, dmax, level.voxel_size)
                    est = reg.TransformationEstimationPointToPlane(_loss(cfg, c))
                res = reg.registration_icp(src, tgt, dmax, T, est, crit)
            else:
                est = reg.TransformationEstimationForGeneralizedICP(_attach_covariances(source, target, src, tgt))
                res = reg.registration_generalized_icp(src, tgt, dmax, T, est, crit)
        except RuntimeError as exc:
            raise RegistrationError(f"Open3D {variant} failed: {exc}") from None
        return _outcome(res, T, est, src, tgt, cfg)


def _outcome(res: Any, T: np.ndarray, est: Any, src: Any, tgt: Any, cfg: ICPConfig) -> LevelOutcome:
    """Our outcome of Open3D's result: pose, pairs, and the fixed-point test (see the module docstring)."""
    T_new = np.asarray(res.transformation)
    if not np.all(np.isfinite(T_new)):
        return LevelOutcome(T, criteria.BACKEND_NAN, [], -1, None)
    cs = np.asarray(res.correspondence_set).reshape(-1, 2)
    order = np.argsort(cs[:, 0], kind="stable")
    sel = cs[order, 0].astype(np.intp)
    tidx = cs[order, 1].astype(np.intp)

    if sel.size < 6:
        return LevelOutcome(T_new, criteria.TOO_FEW, [], -1, (sel, tidx))
    # fixed-point test: the step one more Open3D iteration would take from the returned pose
    if cfg.variant == "gicp":
        # our diagnostics build this very Gauss-Newton system (our GICP solver, same covariances, no
        # kernel) at the final pose with these pairs: they take the step, instead of building it twice.
        # Only the last level's stop reason is reported, so earlier levels skip it.
        return LevelOutcome(T_new, criteria.BACKEND, [], -1, (sel, tidx), fixed_point_test=True)
    moved = _o3d().geometry.PointCloud(src)
    moved.transform(T_new)
    dT = np.asarray(est.compute_transformation(moved, tgt, res.correspondence_set))
    return LevelOutcome(T_new, criteria.fixed_point(dT, cfg), [], -1, (sel, tidx))


BACKENDS.register(Open3DBackend())
