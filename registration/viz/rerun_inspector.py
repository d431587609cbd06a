"""Step-by-step inspection of a registration in the Rerun viewer (``rerun-sdk``).

``RerunInspector`` implements the inspector protocol (``registration.icp.hooks``) for 2D and 3D
clouds and logs, for every ICP iteration, everything needed to replay the registration: the clouds,
the correspondences, the residual distribution, the convergence scalars and, at the end, the
Hessian's eigen-directions, the covariance and the quality verdict::

    from registration import align
    from registration.viz.rerun_inspector import RerunInspector

    with RerunInspector("run.rrd") as insp:          # or RerunInspector(spawn=True) for a live viewer
        result = align(source, target, config="point_to_plane", inspector=insp)

Timelines
---------
``iteration`` (sequence: the iteration's index over the whole run, all pyramid levels) and
``level`` (sequence: the pyramid level). Both carry ``timeline_prefix``: with
``timeline_prefix="pair007/"`` they are ``pair007/iteration`` and ``pair007/level``. Several
registrations go into one recording with ``start_pair(name)`` before each (or one inspector per pair
sharing a ``recording``, each with its own ``timeline_prefix`` or ``entity_prefix``); every pair
then has its own timelines (``separate_pairs="timelines"``, the default) or its own entity subtree
``pairs/<name>/`` on shared timelines (``separate_pairs="entities"``, for large studies), and a
``pair`` timeline (sequence: the pair's index) on which everything of pair ``i`` is also logged at
``pair = i``, so that scrubbing ``pair`` shows each pair's final state and the ``study/*`` scalars
(never prefixed by the pair) plot the outcome across pairs.

Entity paths
------------
All paths below are module constants (``ENTITY_*``), prefixed by ``entity_prefix`` (default empty).
"Target frame" means the target cloud's own coordinates (minus ``origin`` when one is set).

======================================  ==============  =========  ==========================================
path                                    archetype       when       content
======================================  ==============  =========  ==========================================
``world/target``                        Points2D/3D     per level  the level's target cloud, target frame
``world/source``                        Points2D/3D     per iter.  the level's source cloud at the iteration's
                                                                   pose ``T_target_source``
``world/unmatched``                     Points2D/3D     per iter.  source points without a kept pair (beyond
                                                                   the distance gate, or removed by the normal
                                                                   gate, mutual check or trimming)
``world/correspondences/kept``          LineStrips      per iter.  kept pairs with weight > 0, source end at the
                                                                   new pose, coloured by weight (red 0 -> green
                                                                   max); at most ``max_correspondences`` drawn
``world/correspondences/rejected``      LineStrips      per iter.  kept pairs whose kernel weight is 0 (e.g. Tukey)
``world/pose``                          Arrows2D/3D     per iter.  the source frame's axes at ``T_target_source``
``world/hessian/eigen_translation``     Arrows2D/3D     final      translation part of the scaled Hessian's
                                                                   eigenvectors at the aligned source centroid,
                                                                   length ``arrow_length * sqrt(l_i / l_max)``
``world/hessian/eigen_rotation``        Arrows3D        final      (3D) rotation axes of the same eigenvectors
``world/hessian/degenerate``            Arrows2D/3D     final      degenerate directions (translation part, and
                                                                   in 3D the rotation axis), full length, red
``world/covariance``                    LineStrips2D /  final      ``covariance_sigma``-sigma ellipse (ellipsoid)
                                        Ellipsoids3D               of the covariance's translation block, at
                                                                   the linearisation point
``residuals/histogram``                 BarChart        per iter.  histogram of the kept pairs' residuals
                                                                   (``abscissa`` = bin centres)
``metrics/cost``                        Scalars         per iter.  weighted mean squared residual
``metrics/inliers``                     Scalars         per iter.  kept pairs
``metrics/zero_weight``                 Scalars         per iter.  kept pairs with weight 0
``metrics/step_translation``            Scalars         per iter.  increment's translation (m)
``metrics/step_rotation``               Scalars         per iter.  increment's rotation (rad)
``metrics/kernel_scale``                Scalars         per iter.  robust-kernel scale (only with a kernel)
``pose/T_target_source``                AnyValues       per iter.  component ``T_target_source``: the pose,
                                                                   row-major, float64, (d+1)^2 values
``pose/final``                          AnyValues       final      same component: ``Result.T_target_source``
``diagnostics/eigenvalues``             BarChart        final      scaled Hessian eigenvalues / the largest
``diagnostics/quality``                 TextLog         final      PASS/FAIL and the failed gates (WARN level)
``diagnostics/summary``                 AnyValues       final      converged, stop_reason, iterations,
                                                                   n_inliers, fitness, inlier_rmse,
                                                                   condition_number
``log``                                 TextLog         any        level starts, notes (e.g. estimated centroids)
``study/{fitness,inlier_rmse,...}``      Scalars         final      fitness, inlier_rmse, iterations, converged
                                                                   (0/1), on the ``pair`` timeline only
======================================  ==============  =========  ==========================================

Frames and centroids
--------------------
The loop hands ``on_level`` the level's clouds *centred* (source minus the source centroid, target
minus the target centroid), while ``IterationState.T_target_source`` is in the real target frame.
Drawing both in the target frame needs the two centroids. They are taken, in this order, from
``on_level(..., source_centroid=, target_centroid=)`` keywords, from ``IterationState`` attributes of
the same names, or from ``set_centroids``. When none of these gives them (the loop as it stands),
the geometry of the run is held back and logged at ``on_result``: the target centroid is then
``Result.linearization_point`` (exact) and the source centroid is recovered from the last iteration's
pairs through the translation normal equations of the minimised metric (exact up to the last step's
size; biased by a ``tikhonov`` term or a pose prior); a ``log`` entry says so. Scalars, the pose and
the histograms are streamed live in every case.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..solvers.base import twist_scales

__all__ = [
    "RerunInspector",
    "estimate_source_centroid",
    "ENTITY_TARGET",
    "ENTITY_SOURCE",
    "ENTITY_UNMATCHED",
    "ENTITY_CORR_KEPT",
    "ENTITY_CORR_REJECTED",
    "ENTITY_POSE_AXES",
    "ENTITY_EIGEN_TRANSLATION",
    "ENTITY_EIGEN_ROTATION",
    "ENTITY_DEGENERATE",
    "ENTITY_COVARIANCE",
    "ENTITY_RESIDUALS",
    "ENTITY_COST",
    "ENTITY_INLIERS",
    "ENTITY_ZERO_WEIGHT",
    "ENTITY_STEP_TRANSLATION",
    "ENTITY_STEP_ROTATION",
    "ENTITY_KERNEL_SCALE",
    "ENTITY_POSE",
    "ENTITY_FINAL_POSE",
    "ENTITY_EIGENVALUES",
    "ENTITY_QUALITY",
    "ENTITY_SUMMARY",
    "ENTITY_LOG",
    "ENTITY_STUDY",
    "POSE_COMPONENT",
    "TIMELINE_ITERATION",
    "TIMELINE_LEVEL",
    "TIMELINE_PAIR",
]

# ----------------------------------------------------------------------------- entity paths
ENTITY_TARGET = "world/target"
ENTITY_SOURCE = "world/source"
ENTITY_UNMATCHED = "world/unmatched"
ENTITY_CORR_KEPT = "world/correspondences/kept"
ENTITY_CORR_REJECTED = "world/correspondences/rejected"
ENTITY_POSE_AXES = "world/pose"
ENTITY_EIGEN_TRANSLATION = "world/hessian/eigen_translation"
ENTITY_EIGEN_ROTATION = "world/hessian/eigen_rotation"
ENTITY_DEGENERATE = "world/hessian/degenerate"
ENTITY_COVARIANCE = "world/covariance"
ENTITY_RESIDUALS = "residuals/histogram"
ENTITY_COST = "metrics/cost"
ENTITY_INLIERS = "metrics/inliers"
ENTITY_ZERO_WEIGHT = "metrics/zero_weight"
ENTITY_STEP_TRANSLATION = "metrics/step_translation"
ENTITY_STEP_ROTATION = "metrics/step_rotation"
ENTITY_KERNEL_SCALE = "metrics/kernel_scale"
ENTITY_POSE = "pose/T_target_source"
ENTITY_FINAL_POSE = "pose/final"
ENTITY_EIGENVALUES = "diagnostics/eigenvalues"
ENTITY_QUALITY = "diagnostics/quality"
ENTITY_SUMMARY = "diagnostics/summary"
ENTITY_LOG = "log"
ENTITY_STUDY = "study"

#: AnyValues component holding a pose, row-major float64 (d+1)^2 values.
POSE_COMPONENT = "T_target_source"
TIMELINE_ITERATION = "iteration"
TIMELINE_LEVEL = "level"
TIMELINE_PAIR = "pair"

# colours (RGB)
_TARGET_RGB = (70, 130, 220)
_SOURCE_RGB = (245, 140, 30)
_UNMATCHED_RGB = (200, 60, 200)
_REJECTED_RGB = (150, 150, 150)
_DEGENERATE_RGB = (230, 30, 30)
_ROTATION_RGB = (250, 180, 40)
_EIGEN_RGB = (40, 170, 90)
_COV_RGB = (120, 60, 200)
_AXES_RGB = np.array([(230, 40, 40), (40, 200, 40), (40, 90, 240)], dtype=np.uint8)
# weight ramp anchors at 0, 0.5, 1: red, yellow, green
_RAMP = np.array([(215, 48, 39), (254, 224, 139), (26, 152, 80)], dtype=float)


def _weight_colours(w: np.ndarray) -> np.ndarray:
    """(K, 3) uint8 colours of weights ``w``, scaled by their maximum (red 0 -> yellow -> green max)."""
    top = float(w.max()) if w.size else 1.0
    x = np.clip(w / top, 0.0, 1.0) if top > 0 else np.zeros_like(w)
    stops = np.array([0.0, 0.5, 1.0])
    rgb = np.column_stack([np.interp(x, stops, _RAMP[:, c]) for c in range(3)])
    return rgb.astype(np.uint8)


def _subsample(n: int, cap: int | None) -> slice:
    """An even stride that keeps at most ``cap`` of ``n`` items (all of them when ``cap`` is None)."""
    if cap is None or n <= cap:
        return slice(None)
    return slice(None, None, -(-n // cap))


def _transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    d = T.shape[0] - 1
    return points @ T[:d, :d].T + T[:d, d]


def _scaled_eigen(H: np.ndarray, rotation_scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenpairs of the scaled Hessian ``S^-1 H S^-1`` (rotation as arc length), ascending.

    The eigenvectors are in scaled coordinates (translation in m, rotation in m of arc).
    """
    s = twist_scales(H.shape[0], rotation_scale)
    return np.linalg.eigh(H / np.outer(s, s))


