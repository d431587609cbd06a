"""Open3D tensor backend: the whole pyramid run by ``o3d.t.pipelines.registration.multi_scale_icp`` (Open3D 0.20).

Unlike the level-by-level backends (``LevelBackend.run_level``), this one implements ``run``
itself: Open3D runs every level, coarse to fine, in one call. The loop then computes our
diagnostics on our finest level's clouds at the returned pose, as for every backend. The
measurements behind the choices below are in docs/measurements.md ("The Open3D tensor backend").

What Open3D is given
--------------------
*Clouds.* Our finest level's prepared, centred clouds (``pyramid.finest()``: our voxel grid, our
normals), in float64. Their voxel size goes to Open3D as ``-1`` (no downsampling), so Open3D's
finest scale is exactly our finest level, point for point: its final correspondence set is handed
back as ``LevelOutcome.pairs`` and the diagnostics do not search again. The coarser levels' voxel
sizes precede it in ``voxel_sizes``; Open3D builds those scales itself by voxel-downsampling the
next finer scale (its own grid, cells ``floor(p / v)``, averaging all attributes, in float32), so
the coarse clouds differ slightly from our native loop's (which voxelises the raw cloud). Open3D
needs strictly decreasing voxel sizes: equal sizes on two levels (a pyramid that only changes the
gate) and stride pyramids (``stride > 1``) raise ``RegistrationError`` (in ``check``).
*Normals (point-to-plane).* Our target normals, so that Open3D and the diagnostics minimise the
same metric. **Trap:** Open3D averages the normals into the coarse scales without renormalising
them, and unoriented normals of opposite signs cancel, which silently down-weights those points by
``|n|^2``. The normals are therefore flipped towards the target centroid (the origin of the
centred frame) before they are handed over; that leaves the finest level's cost unchanged
(residuals enter squared).
*Gates and criteria.* ``max_correspondence_distances`` from the levels (``None``:
``common.finite_gate``, larger than the clouds: slow, see the trap below); ``criteria_list`` of
``ICPConvergenceCriteria(relative_fitness=cfg.cost_tolerance, relative_rmse=cfg.cost_tolerance,
max_iteration=level.max_iterations)``. ``cfg.threads`` (None: all cores) is applied with
``open3d.utility.set_max_threads`` (process-wide; Open3D ignores ``OMP_NUM_THREADS``).

Mapping of our variants
-----------------------
``point_to_point``
    ``TransformationEstimationPointToPoint()``; it has no robust kernel, so a kernel is an error.
``point_to_plane``
    ``TransformationEstimationPointToPlane(kernel)`` with the kernels that have an
    ``"open3d_tensor"`` entry in ``Kernel.libraries`` (all five of ours: the tensor kernels'
    weights, ``RobustKernelImpl.h``, are ours up to a constant factor, which does not change a
    Gauss-Newton step; Welsch is ``GeneralizedLoss`` in Barron's ``alpha -> -inf`` limit).
    *Kernel scale*: ``kernel_scale`` given is used as is. With ``kernel_scale=None`` (our loop
    re-estimates it by MAD every iteration) Open3D holds one fixed kernel for the whole pyramid,
    so the scale is estimated **once**, by ``open3d_backend.initial_scale`` (MAD of the
    point-to-plane residuals of the nearest neighbours within the finest gate, on the finest
    clouds, at the initial pose), and capped at a fifth of the finest voxel size: a residual of
    that size is already large for a correct pair at that sampling, whereas the MAD at a far-off
    initial pose measures the initial error.
``gicp``
    Not available: Open3D 0.20's tensor pipeline has no generalized-ICP estimator
    (``TransformationEstimationForGeneralizedICP`` exists only in the legacy pipeline); ``check``
    raises ``RegistrationError`` pointing to ``backend="open3d"`` / ``"small_gicp"``.

Options Open3D does not have (mutual check, normal gate, trimming, the Tikhonov prior,
projective association) raise ``RegistrationError`` naming the option unless it is at its neutral
value (``backends.common.check_options``). Only 3D clouds are accepted.

Stopping and what is reported
-----------------------------
Open3D's criterion compares consecutive iterations' fitness and inlier RMSE (absolute changes,
despite the names) and ``RegistrationResult.converged`` reports whether the *finest* scale
stopped on it; ``num_iterations`` counts all scales. We map: converged -> ``COST_CHANGE``
(converged); not converged after the finest level's ``max_iterations`` -> ``MAX_ITERATIONS``;
Open3D's "Singular 6x6 linear system" error (raised when the normal equations are exactly
singular, e.g. a single plane) -> ``SINGULAR`` at the pose where it happened, as our loop does; no
correspondences left (Open3D then returns the *identity*) -> ``TOO_FEW`` at the last pose reached
(fewer than 6 final pairs also gives it); a non-finite transformation is never returned: the input
pose comes back with ``BACKEND_NAN``. Any other Open3D ``RuntimeError`` becomes a
``RegistrationError``. ``iterations`` is the number of iterations run over all scales.

Per-iteration records come from ``callback_after_iteration`` (Open3D 0.20 has no
``save_loss_log``; the callback passes ``scale_index``, ``fitness``, ``inlier_rmse`` and the
``transformation`` after the update). ``IterationRecord.level`` is the scale index;
``n_inliers`` is ``fitness * N`` with ``N`` the source size of that scale (our finest source, or
the coarse scale rebuilt the way Open3D builds it), exact because fitness is the ratio of those
integers; ``step_translation`` / ``step_rotation`` are those of ``T_i T_(i-1)^-1`` (Open3D
left-multiplies its update); ``kernel_scale`` is the fixed scale. ``cost`` is ``inlier_rmse**2``
for ``point_to_point``: the mean squared distance of the gated pairs at the pose entering the
iteration, exactly our point-to-point cost. For ``point_to_plane`` it is **NaN**: Open3D's
``inlier_rmse`` is the point-to-*point* RMSE of the pairs, not the (weighted) point-to-plane cost
the record's field means, and recomputing it would cost a search per iteration.

The radius-search trap
----------------------
Tensor ICP searches correspondences with ``NearestNeighborSearch.HybridSearch`` (radius = the
gate, keeping the nearest), whose cost grows with the number of target points inside the gate,
unlike the legacy pipeline's KD-tree hybrid search or a KNN search: at full LiDAR resolution a
registration takes minutes where the legacy backend takes a second. A full-resolution finest level
still runs (there is no silent cap), but voxelise large clouds first.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Any

import numpy as np

from ..icp import criteria
from ..icp.multiscale import build_levels
from ..types import IterationRecord, RegistrationError
from ..weighting import KERNELS
from . import BACKENDS
from .base import BackendBase, LevelClouds, LevelOutcome, Pyramid, RunContext
from .common import check_options, finite_gate, library_kernels
from .open3d_backend import initial_scale, set_threads

if TYPE_CHECKING:
    from ..config.schema import ICPConfig
    from ..icp.multiscale import Level

__all__ = ["Open3DTensorBackend", "robust_kernel"]

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_Log = tuple[int, float, float, np.ndarray]  # one callback: scale index, fitness, inlier RMSE, pose after


def _o3d() -> Any:
    import open3d  # imported on first use: the registry lists this backend without loading Open3D

    return open3d


def _treg() -> Any:
    return _o3d().t.pipelines.registration


def _tensor(a: np.ndarray) -> Any:
    """A float64 Open3D tensor holding a copy of ``a`` (our Cloud arrays are read-only)."""
    return _o3d().core.Tensor(np.array(a, dtype=np.float64, order="C"))


def robust_kernel(kernel: str, scale: float) -> Any:
    """Open3D tensor ``RobustKernel`` whose IRLS weights are ours up to a constant factor.

    Parameters
    ----------
    kernel : str
        A registered kernel with an ``open3d_tensor`` loss (``Kernel.libraries``).
    scale : float
        Our kernel scale ``c`` (point-to-plane residual units, metres), > 0.

    Returns
    -------
    open3d.t.pipelines.registration.robust_kernel.RobustKernel
        e.g. ``HuberLoss(c)``, ``GMLoss(c^2)``, ``GeneralizedLoss(c / sqrt 2, shape=-1e8)`` (Welsch).

    Raises
    ------
    RegistrationError
        For a kernel without an Open3D counterpart.
    """
    spec = KERNELS.get(kernel).libraries.get("open3d_tensor")
    if spec is None:
        raise RegistrationError(f"backend='open3d_tensor' has no Open3D counterpart for kernel={kernel!r}")
    rk = _treg().robust_kernel
    method = getattr(rk.RobustKernelMethod, spec.loss)
    if spec.shape is None:
        return rk.RobustKernel(method, spec.parameter(scale))
    return rk.RobustKernel(method, spec.parameter(scale), spec.shape)


def _voxel_sizes(levels: list[Level]) -> list[float]:
    """Open3D's ``voxel_sizes``: the coarse levels' sizes, then -1 (no downsampling) for the finest."""
    for i, lv in enumerate(levels):
        if lv.stride != 1:
            raise RegistrationError(
                f"backend='open3d_tensor' does not support stride pyramids (level {i} has stride={lv.stride}); "
                "use voxel sizes, or backend='native'"
            )
    sizes = [-1.0 if lv.voxel_size is None else float(lv.voxel_size) for lv in levels]
    for i in range(1, len(sizes)):
        if not sizes[i] < sizes[i - 1]:
            raise RegistrationError(
                "backend='open3d_tensor' needs strictly decreasing voxel sizes, coarse to fine (Open3D's "
                f"multi_scale_icp); got {[lv.voxel_size for lv in levels]}"
            )
    return sizes[:-1] + [-1.0]


def _oriented(normals: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Normals flipped to point towards the origin (the target centroid in the centred frame)."""
    flip = np.einsum("ij,ij->i", normals, points) > 0.0
    return np.where(flip[:, None], -normals, normals)


