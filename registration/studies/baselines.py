"""Peer registration libraries called directly, on the same preprocessed clouds as our methods.

Every baseline receives the pair's clouds after the study's shared preprocessing (invalid points
dropped, the dataset's voxel filter applied) and the same initial guess, and returns its
``T_target_source``; the study measures the errors exactly as for our methods. 2D scans are lifted
to z = 0 and the estimate projected back to SE(2) (yaw and the in-plane translation; the
out-of-plane part of the estimate is reported in ``extras["out_of_plane_m"]`` / ``_deg``).

Baselines (``baseline:`` in a study's method)
---------------------------------------------
``kiss_icp``
    KISS-ICP 1.x (Vizzo et al. 2023) at the level of one registration: the target goes into its
    ``VoxelHashMap`` (``mapping.voxel_size``, ``max_points_per_voxel``, ``data.max_range``), then
    ``Registration.align_points_to_map`` (point-to-point, Geman-McClure kernel) with KISS-ICP's
    correspondence distance ``3 sigma`` and kernel scale ``sigma``. ``sigma`` comes from KISS-ICP's own
    threshold estimator (``kiss_icp.threshold``): ``threshold: perturbation`` (default) feeds it the
    deviation of the initial guess the study applied, as KISS-ICP feeds it the deviation of its
    constant-velocity prediction (the estimator turns it into ``|t| + 2 max_range sin(angle / 2)``
    when above ``min_motion_th``, else keeps ``initial_threshold``); ``threshold: initial`` keeps
    ``initial_threshold`` (a first frame); a number fixes sigma. Options: ``voxel_size`` (default
    ``max_range / 100``, KISS-ICP's rule), ``max_range`` (100), ``max_points_per_voxel`` (20),
    ``initial_threshold`` (2.0), ``min_motion_th`` (0.1), ``max_num_iterations`` (500),
    ``convergence_criterion`` (1e-4). It reports no iteration count or convergence flag.
``open3d_point_to_plane`` / ``open3d_point_to_point`` / ``open3d_gicp``
    Open3D's legacy ``registration_icp`` with ``TransformationEstimationPointToPlane`` (target
    normals by ``estimate_normals`` with ``normal_k`` neighbours; for 2D scans in-plane PCA normals,
    since Open3D's would point along z), ``TransformationEstimationPointToPoint``, or
    ``registration_generalized_icp`` (covariances estimated by Open3D). Options:
    ``max_correspondence_distance`` (1.0), ``max_iterations`` (30), ``relative_fitness`` and
    ``relative_rmse`` (1e-6), ``normal_k`` (10), ``kernel`` (``none``, ``huber``, ``cauchy``,
    ``tukey``; point-to-plane only) with ``kernel_scale``. No iteration count is reported.
``small_gicp``
    ``small_gicp.align`` on numpy arrays (it voxelises with ``downsampling_resolution``, set to the
    dataset's voxel size unless given, and estimates its own normals / covariances). Options:
    ``registration_type`` (``GICP``, ``PLANE_ICP``, ``ICP``, ``VGICP``), ``max_correspondence_distance``
    (1.0), ``voxel_resolution`` (VGICP, 1.0), ``max_iterations`` (20), ``rotation_epsilon``,
    ``translation_epsilon``. Reports iterations and convergence.

Threads: the study's ``threads`` (default 1, one per worker process) goes to every library
(KISS-ICP's ``max_num_threads`` -- fixed by the first ``Registration`` a process creates --,
``open3d.utility.set_max_threads``, small_gicp's ``num_threads``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .. import lie
from ..preprocess import pca_normals
from ..types import Cloud, RegistrationError

__all__ = [
    "BASELINES", "BaselineOutcome", "kiss_config", "lift_points", "lift_pose", "open3d_evaluation", "orthonormalize",
    "project_pose",
    "run_baseline",
]


@dataclass
class BaselineOutcome:
    """What a baseline hands back.

    Attributes
    ----------
    T : (d+1, d+1) array
        Estimated ``T_target_source`` in the pair's dimension.
    iterations : int
        Iterations run; -1 when the library does not report it.
    converged : bool or None
        The library's convergence flag; None when it reports none.
    extras : dict
        Library-specific facts, JSON-ready.
    """

    T: np.ndarray
    iterations: int = -1
    converged: bool | None = None
    extras: dict = field(default_factory=dict)


def lift_points(points: np.ndarray) -> np.ndarray:
    """(N, 2) or (N, 3) points as a fresh, writeable, C-contiguous (N, 3) float64 array (2D at z = 0).

    The libraries' bindings need writeable buffers; ``Cloud`` arrays are read-only.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.shape[1] == 2:
        return np.column_stack([p, np.zeros(len(p))])
    return np.array(p, dtype=np.float64, order="C", copy=True)