def estimate_source_centroid(variant: str, source, target, state, target_centroid: np.ndarray) -> np.ndarray:
    """Recover the source centroid the loop centred with, from one iteration's pairs.

    The loop's centred pose is ``T_c = Tr(-c_t) T Tr(c_s)``: ``t_c = R c_s + t - c_t``. At the end of
    an iteration ``t_c`` solves the translation rows of the minimised metric's normal equations for
    that iteration's pairs and weights: ``sum_j w_j A_j (q_j - R p_j - t_c) = 0`` with the variant's
    ``A_j`` (``Solver.translation_metric``: ``I`` for point-to-point, ``n_j n_j^T`` for
    point-to-line/plane, the GICP information matrix). Solving them
    for ``t_c`` gives ``c_s = R^T (t_c + c_t - t)``, exact up to the size of the iteration's step (and
    up to a tikhonov / pose-prior term, which this ignores).

    Parameters
    ----------
    variant : str
        ``Result.variant``.
    source, target : Cloud
        The level's centred clouds (as ``on_level`` received them).
    state : IterationState
        An iteration of that level (the last one is best: its step is the smallest).
    target_centroid : (d,) array
        The target centroid (``Result.linearization_point``).

    Returns
    -------
    (d,) array
    """
    T = np.asarray(state.T_target_source, dtype=float)
    d = T.shape[0] - 1
    R, t = T[:d, :d], T[:d, d]
    sel, tidx, w = state.source_indices, state.target_indices, np.asarray(state.weights, dtype=float)
    e = target.points[tidx] - source.points[sel] @ R.T  # q - R p, centred coordinates
    W = float(w.sum())
    t_pp = w @ e / W if W > 0 else e.mean(axis=0)
    A = _translation_metric(variant, source, target, sel, tidx, R)
    if A is None:
        t_c = t_pp
    else:
        M = np.einsum("n,nij->ij", w, A)
        b = np.einsum("n,nij,nj->i", w, A, e)
        # along weakly constrained directions fall back on the point-to-point estimate
        delta = 1e-9 * max(float(np.trace(M)), 1e-300)
        t_c = np.linalg.solve(M + delta * np.eye(d), b + delta * t_pp)
    return R.T @ (t_c + np.asarray(target_centroid, dtype=float) - t)