def _scale_sizes(src: Any, sizes: list[float]) -> list[int]:
    """Number of source points at every scale of Open3D's pyramid (rebuilt the way Open3D builds it)."""
    counts = [0] * len(sizes)
    counts[-1] = int(src.point.positions.shape[0])
    down = src
    for k in range(len(sizes) - 2, -1, -1):
        down = down.voxel_down_sample(sizes[k])
        counts[k] = int(down.point.positions.shape[0])
    return counts


def _estimator(cfg: ICPConfig, finest: LevelClouds, tgt: Any, T: np.ndarray, gate: float) -> tuple[Any, float | None]:
    """Open3D's estimator for the variant (normals attached to ``tgt``) and the fixed kernel scale."""
    treg = _treg()
    if cfg.variant == "point_to_point":
        return treg.TransformationEstimationPointToPoint(), None
    assert finest.target.normals is not None  # point-to-plane: the pyramid prepared them
    tgt.point.normals = _tensor(_oriented(finest.target.normals, finest.target.points))
    if cfg.kernel == "none":
        return treg.TransformationEstimationPointToPlane(), None
    scale = cfg.kernel_scale
    if scale is None:
        scale = initial_scale(cfg, finest.source, finest.target, T, gate)
        if finest.level.voxel_size is not None:  # capped: see "Kernel scale" in the module docstring
            scale = min(scale, finest.level.voxel_size / 5.0)
    return treg.TransformationEstimationPointToPlane(robust_kernel(cfg.kernel, scale)), scale


