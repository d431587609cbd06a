"""The ICP loop, read top to bottom as the lesson's flowchart: associate, weight, solve, check, inspect.

``ICP.register`` prepares both clouds once (drop invalid points, crop, outlier removal, centre),
then runs each pyramid level (voxel size / stride, coarse to fine) with the configured backend
(our loop below, or Open3D / small_gicp from ``registration.backends``), and finally computes the
same diagnostics for every backend at the final pose.

Internally both clouds are centred (target points minus the target centroid, source points minus
the source centroid) so that rotations are linearised about the scene rather than about a far-away
origin: clouds with UTM-like coordinates register as well as clouds near zero, and the
translation / rotation blocks of the Hessian decouple. The pose is mapped back at the end.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import lie
from .._threads import single_blas_thread
from ..config.schema import ICPConfig, kernel_scale_floor, neighbours
from ..correspondences import make_matcher, mutual_mask
from ..preprocess import (
    centroid,
    crop_range,
    drop_invalid,
    gicp_covariances,
    o3d_gicp_covariances,
    o3d_normals,
    pca_normals,
    remove_statistical_outliers,
    scan_normals,
    stride,
    voxel_downsample,
)
from ..quality import analyse_degeneracy, covariance_from_hessian, evaluate_gates
from ..solvers import SOLVERS, Pairs, make_prior
from ..solvers.base import solve_increment
from ..solvers.gicp import inv_sym
from ..types import Cloud, IterationRecord, RegistrationError, Result
from ..viz.inspector import IterationState, NullInspector
from ..weighting import kernel_weights, mad_scale, normal_gate, trim
from . import criteria
from .multiscale import Level, build_levels

_BLAS_LIMIT_FROM = 20000  # points in the larger input cloud
_VARIANT_DIMS = {"point_to_line": (2,), "point_to_plane": (3,), "point_to_point": (2, 3), "gicp": (2, 3)}


def _translation(v: np.ndarray) -> np.ndarray:
    T = np.eye(v.size + 1)
    T[:-1, -1] = v
    return T


@dataclass
class _Prepared:
    """A cleaned, centred cloud, and how many points preparation dropped."""

    cloud: Cloud
    centroid: np.ndarray
    n_dropped: int


@dataclass
class LevelOutcome:
    """What one pyramid level's solve hands back to the loop (any backend).

    Attributes
    ----------
    T : (d+1, d+1) array
        Final centred pose of the level.
    stop_reason : str
        Why the level stopped (``icp.criteria`` names, or ``"backend_nan"`` etc.).
    records : list of IterationRecord
        Per-iteration history; may be empty when a backend reports none.
    iterations : int
        Iterations run (-1 when the backend does not report it).
    pairs : (sel, tidx) or None
        Correspondences at the final pose, when the backend has them (saves a search).
    matcher : object with ``match(query, max_distance)``, or None
        A nearest-neighbour index of the level's target the backend already built, for the
        diagnostics' search when ``pairs`` is None (saves building another).
    system : dict or None
        The minimised cost's own Gauss-Newton system at the final pose, from a backend that has it
        but no correspondences (small_gicp): ``H`` (k, k) in the coordinates of ``Result.hessian``
        (centred frame), ``sse`` (sum of squared residuals of the inliers) and ``n_inliers``. The
        diagnostics then use it instead of a search.
    fixed_point_test : bool
        The backend could not say whether it converged: the diagnostics decide, from the step one
        more Gauss-Newton iteration would take at the final pose with the final pairs
        (``"step_size"`` when below the tolerances, else ``"backend"``).
    """

    T: np.ndarray
    stop_reason: str
    records: list = field(default_factory=list)
    iterations: int = 0
    pairs: tuple[np.ndarray, np.ndarray] | None = None
    matcher: object = None
    system: dict | None = None
    fixed_point_test: bool = False


class ICP:
    """A configured ICP registration; ``register`` runs it on one pair.

    Parameters
    ----------
    config : ICPConfig
        The resolved configuration (see ``registration.config.resolve_config``).
    inspector : Inspector or None
        Receives ``on_level`` / ``on_iteration`` / ``on_result``; None (the default) costs nothing.
    """

    def __init__(self, config: ICPConfig, inspector=None) -> None:
        self.cfg = config
        self.solver = SOLVERS[config.variant]()
        # the null inspector is dropped here, so the loop builds no states for it at all
        self.inspector = None if isinstance(inspector, NullInspector) else inspector
        if config.backend == "native":
            self.backend = None
        else:
            from ..backends import get_backend

            self.backend = get_backend(config.backend)

    # ------------------------------------------------------------------ preparation
    def _prepare(self, cloud: Cloud, name: str) -> _Prepared:
        """Drop invalid points, crop by range, remove outliers, centre (once per cloud)."""
        cfg = self.cfg
        min_pts = lie.dof(cloud.dim)
        cloud, n_drop = drop_invalid(cloud, name, min_pts)
        cloud, n_crop = crop_range(cloud, cfg.min_range, cfg.max_range)
        n_out = 0
        if cfg.remove_outliers and len(cloud) > cfg.outlier_neighbors:
            cloud, n_out = remove_statistical_outliers(cloud, cfg.outlier_neighbors, cfg.outlier_std_ratio)
        if len(cloud) < min_pts:
            raise RegistrationError(f"{name} has {len(cloud)} points after preprocessing; at least {min_pts} needed")
        pts = cloud.points
        c = centroid(pts)
        if n_drop + n_crop + n_out > 0 and pts.base is None and pts.flags.owndata:
            # the points are the private copy a select above just made: centre them in place
            # (saves an allocation and a pass, ~0.3 ms for 70k points)
            pts.setflags(write=True)
            pts -= c
            centred = pts
        else:
            centred = pts - c
        centred.setflags(write=False)  # fresh array: the Cloud takes it without a copy
        return _Prepared(cloud.with_(points=centred), c, n_drop + n_crop + n_out)

    def _features(self, cloud: Cloud, want_normals: bool, want_cov: bool, voxelised: bool = False) -> Cloud:
        """Normals (target of point-to-line/plane, both clouds for the normal gate) and covariances."""
        cfg = self.cfg
        changes = {}
        if want_normals and cloud.normals is None:
            use_scan = cfg.normals == "scan" or (cfg.normals == "auto" and cloud.ordered and cloud.dim == 2)
            if use_scan:
                if not cloud.ordered:
                    raise RegistrationError("normals='scan' needs an ordered scan; use normals='pca'")
                normals, quality = scan_normals(cloud)
            elif cloud.dim == 3 and cfg.min_linearity == 0.0:
                normals, quality = o3d_normals(cloud.points, neighbours(cfg, 3, voxelised)), None
            else:
                normals, quality = pca_normals(cloud.points, neighbours(cfg, cloud.dim, voxelised))
            changes["normals"] = normals
            if cfg.min_linearity > 0.0 and quality is not None:
                cloud = cloud.with_(**changes).select(quality >= cfg.min_linearity)
                changes = {}
        if want_cov and cloud.covariances is None:
            if cloud.dim == 3:
                changes["covariances"] = o3d_gicp_covariances(cloud.points, neighbours(cfg, 3, voxelised))
            else:
                changes["covariances"] = gicp_covariances(cloud.points, neighbours(cfg, cloud.dim, voxelised))
        return cloud.with_(**changes) if changes else cloud

    def _level_clouds(self, src: Cloud, tgt: Cloud, level: Level, cache: dict) -> tuple[Cloud, Cloud]:
        """The level's clouds: voxel-downsampled (features computed after), then strided."""
        key = level.voxel_size
        if key not in cache:
            pair, handles = [], []
            # a backend may estimate the features itself and keep its own objects (small_gicp)
            backend_features = getattr(self.backend, "features", None)
            for cloud, is_target in ((src, False), (tgt, True)):
                c = cloud if key is None else voxel_downsample(cloud, key)
                if len(c) < lie.dof(c.dim):
                    raise RegistrationError(
                        f"{'target' if is_target else 'source'} has {len(c)} points at voxel size {key}; "
                        "use a smaller voxel_size"
                    )
                s = self.solver
                want_normals = (is_target and s.needs_normals) or self.cfg.normal_gate_deg is not None
                if backend_features is not None:
                    c, h = backend_features(self, c, want_normals, s.needs_covariances, key is not None, is_target)
                else:
                    c, h = self._features(c, want_normals, s.needs_covariances, key is not None), None
                pair.append(c)
                handles.append(h)
            cache[key] = tuple(pair)
            cache[("handles", key)] = tuple(handles)
        s_l, t_l = cache[key]
        return stride(s_l, level.stride), stride(t_l, level.stride)

    # ------------------------------------------------------------------ one association
    def _associate(self, matcher, src: Cloud, tgt: Cloud, T: np.ndarray, dmax):
        """Associate and gate at pose ``T``: returns (src_t, kept source idx, their target idx)."""
        cfg = self.cfg
        d = src.dim
        src_t = src.points @ T[:d, :d].T + T[:d, d]
        dist, idx = matcher.match(src_t, dmax)
        valid = idx >= 0
        if cfg.normal_gate_deg is not None:
            ok = np.zeros_like(valid)
            sel = np.flatnonzero(valid)
            ok[sel] = normal_gate(src.normals[sel] @ T[:d, :d].T, tgt.normals[idx[sel]], cfg.normal_gate_deg)
            valid &= ok
        if cfg.mutual:
            valid &= mutual_mask(src_t, tgt.points, idx)
        sel = np.flatnonzero(valid)
        if cfg.trim_ratio < 1.0:
            sel = trim(sel, dist[sel], cfg.trim_ratio)
        return src_t, sel, idx[sel]

    def _pairs(self, src: Cloud, tgt: Cloud, src_t, sel, tidx, T, packed: np.ndarray | None = None) -> Pairs:
        """The solver's pairs; ``packed`` (M, 2d) = target ``[points | normals]``: one gather for both."""
        if packed is not None:
            g = packed[tidx]
            d = src.dim
            return Pairs(src_t[sel], g[:, :d], g[:, d:], None)
        info = None
        if self.solver.needs_covariances:
            d = src.dim
            R = T[:d, :d]
            C = tgt.covariances[tidx] + R @ src.covariances[sel] @ R.T
            # a tiny ridge keeps user-supplied singular covariances (exact planes) invertible;
            # our plane-regularised ones (eigenvalues eps, 1, 1) are far from it
            info = inv_sym(C + 1e-9 * np.eye(d))
        normals = tgt.normals[tidx] if self.solver.needs_normals else None
        return Pairs(src_t[sel], tgt.points[tidx], normals, info)

    def _weights(self, r: np.ndarray, floor: float) -> tuple[np.ndarray, float | None]:
        cfg = self.cfg
        if cfg.kernel == "none":
            return np.ones_like(r), None
        scale = cfg.kernel_scale
        if scale is None:
            scale = mad_scale(r, cfg.kernel, floor)
        return kernel_weights(r, cfg.kernel, scale), scale

    # ------------------------------------------------------------------ the loop
    def register(
        self,
        source: Cloud,
        target: Cloud,
        init: np.ndarray | None = None,
        prior_pose: np.ndarray | None = None,
        prior_information: np.ndarray | None = None,
    ) -> Result:
        """Register ``source`` onto ``target``.

        Parameters
        ----------
        source, target : Cloud
            Clouds in their own frames, same dimension d.
        init : (d+1, d+1) array or None
            Initial ``T_target_source`` (e.g. from odometry); identity when None.
        prior_pose, prior_information : optional
            A prior on ``T_target_source`` and its (k, k) information matrix, in the coordinates
            of ``Result.hessian`` (added to every Gauss-Newton step, see ``solvers.prior``).

        Returns
        -------
        Result
        """
        # our loop on large clouds: one BLAS thread (see registration._threads); elsewhere the
        # ~0.6 ms of switching OpenBLAS's thread count and back costs more than it saves
        if self.backend is None and max(len(source), len(target)) >= _BLAS_LIMIT_FROM:
            with single_blas_thread():
                return self._register(source, target, init, prior_pose, prior_information)
        return self._register(source, target, init, prior_pose, prior_information)

    def _register(self, source, target, init, prior_pose, prior_information) -> Result:
        cfg = self.cfg
        if source.dim != target.dim:
            raise RegistrationError(f"source is {source.dim}D but target is {target.dim}D")
        d = source.dim
        k = lie.dof(d)
        if d not in _VARIANT_DIMS[cfg.variant]:
            other = "point_to_plane" if d == 3 else "point_to_line"
            raise RegistrationError(
                f"variant {cfg.variant} is for {_VARIANT_DIMS[cfg.variant][0]}D data; this is {d}D (try {other})"
            )
        T0 = np.eye(d + 1) if init is None else np.asarray(init, dtype=float)
        if T0.shape != (d + 1, d + 1) or not lie.is_rigid(T0):
            raise RegistrationError(f"init must be a rigid {d + 1}x{d + 1} transform")

        if self.backend is not None and prior_pose is not None:
            raise RegistrationError(f"prior_pose is only supported by the native backend, not {cfg.backend}")
        src = self._prepare(source, "source")
        tgt = self._prepare(target, "target")
        # centred pose: T_c = Tr(-c_t) T Tr(c_s)
        to_c = _translation(-tgt.centroid)
        from_c = _translation(src.centroid)
        T = to_c @ T0 @ from_c
        prior_add = None
        if cfg.tikhonov > 0.0 or prior_pose is not None:
            prior_c = None if prior_pose is None else to_c @ np.asarray(prior_pose, float) @ from_c
            info = None if prior_information is None else np.asarray(prior_information, float)
            if info is not None and info.shape != (k, k):
                raise RegistrationError(f"prior_information must be {k}x{k}")
            if prior_c is not None and info is None:
                raise RegistrationError("prior_pose needs prior_information")
            prior_add = make_prior(cfg.tikhonov, T, prior_c, info)
        sensor_origin = -tgt.centroid  # the target sensor's origin in centred coordinates

        history: list[IterationRecord] = []
        n_iter = 0
        cache: dict = {}
        outcome = None
        src_l = tgt_l = matcher = None
        levels = build_levels(cfg)
        if self.backend is not None and hasattr(self.backend, "run_pyramid"):
            # a backend that runs the whole coarse-to-fine pyramid itself (Open3D's multi_scale_icp)
            # gets the prepared full clouds; the diagnostics below still use our finest level
            outcome = self.backend.run_pyramid(self, levels, src.cloud, tgt.cloud, T, cache=cache)
            src_l, tgt_l = self._level_clouds(src.cloud, tgt.cloud, levels[-1], cache)
            if self.inspector is not None:  # the inspector sees the finest level (no per-iteration states)
                self.inspector.on_level(len(levels) - 1, src_l, tgt_l, source_centroid=src.centroid,
                                        target_centroid=tgt.centroid)
            T = outcome.T
            history.extend(outcome.records)
            n_iter = outcome.iterations
            levels_to_run = []
        else:
            levels_to_run = levels
        for li, level in enumerate(levels_to_run):
            src_l, tgt_l = self._level_clouds(src.cloud, tgt.cloud, level, cache)
            if self.inspector is not None:
                self.inspector.on_level(li, src_l, tgt_l, source_centroid=src.centroid, target_centroid=tgt.centroid)
            if self.backend is None:
                matcher = make_matcher(cfg.correspondence, tgt_l, cfg.projective_window, sensor_origin, cfg)
                outcome = self._run_level(li, level, matcher, src_l, tgt_l, T, prior_add, len(history),
                                          tgt.centroid, from_c)
            else:
                matcher = None
                if hasattr(self.backend, "features"):  # the level's backend objects (features were for stride 1)
                    handles = cache[("handles", level.voxel_size)] if level.stride == 1 else None
                    outcome = self.backend.run_level(self, li, level, src_l, tgt_l, T, handles=handles)
                else:
                    outcome = self.backend.run_level(self, li, level, src_l, tgt_l, T)
            T = outcome.T
            history.extend(outcome.records)
            n_iter = -1 if (n_iter < 0 or outcome.iterations < 0) else n_iter + outcome.iterations

        T_final = _translation(tgt.centroid) @ T @ lie.inverse(from_c)
        result = self._diagnose(
            src_l, tgt_l, matcher, levels[-1], T, T_final, T0, outcome, history, n_iter, src, tgt, sensor_origin
        )
        if self.inspector is not None:
            self.inspector.on_result(result)
        return result

    def _run_level(self, li, level, matcher, src_l, tgt_l, T, prior_add, it0, c_t, from_c) -> LevelOutcome:
        """Our loop at one level: associate -> weight -> solve -> check, until a criterion stops it."""
        cfg = self.cfg
        k = lie.dof(src_l.dim)
        insp = self.inspector
        dmax = level.max_correspondence_distance
        records: list[IterationRecord] = []
        prev_cost = np.inf
        prev_dT = None
        stop = criteria.MAX_ITERATIONS
        sel = tidx = None
        if insp is not None:  # centred pose -> T_target_source
            to_world, from_centred = _translation(c_t), lie.inverse(from_c)
        packed = None
        if self.solver.needs_normals and not self.solver.needs_covariances:
            packed = np.hstack([tgt_l.points, tgt_l.normals])  # one gather per iteration instead of two
        floor_start, floor_end = kernel_scale_floor(cfg, level.voxel_size)
        if li > 0:  # later levels start near the solution: no annealing (see kernel_scale_floor)
            floor_start = floor_end
        for _ in range(level.max_iterations):
            # associate (distance gate inside the search; normal gate, mutual check, trimming)
            src_t, sel, tidx = self._associate(matcher, src_l, tgt_l, T, dmax)
            if sel.size < k:
                stop = criteria.TOO_FEW
                break
            pairs = self._pairs(src_l, tgt_l, src_t, sel, tidx, T, packed)
            # weight (IRLS kernel; gates and trimming already removed the zero-weight pairs)
            r = self.solver.residuals(pairs)
            w, scale = self._weights(r, max(floor_end, floor_start * 0.5 ** len(records)))
            wsum = float(w.sum())
            if wsum <= 0.0:
                stop = criteria.TOO_FEW
                break
            cost = float(w @ (r * r)) / wsum
            # solve
            prior = None if prior_add is None else (lambda H, g, _T=T: prior_add(H, g, _T))
            dT = self.solver.step(pairs, w, prior, r)
            if dT is None:
                stop = criteria.SINGULAR
                break
            T = dT @ T
            # check
            reason, st, sr = criteria.check(dT, prev_dT, cost, prev_cost, cfg)
            records.append(IterationRecord(li, cost, int(sel.size), st, sr, scale))
            if insp is not None:
                T_world = to_world @ T @ from_centred
                insp.on_iteration(
                    IterationState(li, it0 + len(records) - 1, T_world, sel, tidx, w, r, cost, scale, st, sr)
                )
            prev_cost, prev_dT = cost, dT
            if reason is not None:
                stop = reason
                break
        # after a step below the tolerances the last correspondences are those of the final pose
        # up to that step: the diagnostics re-score them instead of searching again
        keep = stop in (criteria.STEP_SIZE, criteria.CYCLE) and sel is not None
        return LevelOutcome(T, stop, records, len(records), (sel, tidx) if keep else None)

    # ------------------------------------------------------------------ inspect
    def _diagnose(self, src, tgt, matcher, level, T, T_final, T0, outcome, history, n_iter,
                  src_p, tgt_p, origin) -> Result:
        """Quality statistics at the final pose on the finest level's clouds (what was minimised).

        The correspondences are a fresh association at the final pose, or, when the loop stopped
        on a step below the tolerances, those of its last iteration (re-scored at the final pose).
        """
        cfg = self.cfg
        k = lie.dof(src.dim)
        stop_reason = outcome.stop_reason
        if outcome.system is not None:
            return self._diagnose_system(src, tgt, T, T_final, T0, outcome, history, n_iter, src_p, tgt_p)
        if outcome.pairs is not None:
            sel, tidx = outcome.pairs
            src_t = src.points @ T[: src.dim, : src.dim].T + T[: src.dim, src.dim]
        else:
            if matcher is None:
                matcher = outcome.matcher
            if matcher is None:
                matcher = make_matcher(cfg.correspondence, tgt, cfg.projective_window, origin, cfg)
            src_t, sel, tidx = self._associate(matcher, src, tgt, T, level.max_correspondence_distance)
        if sel.size >= 1:
            pairs = self._pairs(src, tgt, src_t, sel, tidx, T)
            r = self.solver.residuals(pairs)
            w, _ = self._weights(r, kernel_scale_floor(cfg, level.voxel_size)[1])
            inl = w > 0
            H, g = self.solver.linearize(pairs, w, r)
            if outcome.fixed_point_test:
                stop_reason = criteria.fixed_point(solve_increment(H, g, None), cfg)
            n_in = int(inl.sum())
            rmse = float(np.sqrt(np.mean(r[inl] ** 2))) if n_in else float("inf")
            s_in = pairs.src[inl]
            L = float(np.sqrt(np.einsum("ij,ij->", s_in, s_in) / n_in)) if n_in else 1.0
            deg = analyse_degeneracy(H, L, cfg.degeneracy_threshold)
            cov, sigma2 = covariance_from_hessian(H, r, w, (deg.eigenvalues, deg.eigenvectors))
        else:
            H = np.zeros((k, k))
            n_in, rmse, L = 0, float("inf"), 1.0
            cov, sigma2 = np.full((k, k), np.inf), float("inf")
            deg = analyse_degeneracy(H, L, cfg.degeneracy_threshold)
        return self._result(T_final, T0, stop_reason, history, n_iter, n_in, rmse, H, deg, cov, sigma2,
                            src, tgt, src_p, tgt_p)

    def _diagnose_system(self, src, tgt, T, T_final, T0, outcome, history, n_iter, src_p, tgt_p) -> Result:
        """Diagnostics from a backend's own Gauss-Newton system (``LevelOutcome.system``), no search.

        ``rotation_scale`` is then the RMS distance of *all* the level's aligned source points from
        the linearisation point (the inliers are not known): 15.6 m against the inliers' 13.9 m on
        the lidar pair at 0.25 m, point-to-point with a 1 m gate.
        """
        cfg = self.cfg
        k = lie.dof(src.dim)
        sysd = outcome.system
        H = np.asarray(sysd["H"], dtype=float)
        n_in = int(sysd["n_inliers"])
        sse = float(sysd["sse"])
        rmse = float(np.sqrt(sse / n_in)) if n_in else float("inf")
        d = src.dim
        src_t = src.points @ T[:d, :d].T + T[:d, d]
        L = float(np.sqrt(np.mean(np.einsum("ij,ij->i", src_t, src_t))))
        deg = analyse_degeneracy(H, L, cfg.degeneracy_threshold)
        cov, sigma2 = covariance_from_hessian(H, None, None, (deg.eigenvalues, deg.eigenvectors),
                                              sigma2=sse / max(n_in - k, 1.0))
        return self._result(T_final, T0, outcome.stop_reason, history, n_iter, n_in, rmse, H, deg, cov, sigma2,
                            src, tgt, src_p, tgt_p)

    def _result(self, T_final, T0, stop_reason, history, n_iter, n_in, rmse, H, deg, cov, sigma2,
                src, tgt, src_p, tgt_p) -> Result:
        """The frozen ``Result``, with the quality gates evaluated."""
        cfg = self.cfg
        fitness = n_in / max(len(src), 1)
        verdict = evaluate_gates(
            cfg.quality,
            n_inliers=n_in,
            fitness=fitness,
            rmse=rmse,
            condition_number=deg.condition_number,
            n_degenerate=deg.degenerate_directions.shape[0],
            T_init=T0,
            T_final=T_final,
        )
        return Result(
            T_target_source=T_final,
            converged=stop_reason in criteria.CONVERGED_REASONS,
            stop_reason=stop_reason,
            iterations=n_iter,
            history=tuple(history),
            n_inliers=n_in,
            fitness=fitness,
            inlier_rmse=rmse,
            hessian=H,
            linearization_point=tgt_p.centroid,
            eigenvalues=deg.eigenvalues,
            eigenvectors=deg.eigenvectors,
            condition_number=deg.condition_number,
            rotation_scale=deg.rotation_scale,
            degenerate_directions=deg.degenerate_directions,
            covariance=cov,
            sigma2=sigma2,
            quality=verdict,
            n_source=len(src),
            n_target=len(tgt),
            n_dropped_source=src_p.n_dropped,
            n_dropped_target=tgt_p.n_dropped,
            variant=cfg.variant,
            backend=cfg.backend,
        )