def orthonormalize(T: np.ndarray) -> np.ndarray:
    """The nearest proper rotation (SVD) in a rigid transform's rotation block.

    Poses read from text files carry a few digits only; KISS-ICP's Sophus aborts the whole process
    (not an exception) on a rotation that is not orthogonal to ~1e-10.
    """
    T = np.array(T, dtype=float)
    d = T.shape[0] - 1
    U, _, Vt = np.linalg.svd(T[:d, :d])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    T[:d, :d] = R
    T[d, :] = 0.0
    T[d, d] = 1.0
    return T


def lift_pose(T: np.ndarray) -> np.ndarray:
    """An SE(2) pose as SE(3) (rotation about z), orthonormalised; SE(3) poses are orthonormalised."""
    T = orthonormalize(T)
    if T.shape == (4, 4):
        return T
    out = np.eye(4)
    out[:2, :2] = T[:2, :2]
    out[:2, 3] = T[:2, 2]
    return out


def project_pose(T4: np.ndarray, dim: int) -> tuple[np.ndarray, dict]:
    """An SE(3) estimate in the pair's dimension; for 2D the yaw and x, y, plus what was dropped."""
    T4 = np.asarray(T4, dtype=float)
    if dim == 3:
        return T4, {}
    yaw = math.atan2(T4[1, 0], T4[0, 0])
    T = lie.from_xytheta(T4[0, 3], T4[1, 3], yaw)
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, T4[2, 2]))))
    return T, {"out_of_plane_m": float(abs(T4[2, 3])), "out_of_plane_deg": tilt}


def _finite(T: np.ndarray, who: str) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if not np.all(np.isfinite(T)):
        raise RegistrationError(f"{who} returned a non-finite transform")
    return T


# ----------------------------------------------------------------------------- KISS-ICP
def kiss_config(opts: dict, threads: int):
    """KISS-ICP's ``KISSConfig`` (``load_config(None)``) with a method's options and ``threads``.

    Options: ``max_range``, ``min_range``, ``deskew``, ``voxel_size`` (default ``max_range / 100``),
    ``max_points_per_voxel``, ``max_num_iterations``, ``convergence_criterion``,
    ``initial_threshold``, ``min_motion_th`` (the rest are KISS-ICP's defaults).
    """
    from kiss_icp.config import load_config

    cfg = load_config(None)  # KISSConfig() alone leaves voxel_size None and KissICP(...) raises
    cfg.data.max_range = float(opts.get("max_range", cfg.data.max_range))
    cfg.data.min_range = float(opts.get("min_range", 0.0))
    cfg.data.deskew = bool(opts.get("deskew", False))
    cfg.mapping.voxel_size = float(opts.get("voxel_size") or cfg.data.max_range / 100.0)
    cfg.mapping.max_points_per_voxel = int(opts.get("max_points_per_voxel", cfg.mapping.max_points_per_voxel))
    cfg.registration.max_num_iterations = int(opts.get("max_num_iterations", cfg.registration.max_num_iterations))
    cfg.registration.convergence_criterion = float(
        opts.get("convergence_criterion", cfg.registration.convergence_criterion)
    )
    cfg.registration.max_num_threads = int(threads)
    cfg.adaptive_threshold.initial_threshold = float(
        opts.get("initial_threshold", cfg.adaptive_threshold.initial_threshold)
    )
    cfg.adaptive_threshold.min_motion_th = float(opts.get("min_motion_th", cfg.adaptive_threshold.min_motion_th))
    return cfg


def kiss_icp_pair(source: Cloud, target: Cloud, init: np.ndarray, opts: dict, ctx: dict) -> BaselineOutcome:
    """KISS-ICP's map + registration on one pair (see the module docstring)."""
    from kiss_icp.mapping import get_voxel_hash_map
    from kiss_icp.registration import get_registration
    from kiss_icp.threshold import AdaptiveThreshold

    cfg = kiss_config(opts, ctx.get("threads", 1))
    local_map = get_voxel_hash_map(cfg)
    local_map.update(lift_points(target.points), np.eye(4))
    mode = opts.get("threshold", "perturbation")
    if isinstance(mode, (int, float)) and not isinstance(mode, bool):
        sigma = float(mode)
    else:
        est = AdaptiveThreshold(cfg)
        if mode == "perturbation":
            est.update_model_deviation(lift_pose(ctx["perturbation"]))
        elif mode != "initial":
            raise RegistrationError(f"kiss_icp: threshold must be perturbation, initial or a number, not {mode!r}")
        sigma = float(est.get_threshold())
    reg = get_registration(cfg)
    T4 = reg.align_points_to_map(
        points=lift_points(source.points),
        voxel_map=local_map,
        initial_guess=lift_pose(init),
        max_correspondance_distance=3.0 * sigma,
        kernel=sigma,
    )
    T, extras = project_pose(_finite(T4, "KISS-ICP"), source.dim)
    extras.update(sigma=sigma, map_voxel_size=cfg.mapping.voxel_size)
    return BaselineOutcome(T, -1, None, extras)