class Open3DTensorBackend(BackendBase):
    """The whole pyramid in one call of Open3D's tensor ``multi_scale_icp``."""

    name = "open3d_tensor"
    description = "Open3D's tensor pipeline: one multi_scale_icp call runs the whole voxel pyramid"
    order = 2
    dims = (3,)
    variants = ("point_to_point", "point_to_plane")
    # multi_scale_icp keeps one kernel for the whole pyramid: its MAD scale is estimated once, at the
    # initial pose, and capped at finest voxel / 5 (module docstring; docs/measurements.md)
    recommended = {
        "point_to_point": {"kernel": "none"},
        "point_to_plane": {"kernel": "huber"},
    }

    def check(self, cfg: ICPConfig, dim: int) -> None:
        if cfg.variant == "gicp" and dim in self.dims:
            raise RegistrationError(
                f"backend={self.name!r} does not support variant='gicp': Open3D's tensor pipeline has no "
                "generalized-ICP estimator; use backend='open3d', 'small_gicp' or 'native'"
            )
        kernels = library_kernels("open3d_tensor") if cfg.variant == "point_to_plane" else ()
        check_options(self, cfg, dim, kernels)
        _voxel_sizes(build_levels(cfg))

    def run(self, pyramid: Pyramid, T: np.ndarray, ctx: RunContext) -> LevelOutcome:
        """Run every pyramid level with one call of Open3D's tensor ``multi_scale_icp``.

        Open3D gets our finest level's prepared, centred clouds (``pyramid.finest()``, kept for the
        diagnostics) and builds the coarser scales itself (module docstring).

        Returns
        -------
        LevelOutcome
            Final centred pose; ``stop_reason`` ``COST_CHANGE`` / ``MAX_ITERATIONS`` / ``SINGULAR`` /
            ``TOO_FEW`` / ``BACKEND_NAN``; one ``IterationRecord`` per Open3D iteration (``cost`` NaN
            for point-to-plane, see the module docstring); the iteration count over all scales;
            Open3D's final correspondences on our finest level's clouds (None when there is no final
            pose from Open3D).

        Raises
        ------
        RegistrationError
            When Open3D fails.
        """
        cfg, levels = ctx.cfg, pyramid.levels
        sizes = _voxel_sizes(levels)
        set_threads(cfg.threads)
        T = np.asarray(T, dtype=np.float64)
        finest = pyramid.finest()  # our finest level, exactly as the diagnostics will use it
        gates = [finite_gate(lv.max_correspondence_distance, finest.source.points, finest.target.points, T)
                 for lv in levels]
        treg = _treg()
        crit = [
            treg.ICPConvergenceCriteria(
                relative_fitness=cfg.cost_tolerance, relative_rmse=cfg.cost_tolerance, max_iteration=lv.max_iterations
            )
            for lv in levels
        ]
        _refuse_slow_search(finest.source.points, finest.target.points, gates[-1])
        src = _o3d().t.geometry.PointCloud(_tensor(finest.source.points))
        tgt = _o3d().t.geometry.PointCloud(_tensor(finest.target.points))
        est, scale = _estimator(cfg, finest, tgt, T, gates[-1])

        log: list[_Log] = []

        def record(m: Any) -> None:
            T_i = np.array(m["transformation"].numpy(), dtype=np.float64)
            log.append((int(m["scale_index"].item()), float(m["fitness"].item()), float(m["inlier_rmse"].item()),
                        T_i))

        res, singular = None, False
        try:
            res = treg.multi_scale_icp(src, tgt, _o3d().utility.DoubleVector(sizes), crit,
                                       _o3d().utility.DoubleVector(gates), _tensor(T), est, record)
        except RuntimeError as exc:
            msg = _ANSI.sub("", str(exc)).strip()
            if "Singular 6x6" not in msg:
                raise RegistrationError(f"Open3D tensor multi_scale_icp ({cfg.variant}) failed: {msg}") from None
            singular = True
        records = _records(log, T, _scale_sizes(src, sizes), scale, cfg.variant == "point_to_point")
        outcome = _outcome(res, singular, log, records, T, levels)
        ctx.level_started(finest)  # the inspector sees the finest level (no per-iteration states)
        return outcome