def _translation_metric(variant: str, source, target, sel, tidx, R) -> np.ndarray | None:
    """The variant's ``A_j`` of the translation normal equations (``Solver.translation_metric``), or None."""
    from ..solvers import VARIANTS, make_pairs

    if variant not in VARIANTS:
        return None
    solver = VARIANTS.get(variant).solver()
    if (solver.needs_normals and target.normals is None) or (
        solver.needs_covariances and (target.covariances is None or source.covariances is None)
    ):
        return None
    # only the matched features enter A_j: the source points need not be transformed
    return solver.translation_metric(make_pairs(solver, source, target, source.points, sel, tidx, R))


class RerunInspector:
    """Log a registration's every step to Rerun (an ``.rrd`` file, a spawned viewer, or a given stream).

    Parameters
    ----------
    recording_path : str or Path, optional
        Write the recording to this ``.rrd`` file.
    spawn : bool
        Spawn a Rerun viewer and stream to it (together with ``recording_path`` when both are given).
    application_id : str
        Rerun application id of a recording this inspector creates.
    recording : rerun.RecordingStream, optional
        Log into this stream instead of creating one (its sinks are left as they are); several
        inspectors can share one, each with its own ``timeline_prefix``.
    timeline_prefix : str
        Prefix of the ``iteration`` and ``level`` timelines (e.g. ``"pair007/"``).
    entity_prefix : str
        Prefix of every entity path (e.g. ``"runs/huber/"``); default none.
    pair : int, optional
        Index on the ``pair`` timeline for this inspector's registration (``start_pair`` sets it).
    origin : None, "target_centroid" or (d,) array
        Subtracted from every drawn position (not from the logged poses). ``"target_centroid"``
        avoids float32 rounding in the viewer for clouds far from the origin (UTM coordinates).
    max_points : int or None
        At most this many points of a cloud are drawn (even stride); None draws all.
    max_correspondences : int or None
        At most this many correspondence lines are drawn per iteration; None draws all.
    histogram_bins : int
        Bins of the residual histogram.
    covariance_sigma : float
        The covariance ellipse / ellipsoid is drawn at this many standard deviations.
    arrow_length : float, optional
        Length (m) of the longest Hessian arrow and of the pose axes; default a fifth of the target's
        RMS radius about its centroid.
    blueprint : bool
        Send a default viewer layout (a spatial view of ``world``, the metrics, the histogram, the logs).
    separate_pairs : {"timelines", "entities"}
        How ``start_pair`` keeps registrations apart: own timelines (``name/iteration``; the viewer
        shows one pair at a time) or own entity subtrees (``pairs/name/...`` on shared timelines).
        rerun-sdk's memory grows faster than the data with the number of distinct timelines (more
        than linearly, docs/measurements.md): use ``"entities"`` beyond a few dozen registrations.

    Notes
    -----
    Call ``close()`` (or use ``with``) when done with a recording this inspector created: it flushes
    and closes the file (an unclosed ``.rrd`` has no footer and reads back more slowly). Rejected pairs
    are shown as far as the loop reports them: ``IterationState`` carries the kept pairs only, so
    pairs removed by a gate appear as ``world/unmatched`` source points (no partner drawn), and pairs
    kept with zero kernel weight as ``world/correspondences/rejected`` lines.
    """

    def __init__(
        self,
        recording_path: str | os.PathLike | None = None,
        spawn: bool = False,
        application_id: str = "registration",
        recording: rr.RecordingStream | None = None,
        timeline_prefix: str = "",
        *,
        entity_prefix: str = "",
        pair: int | None = None,
        origin=None,
        max_points: int | None = 200_000,
        max_correspondences: int | None = 20_000,
        histogram_bins: int = 40,
        covariance_sigma: float = 3.0,
        arrow_length: float | None = None,
        blueprint: bool = True,
        separate_pairs: str = "timelines",
    ) -> None:
        if separate_pairs not in ("timelines", "entities"):
            raise ValueError(f"separate_pairs={separate_pairs!r}: 'timelines' or 'entities'")
        self._owns = recording is None
        if recording is None:
            recording = rr.RecordingStream(application_id)
            path = None if recording_path is None else str(Path(recording_path))
            if spawn and path is not None:
                recording.spawn(connect=False)
                recording.set_sinks(rr.GrpcSink(), rr.FileSink(path))
            elif spawn:
                recording.spawn()
            elif path is not None:
                recording.save(path)
            else:
                raise ValueError("RerunInspector needs recording_path, spawn=True or a recording")
        elif recording_path is not None or spawn:
            raise ValueError("give either a recording or recording_path / spawn, not both")
        self.rec = recording
        self.timeline_prefix = timeline_prefix
        self.entity_prefix = entity_prefix
        self._base_entity_prefix = entity_prefix
        self.separate_pairs = separate_pairs
        self.pair = pair
        self.origin = origin
        self.max_points = max_points
        self.max_correspondences = max_correspondences
        self.histogram_bins = int(histogram_bins)
        self.covariance_sigma = float(covariance_sigma)
        self.arrow_length = arrow_length
        self.blueprint = blueprint
        self._blueprint_sent = False
        self._closed = False
        self._reset()

    # ------------------------------------------------------------------ lifecycle
    def _reset(self) -> None:
        self._dim: int | None = None
        self._cs: np.ndarray | None = None  # source centroid
        self._ct: np.ndarray | None = None  # target centroid
        self._origin_vec: np.ndarray | None = None
        self._levels: dict[int, tuple] = {}  # level -> (source, target)
        self._level = 0
        self._next_iteration = 0
        self._last_state = None
        self._n_states = 0
        self._pending: list[tuple] = []  # geometry held back until the centroids are known
        self._scale: float | None = None
        self._finished = False

    def start_pair(self, name: str | None = None) -> int:
        """Begin a new registration in the same recording, on its own timelines or entities.

        Parameters
        ----------
        name : str, optional
            The pair's label; default ``pairNNN``. With ``separate_pairs="timelines"`` its timelines
            are ``name/iteration`` and ``name/level``; with ``"entities"`` its entities are under
            ``pairs/name/`` (after ``entity_prefix``) and the timelines are shared.

        Returns
        -------
        int
            The pair's index on the ``pair`` timeline.
        """
        self.pair = 0 if self.pair is None else self.pair + 1
        label = name if name is not None else f"pair{self.pair:03d}"
        if self.separate_pairs == "timelines":
            self.timeline_prefix = f"{label}/"
        else:
            self.entity_prefix = f"{self._base_entity_prefix}pairs/{label}/"
        self._reset()
        self._at(0, 0)
        self._log(ENTITY_LOG, rr.TextLog(f"pair {self.pair} ({label}): timelines {self.timeline_prefix}*, "
                                         f"entities {self.entity_prefix or '/'}*"))
        return self.pair

    def set_centroids(self, source_centroid, target_centroid) -> None:
        """Give the centroids the loop centred the clouds with (for drawing in the target frame)."""
        self._cs = np.asarray(source_centroid, dtype=float)
        self._ct = np.asarray(target_centroid, dtype=float)
        self._origin_vec = None

    def close(self) -> None:
        """Flush; close the recording's sinks when this inspector created it."""
        if self._closed:
            return
        self._closed = True
        self.rec.flush()
        if self._owns:
            self.rec.disconnect()

    def __enter__(self) -> RerunInspector:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ helpers
    def _path(self, entity: str) -> str:
        return self.entity_prefix + entity

    def _at(self, iteration: int, level: int) -> None:
        rec = self.rec
        rec.reset_time()
        rec.set_time(self.timeline_prefix + TIMELINE_ITERATION, sequence=int(iteration))
        rec.set_time(self.timeline_prefix + TIMELINE_LEVEL, sequence=int(level))
        if self.pair is not None:
            rec.set_time(TIMELINE_PAIR, sequence=int(self.pair))

    def _log(self, entity: str, *archetypes) -> None:
        self.rec.log(self._path(entity), *archetypes)

    def _points(self, pts: np.ndarray, **kw):
        return (rr.Points2D if pts.shape[1] == 2 else rr.Points3D)(pts, **kw)

    def _lines(self, strips: np.ndarray, **kw):
        return (rr.LineStrips2D if strips.shape[-1] == 2 else rr.LineStrips3D)(strips, **kw)

    def _arrows(self, origins: np.ndarray, vectors: np.ndarray, **kw):
        cls = rr.Arrows2D if vectors.shape[1] == 2 else rr.Arrows3D
        return cls(origins=origins, vectors=vectors, **kw)

    def _centroids_known(self) -> bool:
        return self._cs is not None and self._ct is not None

    def _offset(self) -> np.ndarray:
        """The drawing origin (subtracted from every drawn position)."""
        if self._origin_vec is None:
            if self.origin is None:
                self._origin_vec = np.zeros(self._dim)
            elif isinstance(self.origin, str):
                if self.origin != "target_centroid":
                    raise ValueError(f"origin={self.origin!r}: None, 'target_centroid' or a point")
                self._origin_vec = np.array(self._ct, dtype=float)
            else:
                self._origin_vec = np.asarray(self.origin, dtype=float).reshape(self._dim)
        return self._origin_vec

    def _send_blueprint(self, dim: int) -> None:
        if not self.blueprint or self._blueprint_sent or (self.separate_pairs == "entities" and self.pair is not None):
            return
        self._blueprint_sent = True
        p = self.entity_prefix
        spatial = (rrb.Spatial2DView if dim == 2 else rrb.Spatial3DView)(origin=p + "world", name="registration")
        self.rec.send_blueprint(
            rrb.Blueprint(
                rrb.Horizontal(
                    spatial,
                    rrb.Vertical(
                        rrb.TimeSeriesView(origin=p + "metrics", name="metrics"),
                        rrb.BarChartView(origin=p + ENTITY_RESIDUALS, name="residuals"),
                        rrb.TextLogView(origin=p or "/", name="log"),
                    ),
                    column_shares=[3, 2],
                ),
                collapse_panels=True,
            ),
            make_active=False,
            make_default=True,
        )

    # ------------------------------------------------------------------ protocol
    def on_level(self, level: int, source, target, *, source_centroid=None, target_centroid=None) -> None:
        """A pyramid level starts: draw its target cloud (or hold it until the centroids are known).

        Parameters
        ----------
        level : int
            Pyramid level.
        source, target : Cloud
            The level's centred clouds.
        source_centroid, target_centroid : (d,) arrays, optional
            The centroids the loop subtracted (see the module's "Frames and centroids").
        """
        if self._finished and level == 0:  # the inspector is reused for another registration
            self.start_pair()
        if source_centroid is not None and target_centroid is not None:
            self.set_centroids(source_centroid, target_centroid)
        self._dim = source.dim
        self._send_blueprint(source.dim)
        self._level = int(level)
        self._levels[self._level] = (source, target)
        if self._scale is None:
            tp = target.points
            self._scale = self.arrow_length or 0.2 * float(np.sqrt(np.mean(np.einsum("ij,ij->i", tp, tp))) or 1.0)
        self._at(self._next_iteration, level)
        self._log(ENTITY_LOG, rr.TextLog(f"level {level}: {len(source)} source, {len(target)} target points"))
        if self._centroids_known():
            self._draw_level(self._next_iteration, self._level)
        else:
            self._pending.append(("level", self._next_iteration, self._level))

    def on_iteration(self, state) -> None:
        """An iteration ended: log its scalars, residual histogram and pose; draw its geometry."""
        cs, ct = getattr(state, "source_centroid", None), getattr(state, "target_centroid", None)
        if cs is not None and ct is not None and not self._centroids_known():
            self.set_centroids(cs, ct)
            self._flush_pending()
        it, lv = int(state.iteration), int(state.level)
        self._last_state = state
        self._n_states += 1
        self._next_iteration = it + 1
        self._at(it, lv)
        self._log_metrics(state)
        if self._centroids_known():
            self._draw_iteration(state)
        else:
            self._pending.append(("iteration", state))

    def on_result(self, result) -> None:
        """The registration ended: final pose, Hessian arrows, covariance, quality verdict."""
        d = result.dim
        if self._dim is None:
            self._dim = d
        last = self._last_state
        it = int(last.iteration) if last is not None else 0
        lv = int(last.level) if last is not None else self._level
        T = np.asarray(result.T_target_source, dtype=float)
        if not self._centroids_known():
            self._estimate_centroids(result)
        self._flush_pending()
        self._at(it, lv)
        if self._n_states == 0:
            self._log_history(result)
            if self._centroids_known() and self._levels:
                self._draw_final_clouds(T)
        self._log(ENTITY_FINAL_POSE, rr.AnyValues(**{POSE_COMPONENT: T.ravel()}))
        self._log(
            ENTITY_SUMMARY,
            rr.AnyValues(
                converged=bool(result.converged),
                stop_reason=str(result.stop_reason),
                iterations=int(result.iterations),
                n_inliers=int(result.n_inliers),
                fitness=float(result.fitness),
                inlier_rmse=float(result.inlier_rmse),
                condition_number=float(result.condition_number),
            ),
        )
        self._log_hessian(result, T)
        self._log_covariance(result)
        self._log_quality(result)
        if self.pair is not None:
            self.rec.reset_time()
            self.rec.set_time(TIMELINE_PAIR, sequence=int(self.pair))
            for name, value in (
                ("fitness", result.fitness),
                ("inlier_rmse", result.inlier_rmse),
                ("iterations", result.iterations),
                ("converged", float(result.converged)),
            ):
                if np.isfinite(value):
                    self.rec.log(f"{self._base_entity_prefix}{ENTITY_STUDY}/{name}", rr.Scalars(float(value)))
        self._finished = True

    # ------------------------------------------------------------------ per-iteration logging
    def _log_metrics(self, state) -> None:
        w = np.asarray(state.weights)
        r = np.asarray(state.residuals, dtype=float)
        self._log(ENTITY_COST, rr.Scalars(float(state.cost)))
        self._log(ENTITY_INLIERS, rr.Scalars(float(w.size)))
        self._log(ENTITY_ZERO_WEIGHT, rr.Scalars(float(np.count_nonzero(w <= 0.0))))
        self._log(ENTITY_STEP_TRANSLATION, rr.Scalars(float(state.step_translation)))
        self._log(ENTITY_STEP_ROTATION, rr.Scalars(float(state.step_rotation)))
        if state.kernel_scale is not None:
            self._log(ENTITY_KERNEL_SCALE, rr.Scalars(float(state.kernel_scale)))
        self._log(ENTITY_POSE, rr.AnyValues(**{POSE_COMPONENT: np.asarray(state.T_target_source, float).ravel()}))
        finite = r[np.isfinite(r)]
        if finite.size:
            lo, hi = float(finite.min()), float(finite.max())
            if hi <= lo:
                hi = lo + 1e-12
            counts, edges = np.histogram(finite, bins=self.histogram_bins, range=(lo, hi))
            centres = 0.5 * (edges[:-1] + edges[1:])
            self._log(ENTITY_RESIDUALS, rr.BarChart(counts, abscissa=centres, widths=np.diff(edges)))

    def _log_history(self, result) -> None:
        """Scalars from ``Result.history`` when the loop reported no iterations (library backends)."""
        for i, rec in enumerate(result.history):
            self._at(i, rec.level)
            self._log(ENTITY_COST, rr.Scalars(float(rec.cost)))
            self._log(ENTITY_INLIERS, rr.Scalars(float(rec.n_inliers)))
            self._log(ENTITY_STEP_TRANSLATION, rr.Scalars(float(rec.step_translation)))
            self._log(ENTITY_STEP_ROTATION, rr.Scalars(float(rec.step_rotation)))
            if rec.kernel_scale is not None:
                self._log(ENTITY_KERNEL_SCALE, rr.Scalars(float(rec.kernel_scale)))
        if result.history:
            self._at(len(result.history) - 1, result.history[-1].level)

    # ------------------------------------------------------------------ geometry
    def _target_drawn(self, level: int) -> np.ndarray:
        tgt = self._levels[level][1]
        return tgt.points + (self._ct - self._offset())

    def _draw_level(self, iteration: int, level: int) -> None:
        self._at(iteration, level)
        pts = self._target_drawn(level)
        self._log(ENTITY_TARGET, self._points(pts[_subsample(len(pts), self.max_points)], colors=_TARGET_RGB))

    def _draw_iteration(self, state) -> None:
        level = int(state.level)
        src, _ = self._levels[level]
        T = np.asarray(state.T_target_source, dtype=float)
        off = self._offset()
        src_w = _transform(T, src.points + self._cs) - off
        tgt_w = self._target_drawn(level)
        sel, tidx = np.asarray(state.source_indices), np.asarray(state.target_indices)
        w = np.asarray(state.weights, dtype=float)
        self._at(state.iteration, level)
        n = len(src_w)
        self._log(ENTITY_SOURCE, self._points(src_w[_subsample(n, self.max_points)], colors=_SOURCE_RGB))
        unmatched = np.ones(n, dtype=bool)
        unmatched[sel] = False
        um = src_w[unmatched]
        self._log(ENTITY_UNMATCHED, self._points(um[_subsample(len(um), self.max_points)], colors=_UNMATCHED_RGB))
        pos = w > 0.0
        keep = np.flatnonzero(pos)[_subsample(int(pos.sum()), self.max_correspondences)]
        strips = np.stack([src_w[sel[keep]], tgt_w[tidx[keep]]], axis=1)
        self._log(ENTITY_CORR_KEPT, self._lines(strips, colors=_weight_colours(w[keep])))
        rej = np.flatnonzero(~pos)[_subsample(int((~pos).sum()), self.max_correspondences)]
        strips = np.stack([src_w[sel[rej]], tgt_w[tidx[rej]]], axis=1)
        self._log(ENTITY_CORR_REJECTED, self._lines(strips, colors=_REJECTED_RGB))
        self._draw_pose_axes(T)

    def _draw_pose_axes(self, T: np.ndarray) -> None:
        d = T.shape[0] - 1
        origins = np.repeat((T[:d, d] - self._offset())[None], d, axis=0)
        self._log(ENTITY_POSE_AXES, self._arrows(origins, T[:d, :d].T * (self._scale or 1.0), colors=_AXES_RGB[:d]))

    def _draw_final_clouds(self, T: np.ndarray) -> None:
        """Both clouds at the final pose, when the loop reported no iterations."""
        level = max(self._levels)
        src, _ = self._levels[level]
        pts = _transform(T, src.points + self._cs) - self._offset()
        self._log(ENTITY_SOURCE, self._points(pts[_subsample(len(pts), self.max_points)], colors=_SOURCE_RGB))
        self._draw_pose_axes(T)

    def _estimate_centroids(self, result) -> None:
        """Fallback when nobody gave the centroids: see the module docstring."""
        self._ct = np.asarray(result.linearization_point, dtype=float)
        st = self._last_state
        if st is None or int(st.level) not in self._levels or st.weights.size == 0:
            self._at(0, 0)
            self._log(ENTITY_LOG, rr.TextLog("clouds not drawn: no centroids and no iteration to recover them",
                                             level=rr.TextLogLevel.WARN))
            self._ct = None
            self._pending.clear()
            return
        src, tgt = self._levels[int(st.level)]
        self._cs = estimate_source_centroid(result.variant, src, tgt, st, self._ct)
        self._origin_vec = None
        self._at(int(st.iteration), int(st.level))
        self._log(ENTITY_LOG, rr.TextLog(
            "centroids not given by the loop: target centroid = Result.linearization_point, source centroid "
            f"recovered from the last iteration's pairs: {np.array2string(self._cs, precision=6)}",
            level=rr.TextLogLevel.DEBUG))

    def _flush_pending(self) -> None:
        if not self._centroids_known():
            return
        for item in self._pending:
            if item[0] == "level":
                self._draw_level(item[1], item[2])
            else:
                self._draw_iteration(item[1])
        self._pending.clear()

    # ------------------------------------------------------------------ final diagnostics
    def _log_hessian(self, result, T: np.ndarray) -> None:
        d = result.dim
        H = np.asarray(result.hessian, dtype=float)
        L = self._scale or 1.0
        sev, svec = _scaled_eigen(H, result.rotation_scale)
        top = float(sev[-1]) if sev.size else 0.0
        rel = np.clip(sev / top, 0.0, None) if top > 0 else np.zeros_like(sev)
        self._log(ENTITY_EIGENVALUES, rr.BarChart(rel))
        known = self._centroids_known()
        centre = (_transform(T, self._cs[None])[0] - self._offset()) if known else T[:d, d]
        lengths = L * np.sqrt(rel)
        labels = [f"l{i}={v:.3g}" for i, v in enumerate(sev)]
        vt = svec[:d].T * lengths[:, None]  # (k, d) translation parts
        self._log(ENTITY_EIGEN_TRANSLATION, self._arrows(np.repeat(centre[None], len(vt), axis=0), vt,
                                                          colors=_EIGEN_RGB, labels=labels))
        if d == 3:
            vr = svec[d:].T * lengths[:, None]
            self._log(ENTITY_EIGEN_ROTATION, self._arrows(np.repeat(centre[None], len(vr), axis=0), vr,
                                                           colors=_ROTATION_RGB, labels=labels))
        dirs = np.asarray(result.degenerate_directions, dtype=float).reshape(-1, H.shape[0])
        parts, colours, labels = [], [], []
        for i, v in enumerate(dirs):
            tr = v[:d]
            if np.linalg.norm(tr) > 1e-6:
                parts.append(tr / np.linalg.norm(tr))
                colours.append(_DEGENERATE_RGB)
                labels.append(f"degenerate {i} (translation)")
            if d == 3 and np.linalg.norm(v[d:]) > 1e-6:
                parts.append(v[d:] / np.linalg.norm(v[d:]))
                colours.append(_ROTATION_RGB)
                labels.append(f"degenerate {i} (rotation axis)")
        vec = np.array(parts, dtype=float).reshape(-1, d) * L * 1.5
        self._log(ENTITY_DEGENERATE, self._arrows(np.repeat(centre[None], len(vec), axis=0), vec,
                                                   colors=np.array(colours, dtype=np.uint8).reshape(-1, 3),
                                                   labels=labels))

    def _log_covariance(self, result) -> None:
        d = result.dim
        C = np.asarray(result.covariance, dtype=float)[:d, :d]
        centre = np.asarray(result.linearization_point, dtype=float) - (
            self._offset() if self._centroids_known() else 0.0)
        if not np.all(np.isfinite(C)):
            self._log(ENTITY_LOG, rr.TextLog("covariance not finite: no ellipse", level=rr.TextLogLevel.WARN))
            return
        ev, V = np.linalg.eigh(0.5 * (C + C.T))
        axes = self.covariance_sigma * np.sqrt(np.clip(ev, 0.0, None))
        label = f"{self.covariance_sigma:g} sigma: " + ", ".join(f"{a:.3g}" for a in axes) + " m"
        if d == 2:
            th = np.linspace(0.0, 2.0 * np.pi, 73)
            ring = centre + (np.column_stack([np.cos(th), np.sin(th)]) * axes) @ V.T
            self._log(ENTITY_COVARIANCE, rr.LineStrips2D([ring], colors=_COV_RGB, labels=[label]))
        else:
            from scipy.spatial.transform import Rotation

            if np.linalg.det(V) < 0:
                V[:, 0] = -V[:, 0]
            q = Rotation.from_matrix(V).as_quat()  # x, y, z, w
            self._log(ENTITY_COVARIANCE, rr.Ellipsoids3D(centers=[centre], half_sizes=[axes],
                                                         quaternions=[rr.Quaternion(xyzw=q)],
                                                         colors=_COV_RGB, labels=[label]))

    def _log_quality(self, result) -> None:
        q = result.quality
        verdict = "PASS" if q.passed else "FAIL: " + "; ".join(q.reasons)
        text = (f"quality {verdict} | converged={result.converged} ({result.stop_reason}), "
                f"iterations={result.iterations}, inliers={result.n_inliers}/{result.n_source}, "
                f"fitness={result.fitness:.3f}, rmse={result.inlier_rmse:.4g}, "
                f"condition={result.condition_number:.3g}, degenerate={result.degenerate_directions.shape[0]}")
        level = rr.TextLogLevel.INFO if (q.passed and result.converged) else rr.TextLogLevel.WARN
        self._log(ENTITY_QUALITY, rr.TextLog(text, level=level))