# ----------------------------------------------------------------------------- Open3D
def _o3d_cloud(points: np.ndarray, normals: np.ndarray | None = None):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(lift_points(points)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(lift_points(normals))
    return pc


def open3d_evaluation(source: Cloud, target: Cloud, T: np.ndarray, cfg) -> tuple[float, float]:
    """Open3D's ``evaluate_registration`` fitness and inlier RMSE of ``T`` at the diagnostics' gate
    (``cfg.max_correspondence_distance``, 1 m without one): the peers' verdict figures.

    2D scans are lifted to z = 0 and the pose to SE(3), as for the baselines.
    """
    import open3d as o3d

    gate = cfg.max_correspondence_distance or 1.0
    ev = o3d.pipelines.registration.evaluate_registration(_o3d_cloud(source.points), _o3d_cloud(target.points),
                                                          float(gate), lift_pose(T))
    return float(ev.fitness), float(ev.inlier_rmse)


def _o3d_kernel(opts: dict):
    import open3d as o3d

    name = opts.get("kernel", "none")
    if name == "none":
        return None
    kernels = {"huber": "HuberLoss", "cauchy": "CauchyLoss", "tukey": "TukeyLoss"}
    if name not in kernels or "kernel_scale" not in opts:
        raise RegistrationError("open3d baseline: kernel must be huber, cauchy or tukey, with a kernel_scale")
    return getattr(o3d.pipelines.registration, kernels[name])(float(opts["kernel_scale"]))


def open3d_icp(source: Cloud, target: Cloud, init: np.ndarray, opts: dict, ctx: dict, method: str) -> BaselineOutcome:
    """Open3D's legacy point-to-point, point-to-plane or generalized ICP, called directly."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    threads = int(ctx.get("threads", 1))
    if o3d.utility.get_max_threads() != threads:
        o3d.utility.set_max_threads(threads)
    k = int(opts.get("normal_k", 10))
    src = _o3d_cloud(source.points)
    if method == "point_to_plane" and target.dim == 2:
        normals, _ = pca_normals(np.asarray(target.points), k)  # in-plane normals (Open3D's would be along z)
        tgt = _o3d_cloud(target.points, normals)
    else:
        tgt = _o3d_cloud(target.points)
        if method == "point_to_plane":
            tgt.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k))
    crit = reg.ICPConvergenceCriteria(
        relative_fitness=float(opts.get("relative_fitness", 1e-6)),
        relative_rmse=float(opts.get("relative_rmse", 1e-6)),
        max_iteration=int(opts.get("max_iterations", 30)),
    )
    dmax = float(opts.get("max_correspondence_distance", 1.0))
    T0 = lift_pose(init)
    if method == "point_to_plane":
        kernel = _o3d_kernel(opts)
        est = reg.TransformationEstimationPointToPlane(*(() if kernel is None else (kernel,)))
        res = reg.registration_icp(src, tgt, dmax, T0, est, crit)
    elif method == "point_to_point":
        res = reg.registration_icp(src, tgt, dmax, T0, reg.TransformationEstimationPointToPoint(), crit)
    elif method == "gicp":
        est = reg.TransformationEstimationForGeneralizedICP()
        res = reg.registration_generalized_icp(src, tgt, dmax, T0, est, crit)
    else:  # pragma: no cover - guarded by BASELINES
        raise RegistrationError(f"unknown Open3D method {method!r}")
    T, extras = project_pose(_finite(np.asarray(res.transformation), f"Open3D {method}"), source.dim)
    extras.update(o3d_fitness=float(res.fitness), o3d_inlier_rmse=float(res.inlier_rmse))
    return BaselineOutcome(T, -1, None, extras)


# ----------------------------------------------------------------------------- small_gicp
def small_gicp_align(source: Cloud, target: Cloud, init: np.ndarray, opts: dict, ctx: dict) -> BaselineOutcome:
    """``small_gicp.align`` on the numpy arrays (it downsamples and estimates features itself)."""
    import small_gicp

    kw = {
        "registration_type": str(opts.get("registration_type", "GICP")),
        "max_correspondence_distance": float(opts.get("max_correspondence_distance", 1.0)),
        "num_threads": int(ctx.get("threads", 1)),
        "max_iterations": int(opts.get("max_iterations", 20)),
        "downsampling_resolution": float(opts.get("downsampling_resolution") or ctx.get("voxel_size") or 0.25),
        "voxel_resolution": float(opts.get("voxel_resolution", 1.0)),
    }
    for key in ("rotation_epsilon", "translation_epsilon"):
        if key in opts:
            kw[key] = float(opts[key])
    res = small_gicp.align(lift_points(target.points), lift_points(source.points), lift_pose(init), **kw)
    T, extras = project_pose(_finite(np.asarray(res.T_target_source), "small_gicp"), source.dim)
    extras.update(sg_error=float(res.error), sg_num_inliers=int(res.num_inliers))
    return BaselineOutcome(T, int(res.iterations), bool(res.converged), extras)


# ----------------------------------------------------------------------------- global peers
def global_then_icp(source: Cloud, target: Cloud, init: np.ndarray, opts: dict, ctx: dict,
                    method: str) -> BaselineOutcome:
    """A peer's global registration (Open3D RANSAC / FGR on FPFH, KISS-Matcher) from no guess, then
    Open3D's point-to-plane ICP from its pose: the pipeline a user of those libraries runs.

    ``opts["global"]`` holds ``GlobalOptions`` (feature voxel, noise bound; the same as ours); the
    other options are the ICP's (``open3d_icp``). ``init`` is ignored (a global method needs none).
    """
    import open3d as o3d

    from ..config import resolve_config
    from ..globalreg.base import GLOBAL_METHODS, SearchWindow

    threads = int(ctx.get("threads", 1))
    if o3d.utility.get_max_threads() != threads:
        o3d.utility.set_max_threads(threads)
    o3d.utility.random.seed(int(ctx.get("seed", 0)) % (2**31))  # RANSAC's samples: reproducible per run
    m = GLOBAL_METHODS.get(method)
    why = m.missing()
    if why is not None:
        raise RegistrationError(why)
    t0 = time.perf_counter()
    cfg = resolve_config(dim=source.dim, global_alignment=dict(opts.get("global") or {}))
    out = m.run(source, target, SearchWindow.make(source.dim), cfg)
    t_global = time.perf_counter() - t0
    T0 = out.hypotheses[0].T if out.hypotheses else np.eye(source.dim + 1)
    refined = open3d_icp(source, target, T0, {k: v for k, v in opts.items() if k != "global"}, ctx,
                         "point_to_plane")
    refined.extras.update(global_time_s=t_global, global_hypotheses=len(out.hypotheses),
                          **{k: v for k, v in out.details.items() if isinstance(v, (int, float, str))})
    return refined


BASELINES = {
    "kiss_icp": kiss_icp_pair,
    "open3d_point_to_plane": lambda s, t, i, o, c: open3d_icp(s, t, i, o, c, "point_to_plane"),
    "open3d_point_to_point": lambda s, t, i, o, c: open3d_icp(s, t, i, o, c, "point_to_point"),
    "open3d_gicp": lambda s, t, i, o, c: open3d_icp(s, t, i, o, c, "gicp"),
    "small_gicp": small_gicp_align,
    "open3d_ransac": lambda s, t, i, o, c: global_then_icp(s, t, i, o, c, "ransac"),
    "open3d_fgr": lambda s, t, i, o, c: global_then_icp(s, t, i, o, c, "fgr"),
    "kiss_matcher": lambda s, t, i, o, c: global_then_icp(s, t, i, o, c, "kiss_matcher"),
}


def run_baseline(name: str, source: Cloud, target: Cloud, init: np.ndarray, opts: dict, ctx: dict) -> BaselineOutcome:
    """Run the baseline called ``name`` (a key of ``BASELINES``).

    Parameters
    ----------
    name : str
        Baseline name.
    source, target : Cloud
        Preprocessed clouds (same dimension).
    init : (d+1, d+1) array
        Initial ``T_target_source``.
    opts : dict
        The method's options for this dataset.
    ctx : dict
        ``threads``, ``voxel_size`` (the dataset's) and ``perturbation`` (the applied ``D``).

    Returns
    -------
    BaselineOutcome
    """
    if name not in BASELINES:
        raise RegistrationError(f"unknown baseline {name!r}; choose one of {', '.join(BASELINES)}")
    return BASELINES[name](source, target, init, opts, ctx)