MAX_VISITS_PER_ITERATION = 5e7
"""Most neighbour visits one iteration of Open3D's tensor ICP may need at the finest scale."""
NS_PER_VISIT = 20.0
"""Measured cost of one visit (ns; the LiDAR pair at 5k-65k points and 0.3-1 m gates, 2 cores:
19-26 ns): the tensor pipeline's hybrid radius search lists every target point within the gate."""


def _refuse_slow_search(source: np.ndarray, target: np.ndarray, gate: float) -> None:
    """Refuse, before it starts, a registration whose radius search would take minutes.

    Open3D's tensor ICP visits every target point within the gate of each source point, every
    iteration: ``len(source) x k`` visits, ``k`` the target's mean neighbour count within the gate
    (measured on an even sample of 256 target points). At full resolution with a 1 m gate the
    LiDAR pair needs ~1.1e8 visits (about 2 s) per iteration and 85 s in all, where the legacy
    backend's 1-NN search takes under 2 s.
    """
    if len(source) * len(target) < MAX_VISITS_PER_ITERATION or not np.isfinite(gate):
        return
    from scipy.spatial import cKDTree

    sample = target[:: max(1, len(target) // 256)]
    k = float(np.mean(cKDTree(target).query_ball_point(sample, gate, return_length=True)))
    visits = len(source) * k
    if visits > MAX_VISITS_PER_ITERATION:
        per_iter = visits * NS_PER_VISIT * 1e-9
        raise RegistrationError(
            f"backend='open3d_tensor' would visit ~{visits:.2g} neighbours per iteration (its radius search lists "
            f"every target point within the {gate:g} m gate: {k:.0f} on average, for each of {len(source):,} source "
            f"points), about {per_iter:.1f} s per iteration on a 2-core machine; give a voxel size (e.g. "
            f"--voxel 0.25), a tighter max_correspondence_distance, or use backend='open3d' (a nearest-neighbour "
            f"search)"
        )


def _outcome(res: Any, singular: bool, log: list[_Log], records: list[IterationRecord], T: np.ndarray,
             levels: list[Level]) -> LevelOutcome:
    """Our outcome of Open3D's result (see "Stopping and what is reported" in the module docstring)."""
    n_iter = len(log)
    last = log[-1][3] if log else T  # the pose Open3D reached (its result may be replaced, see below)
    if not np.all(np.isfinite(last)):
        return LevelOutcome(T, criteria.BACKEND_NAN, records, n_iter, None)
    if singular:
        return LevelOutcome(last, criteria.SINGULAR, records, n_iter, None)
    T_new = np.asarray(res.transformation.numpy(), dtype=np.float64)
    if not np.all(np.isfinite(T_new)):
        return LevelOutcome(T, criteria.BACKEND_NAN, records, n_iter, None)
    if res.fitness <= 0.0:  # no correspondences left: Open3D returns the identity instead of its pose
        return LevelOutcome(last, criteria.TOO_FEW, records, n_iter, None)
    cs = res.correspondence_set.numpy().reshape(-1)
    sel = np.flatnonzero(cs >= 0)
    pairs = (sel, cs[sel].astype(np.intp))
    if sel.size < 6:
        return LevelOutcome(T_new, criteria.TOO_FEW, records, n_iter, pairs)
    if res.converged:
        stop = criteria.COST_CHANGE
    elif sum(1 for r in records if r.level == len(levels) - 1) >= levels[-1].max_iterations:
        stop = criteria.MAX_ITERATIONS
    else:  # not an exit of Open3D 0.20's loop; kept so that an unknown one is not called converged
        stop = criteria.BACKEND
    return LevelOutcome(T_new, stop, records, n_iter, pairs)


def _records(log: list[_Log], T0: np.ndarray, counts: list[int], scale: float | None,
             exact_cost: bool) -> list[IterationRecord]:
    """``IterationRecord``s from the callback's (scale, fitness, inlier_rmse, T after the update) tuples."""
    out = []
    prev = T0
    nan = float("nan")
    for lvl, fit, rmse, T_i in log:
        if np.all(np.isfinite(T_i)) and np.all(np.isfinite(prev)):
            st, sr = criteria.step_sizes(T_i @ np.linalg.inv(prev))
        else:
            st = sr = nan
        prev = T_i
        out.append(IterationRecord(lvl, rmse * rmse if exact_cost else nan, round(fit * counts[lvl]), st, sr, scale))
    return out


BACKENDS.register(Open3DTensorBackend())
