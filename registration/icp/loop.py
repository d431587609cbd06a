"""The ICP loop, read top to bottom as the lesson's flowchart: associate, weight, solve, check, inspect.

Internally both clouds are centred (target points minus the target centroid, source points minus
the source centroid) so that rotations are linearised about the scene rather than about a far-away
origin: clouds with UTM-like coordinates register as well as clouds near zero, and the
translation / rotation blocks of the Hessian decouple. The pose is mapped back at the end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import lie
from ..config.schema import ICPConfig
from ..correspondences import make_matcher, mutual_mask
from ..preprocess import drop_invalid, gicp_covariances, pca_normals, scan_normals, stride
from ..quality import analyse_degeneracy, covariance_from_hessian, evaluate_gates
from ..solvers import SOLVERS, Pairs, make_prior
from ..types import Cloud, IterationRecord, RegistrationError, Result
from ..viz.inspector import IterationState
from ..weighting import kernel_weights, mad_scale, normal_gate, trim
from . import criteria
from .multiscale import build_levels

_VARIANT_DIMS = {"point_to_line": (2,), "point_to_plane": (3,), "point_to_point": (2, 3), "gicp": (2, 3)}


def _translation(v: np.ndarray) -> np.ndarray:
    T = np.eye(v.size + 1)
    T[:-1, -1] = v
    return T


@dataclass
class _Prepared:
    """A cloud ready for the loop: centred points plus the features the variant needs."""

    cloud: Cloud  # centred
    centroid: np.ndarray
    n_dropped: int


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
        self.inspector = inspector

    # ------------------------------------------------------------------ preparation
    def _features(self, cloud: Cloud, want_normals: bool, want_cov: bool) -> Cloud:
        cfg = self.cfg
        changes = {}
        if want_normals and cloud.normals is None:
            use_scan = cfg.normals == "scan" or (cfg.normals == "auto" and cloud.ordered and cloud.dim == 2)
            if use_scan:
                if not cloud.ordered:
                    raise RegistrationError("normals='scan' needs an ordered scan; use normals='pca'")
                normals, quality = scan_normals(cloud)
            else:
                normals, quality = pca_normals(cloud.points, cfg.normal_k)
            changes["normals"] = normals
            if cfg.min_linearity > 0.0:
                keep = quality >= cfg.min_linearity
                cloud = cloud.with_(**changes).select(keep)
                changes = {}
        if want_cov and cloud.covariances is None:
            changes["covariances"] = gicp_covariances(cloud.points, cfg.normal_k)
        return cloud.with_(**changes) if changes else cloud

    def _prepare(self, cloud: Cloud, name: str, is_target: bool) -> _Prepared:
        min_pts = lie.dof(cloud.dim)
        cloud, n_drop = drop_invalid(cloud, name, min_pts)
        s = self.solver
        want_normals = (is_target and s.needs_normals) or self.cfg.normal_gate_deg is not None
        cloud = self._features(cloud, want_normals, s.needs_covariances)
        if len(cloud) < min_pts:
            raise RegistrationError(f"{name} has {len(cloud)} usable points; at least {min_pts} are needed")
        c = cloud.points.mean(axis=0)
        return _Prepared(cloud.with_(points=cloud.points - c), c, n_drop)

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

    def _pairs(self, src: Cloud, tgt: Cloud, src_t, sel, tidx, T) -> Pairs:
        info = None
        if self.solver.needs_covariances:
            d = src.dim
            R = T[:d, :d]
            C = tgt.covariances[tidx] + R @ src.covariances[sel] @ R.T
            info = np.linalg.inv(C)
        normals = tgt.normals[tidx] if self.solver.needs_normals else None
        return Pairs(src_t[sel], tgt.points[tidx], normals, info)

    def _weights(self, r: np.ndarray) -> tuple[np.ndarray, float | None]:
        cfg = self.cfg
        if cfg.kernel == "none":
            return np.ones_like(r), None
        scale = cfg.kernel_scale
        if scale is None:
            scale = mad_scale(r, cfg.kernel, cfg.kernel_scale_min)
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
        cfg = self.cfg
        if source.dim != target.dim:
            raise RegistrationError(f"source is {source.dim}D but target is {target.dim}D")
        d = source.dim
        if d not in _VARIANT_DIMS[cfg.variant]:
            other = "point_to_plane" if d == 3 else "point_to_line"
            raise RegistrationError(f"variant {cfg.variant} is for {_VARIANT_DIMS[cfg.variant][0]}D data; "
                                    f"this is {d}D (try {other})")
        T0 = np.eye(d + 1) if init is None else np.asarray(init, dtype=float)
        if T0.shape != (d + 1, d + 1) or not lie.is_rigid(T0):
            raise RegistrationError(f"init must be a rigid {d + 1}x{d + 1} transform")

        src = self._prepare(source, "source", is_target=False)
        tgt = self._prepare(target, "target", is_target=True)
        # centred pose: T_c = Tr(-c_t) T Tr(c_s)
        to_c = _translation(-tgt.centroid)
        from_c = _translation(src.centroid)
        T = to_c @ T0 @ from_c
        prior_add = None
        if cfg.tikhonov > 0.0 or prior_pose is not None:
            prior_c = None if prior_pose is None else to_c @ np.asarray(prior_pose, float) @ from_c
            info = None if prior_information is None else np.asarray(prior_information, float)
            if info is not None and info.shape != (lie.dof(d), lie.dof(d)):
                raise RegistrationError(f"prior_information must be {lie.dof(d)}x{lie.dof(d)}")
            if prior_c is not None and info is None:
                raise RegistrationError("prior_pose needs prior_information")
            prior_add = make_prior(cfg.tikhonov, T, prior_c, info)
        k = lie.dof(d)
        sensor_origin = -tgt.centroid  # the target sensor's origin in centred coordinates

        history: list[IterationRecord] = []
        stop = criteria.MAX_ITERATIONS
        insp = self.inspector
        levels = build_levels(cfg)
        for li, level in enumerate(levels):
            src_l = stride(src.cloud, level.stride)
            tgt_l = stride(tgt.cloud, level.stride)
            matcher = make_matcher(cfg.correspondence, tgt_l, cfg.projective_window, sensor_origin)
            if insp is not None:
                insp.on_level(li, src_l, tgt_l)
            dmax = level.max_correspondence_distance
            prev_cost = np.inf
            prev_dT = None
            stop = criteria.MAX_ITERATIONS
            for _ in range(level.max_iterations):
                # associate (distance gate inside the search; normal gate, mutual check, trimming)
                src_t, sel, tidx = self._associate(matcher, src_l, tgt_l, T, dmax)
                if sel.size < k:
                    stop = criteria.TOO_FEW
                    break
                pairs = self._pairs(src_l, tgt_l, src_t, sel, tidx, T)
                # weight (IRLS kernel; gates and trimming already removed the zero-weight pairs)
                r = self.solver.residuals(pairs)
                w, scale = self._weights(r)
                wsum = float(w.sum())
                if wsum <= 0.0:
                    stop = criteria.TOO_FEW
                    break
                cost = float(w @ (r * r)) / wsum
                # solve
                Tcur = T
                prior = None if prior_add is None else (lambda H, g, _T=Tcur: prior_add(H, g, _T))
                dT = self.solver.step(pairs, w, prior)
                if dT is None:
                    stop = criteria.SINGULAR
                    break
                T = dT @ T
                # check
                reason, st, sr = criteria.check(dT, prev_dT, cost, prev_cost, cfg)
                history.append(IterationRecord(li, cost, int(sel.size), st, sr, scale))
                if insp is not None:
                    insp.on_iteration(
                        IterationState(li, len(history) - 1, _translation(tgt.centroid) @ T @ lie.inverse(from_c),
                                       sel, tidx, w, r, cost, scale, st, sr)
                    )
                prev_cost, prev_dT = cost, dT
                if reason is not None:
                    stop = reason
                    break

        T_final = _translation(tgt.centroid) @ T @ lie.inverse(from_c)
        result = self._diagnose(src.cloud, tgt.cloud, T, T_final, T0, stop, history, src, tgt, sensor_origin)
        if insp is not None:
            insp.on_result(result)
        return result

    # ------------------------------------------------------------------ inspect
    def _diagnose(self, src: Cloud, tgt: Cloud, T, T_final, T0, stop, history, src_p, tgt_p, origin) -> Result:
        """Quality statistics at the final pose, on the full-resolution clouds."""
        cfg = self.cfg
        d = src.dim
        k = lie.dof(d)
        matcher = make_matcher(cfg.correspondence, tgt, cfg.projective_window, origin)
        src_t, sel, tidx = self._associate(matcher, src, tgt, T, cfg.max_correspondence_distance)
        if sel.size >= 1:
            pairs = self._pairs(src, tgt, src_t, sel, tidx, T)
            r = self.solver.residuals(pairs)
            w, _ = self._weights(r)
            inl = w > 0
            H, _ = self.solver.linearize(pairs, w)
            n_in = int(inl.sum())
            rmse = float(np.sqrt(np.mean(r[inl] ** 2))) if n_in else float("inf")
            L = float(np.sqrt(np.mean(np.sum(pairs.src[inl] ** 2, axis=1)))) if n_in else 1.0
            cov, sigma2 = covariance_from_hessian(H, r, w)
        else:
            H = np.zeros((k, k))
            n_in, rmse, L = 0, float("inf"), 1.0
            cov, sigma2 = np.full((k, k), np.inf), float("inf")
        deg = analyse_degeneracy(H, L, cfg.degeneracy_threshold)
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
            converged=stop in criteria.CONVERGED_REASONS,
            stop_reason=stop,
            iterations=len(history),
            history=tuple(history),
            n_inliers=n_in,
            fitness=fitness,
            inlier_rmse=rmse,
            hessian=H,
            linearization_point=tgt_p.centroid,
            eigenvalues=deg.eigenvalues,
            eigenvectors=deg.eigenvectors,
            condition_number=deg.condition_number,
            degenerate_directions=deg.degenerate_directions,
            rotation_scale=deg.rotation_scale,
            covariance=cov,
            sigma2=sigma2,
            quality=verdict,
            n_source=len(src),
            n_target=len(tgt),
            n_dropped_source=src_p.n_dropped,
            n_dropped_target=tgt_p.n_dropped,
            variant=cfg.variant,
        )
