"""The package's data types: the input ``Cloud`` and the frozen ``Result`` of a registration.

Every field is defined once, here, with its shape, units and frame.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from types import MappingProxyType
from typing import Any

import numpy as np

__all__ = ["Check", "Cloud", "Diagnostics", "GlobalCandidate", "GlobalReport", "IterationRecord", "QualityVerdict",
           "Result", "RegistrationError", "StopReason"]


class RegistrationError(ValueError):
    """Raised for input that cannot be registered (empty, non-finite, wrong dimension, ...).

    The message is one line that names the problem; the CLI prints it without a traceback.
    """


def _frozen(a: np.ndarray | None) -> np.ndarray | None:
    """A read-only float array. Arrays that are already read-only float64 (another Cloud's or
    Result's fields, views of them) are shared rather than copied: nothing can write to them."""
    if a is None:
        return None
    if isinstance(a, np.ndarray) and a.dtype == np.float64 and not a.flags.writeable:
        base = a.base
        if base is None or (isinstance(base, np.ndarray) and not base.flags.writeable):
            return a
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


def _frozen_attribute(key: object, value: Any, n: int) -> np.ndarray:
    """One per-point attribute, checked, as a read-only native-byte-order array of its own dtype.

    As in :func:`_frozen`, an array that is already read-only (and not a view of something
    writable) is shared; anything else is copied once.
    """
    if not isinstance(key, str) or not key:
        raise RegistrationError(f"attribute names must be non-empty strings, got {key!r}")
    a = np.asarray(value)
    if a.dtype.kind not in "biuf":
        raise RegistrationError(f"attribute {key!r} has dtype {a.dtype}; expected a bool, integer or float array")
    if a.ndim not in (1, 2) or a.shape[0] != n:
        raise RegistrationError(f"attribute {key!r} shape {a.shape} does not match {n} points: expected ({n},) "
                                f"or ({n}, k)")
    if not a.flags.writeable and a.dtype.isnative:
        base = a.base
        if base is None or (isinstance(base, np.ndarray) and not base.flags.writeable):
            return a
    a = np.array(a, dtype=a.dtype.newbyteorder("="), copy=True)
    a.setflags(write=False)
    return a


def _fresh(a: np.ndarray) -> np.ndarray:
    """Mark a newly computed array (no other reference to it exists) read-only, so a Cloud can
    take it without a defensive copy."""
    if a.dtype == np.float64 and a.base is None:
        a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Cloud:
    """A 2D or 3D point cloud in its sensor's frame.

    Attributes
    ----------
    points : (N, d) float array
        Point coordinates, d = 2 or 3, in metres (any consistent unit works).
    normals : (N, d) float array or None
        Unit surface normals (2D: line normals), unoriented.
    covariances : (N, d, d) float array or None
        Per-point local-shape covariances (for GICP), in units squared.
    ordered : bool
        True when the points are an ordered scan (consecutive beams of a 2D laser).
    beam_index : (N,) int array or None
        For ordered scans: the beam number of each point (beams without a return are absent).
    angle_min, angle_increment : float or None
        For ordered scans: the bearing of beam 0 and the angle between beams, radians, in the
        sensor frame (x forward, y left). Needed by projective correspondences.
    attributes : read-only mapping of str to array, or None
        Other per-point values a file carried, by the file's own field name, row-aligned with
        ``points``: each an ``(N,)`` or ``(N, k)`` read-only array of its own numeric dtype (bool,
        integer or float; stored in native byte order; from a binary file, possibly a strided
        view of its records, so ``np.ascontiguousarray`` before a ``.view`` to another item
        size). None when there are none (an empty mapping is stored as None). Registration
        never reads them; ``select``, ``subset``, ``with_`` and ``transformed`` keep them, and
        the PCD, PLY and KITTI ``.bin`` writers write them back. Common names, as the readers produce them:

        * ``intensity``: return strength, in the sensor's own units (KITTI ``.bin``: float32
          reflectance in [0, 1]; LAS: uint16; PTS: the file's number, float64);
        * ``rgb`` / ``rgba`` (PCD): colour packed as PCL packs it, the bytes ``0x(aa)rrggbb``
          of one float32 or uint32 per point; ``red green blue`` (PLY, LAS, PTS): one channel
          each (PLY/PTS: uint8 0-255; LAS: uint16 0-65535);
        * ``ring``: the laser (row) number of a spinning lidar; ``t`` / ``time``: the point's
          time stamp (s, relative to the scan's start for Ouster/Velodyne drivers);
          ``gps_time`` (LAS): GPS time (s);
        * ``classification``, ``return_number`` (LAS); ``scalar_*`` (CloudCompare PLY scalar
          fields, e.g. ``scalar_intensity``); ``curvature`` (PCL normals).
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    covariances: np.ndarray | None = None
    ordered: bool = False
    beam_index: np.ndarray | None = None
    angle_min: float | None = None
    angle_increment: float | None = None
    attributes: Mapping[str, np.ndarray] | None = None

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] not in (2, 3):
            raise RegistrationError(
                f"points must be an (N, 2) or (N, 3) array, got shape {pts.shape}"
            )
        object.__setattr__(self, "points", _frozen(pts))
        n = pts.shape[0]
        if self.normals is not None:
            nrm = np.asarray(self.normals, dtype=float)
            if nrm.shape != pts.shape:
                raise RegistrationError(f"normals shape {nrm.shape} does not match points {pts.shape}")
            object.__setattr__(self, "normals", _frozen(nrm))
        if self.covariances is not None:
            cov = np.asarray(self.covariances, dtype=float)
            if cov.shape != (n, pts.shape[1], pts.shape[1]):
                raise RegistrationError(f"covariances shape {cov.shape} does not match points {pts.shape}")
            object.__setattr__(self, "covariances", _frozen(cov))
        if self.beam_index is not None:
            bi = np.asarray(self.beam_index, dtype=np.int64)
            if bi.shape != (n,):
                raise RegistrationError(f"beam_index shape {bi.shape} does not match {n} points")
            bi.setflags(write=False)
            object.__setattr__(self, "beam_index", bi)
        if self.attributes is not None:
            if not isinstance(self.attributes, Mapping):
                raise RegistrationError(
                    f"attributes must be a mapping of names to arrays, got {type(self.attributes).__name__}")
            attrs = {k: _frozen_attribute(k, v, n) for k, v in self.attributes.items()}
            # a read-only view of a private dict: the mapping is as frozen as the arrays in it
            object.__setattr__(self, "attributes", MappingProxyType(attrs) if attrs else None)

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # the attributes' read-only mapping proxy does not pickle: rebuild from a plain dict
        # (copy.deepcopy and process pools go through here too)
        return (Cloud, (self.points, self.normals, self.covariances, self.ordered, self.beam_index,
                        self.angle_min, self.angle_increment,
                        None if self.attributes is None else dict(self.attributes)))

    @property
    def dim(self) -> int:
        """Spatial dimension d (2 or 3)."""
        return int(self.points.shape[1])

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def select(self, idx: np.ndarray) -> Cloud:
        """Sub-cloud with the points at ``idx`` (an index array or boolean mask); keeps per-point fields.

        Normals, covariances, beam indices and ``attributes`` are taken at the same rows.
        """
        idx = np.asarray(idx)
        if idx.dtype == bool:
            # row gathers by index are much faster than boolean row masks (docs/measurements.md)
            idx = np.flatnonzero(idx)
        return Cloud(
            points=_fresh(self.points.take(idx, axis=0)),
            normals=None if self.normals is None else _fresh(self.normals.take(idx, axis=0)),
            covariances=None if self.covariances is None else _fresh(self.covariances.take(idx, axis=0)),
            ordered=self.ordered,
            beam_index=None if self.beam_index is None else self.beam_index[idx],
            angle_min=self.angle_min,
            angle_increment=self.angle_increment,
            attributes=None if self.attributes is None else _taken(self.attributes, idx),
        )

    def subset(self, mask_or_index: np.ndarray) -> Cloud:
        """Sub-cloud at a boolean mask (length N) or an index array; the same as :meth:`select`.

        Parameters
        ----------
        mask_or_index : (N,) bool array or (m,) int array
            The rows to keep, in the order given (an index array may repeat or reorder rows).

        Returns
        -------
        Cloud
            The points with their normals, covariances, beam indices and ``attributes`` at the same
            rows; ``ordered`` and the beam geometry are kept.
        """
        idx = np.asarray(mask_or_index)
        if idx.dtype == bool and idx.shape != (len(self),):
            raise RegistrationError(f"mask of shape {idx.shape} for a cloud of {len(self)} points")
        return self.select(idx)

    def transformed(self, T: np.ndarray) -> Cloud:
        """This cloud moved by the rigid transform ``T``: ``x' = R @ x + t``.

        Parameters
        ----------
        T : (d+1, d+1) float array
            Homogeneous rigid transform into the new frame (e.g. a result's ``T_target_source``,
            which maps the source's points into the target frame). Not checked for rigidity: a
            non-rigid ``T`` leaves the normals and covariances meaningless.

        Returns
        -------
        Cloud
            Points ``R x + t``, normals ``R n``, covariances ``R C R^T``, in the new frame;
            ``attributes``, ``ordered`` and ``beam_index`` kept. ``angle_min`` and
            ``angle_increment`` are dropped: they give bearings in the sensor's frame, which the
            points are no longer in.

        Raises
        ------
        RegistrationError
            When ``T`` is not a finite ``(d+1, d+1)`` array.
        """
        d = self.dim
        T = np.asarray(T, dtype=float)
        if T.shape != (d + 1, d + 1) or not np.all(np.isfinite(T)):
            raise RegistrationError(f"transform must be a finite ({d + 1}, {d + 1}) array for a {d}D cloud, "
                                    f"got shape {T.shape}")
        R, t = T[:d, :d], T[:d, d]
        return Cloud(
            points=_fresh(self.points @ R.T + t),
            normals=None if self.normals is None else _fresh(self.normals @ R.T),
            covariances=None if self.covariances is None else _fresh(R @ self.covariances @ R.T),
            ordered=self.ordered,
            beam_index=self.beam_index,
            attributes=self.attributes,
        )

    def with_(self, **changes: Any) -> Cloud:
        """A copy with some fields replaced (e.g. ``cloud.with_(normals=n)``)."""
        fields: dict[str, Any] = dict(
            points=self.points,
            normals=self.normals,
            covariances=self.covariances,
            ordered=self.ordered,
            beam_index=self.beam_index,
            angle_min=self.angle_min,
            angle_increment=self.angle_increment,
            attributes=self.attributes,
        )
        fields.update(changes)
        return Cloud(**fields)


def _taken(attributes: Mapping[str, np.ndarray], idx: np.ndarray) -> dict[str, np.ndarray]:
    """Each attribute's rows at ``idx`` (new arrays, marked read-only so the Cloud shares them)."""
    out = {}
    for k, a in attributes.items():
        b = a.take(idx, axis=0)
        b.setflags(write=False)
        out[k] = b
    return out


class StopReason(StrEnum):
    """Why a registration (its finest level) stopped. A ``str``: ``reason == "step_size"`` holds.

    Converged: ``STEP_SIZE`` (the increment fell below ``translation_tolerance`` and
    ``rotation_tolerance``), ``COST_CHANGE`` (the relative cost change fell below
    ``cost_tolerance``; for the Open3D tensor backend, Open3D's own fitness / RMSE criterion),
    ``CYCLE`` (the last two increments cancel: nearest-neighbour ICP alternates between two
    correspondence sets).
    Not converged: ``MAX_ITERATIONS`` (the level's cap), ``TOO_FEW`` (fewer correspondences than
    degrees of freedom, or no weight left), ``SINGULAR`` (the Gauss-Newton system could not be
    solved), ``BACKEND`` (a library stopped without meeting our step criterion), ``BACKEND_NAN``
    (a library returned a non-finite pose; its input pose is kept).
    """

    STEP_SIZE = "step_size"
    COST_CHANGE = "cost_change"
    CYCLE = "cycle"
    MAX_ITERATIONS = "max_iterations"
    TOO_FEW = "too_few_correspondences"
    SINGULAR = "singular_system"
    BACKEND = "backend"
    BACKEND_NAN = "backend_nan"

    @property
    def converged(self) -> bool:
        """True for the reasons that mean the pose is a fixed point of the iteration."""
        return self in (StopReason.STEP_SIZE, StopReason.COST_CHANGE, StopReason.CYCLE)


@dataclass(frozen=True)
class IterationRecord:
    """One iteration of the ICP loop.

    Attributes
    ----------
    level : int
        Pyramid level (0 = coarsest; a single-level run has only level 0).
    cost : float
        Weighted cost of the minimised metric at the pose *entering* this iteration, with this
        iteration's correspondences and weights, divided by the sum of weights (a weighted mean
        squared residual, units squared). With exact nearest neighbours and no kernel this
        sequence never increases (Besl & McKay, PAMI 1992, theorem 1).
    n_inliers : int
        Correspondences that passed the gates and trimming in this iteration.
    step_translation : float
        Norm of the translational part of the applied increment (metres).
    step_rotation : float
        Rotation angle of the applied increment (radians).
    kernel_scale : float or None
        Robust-kernel scale used in this iteration (residual units), None without a kernel.
    """

    level: int
    cost: float
    n_inliers: int
    step_translation: float
    step_rotation: float
    kernel_scale: float | None


@dataclass(frozen=True)
class Check:
    """One verification signal measured at a pose (``registration.quality.verify``).

    Attributes
    ----------
    name : str
        The signal (``free_space``, ``tight_fitness``, ``reverse_overlap``, ``swap``, ``restarts``).
    value : float
        What was measured, in the signal's own unit (a share in [0, 1], or a round-trip error in
        resolutions); NaN when the signal was skipped.
    limit : float
        The accepted bound on ``value`` (which side is accepted is the signal's: ``passed`` says).
    passed : bool or None
        True / False; None when the signal could not run (``detail`` says why).
    detail : str
        Why it failed or was skipped, in words; empty when it passed.
    """

    name: str
    value: float
    limit: float
    passed: bool | None
    detail: str = ""


@dataclass(frozen=True)
class QualityVerdict:
    """Pass/fail of the quality gates, with one human-readable reason per failed gate."""

    passed: bool
    reasons: tuple[str, ...] = ()

    def __bool__(self) -> bool:  # lets ``if result.quality:`` read naturally
        return self.passed


@dataclass(frozen=True, eq=False)
class GlobalCandidate:
    """One hypothesis of a global alignment, and what the refinement made of it.

    Attributes
    ----------
    T_hypothesis : (d+1, d+1) float array
        The pose the global method proposed (``T_target_source``, the clouds' own frames).
    score : float
        The method's own score of it (``GlobalReport.method``'s unit: mean likelihood for
        ``correlative``, consistent feature matches for the 3D methods).
    T_refined : (d+1, d+1) float array or None
        The pose ICP reached from it; None when it was not refined (below
        ``global_alignment.min_relative_score`` of the best, or beyond ``hypotheses``).
    evidence : float
        At ``T_refined``: the ranking score, the share of source points within one resolution of
        the target minus the share in the target's observed free space
        (``globalreg.pipeline.evidence``; NaN when not refined).
    verified : bool or None
        Whether the refined pose converged and passed the gates and the verification; None when
        not refined.
    """

    T_hypothesis: np.ndarray
    score: float
    T_refined: np.ndarray | None = None
    evidence: float = float("nan")
    verified: bool | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_hypothesis", _frozen(self.T_hypothesis))
        object.__setattr__(self, "T_refined", _frozen(self.T_refined))


@dataclass(frozen=True, eq=False)
class GlobalReport:
    """How a global alignment found the initial pose of a registration (``Result.global_alignment``).

    Attributes
    ----------
    method : str
        The global method that ran (``registration.globalreg.GLOBAL_METHODS``).
    window : str
        Where the pose was looked for, in words (``the whole space``, ``±3 m / ±180 deg about the guess``).
    time_s : float
        Wall time of the global method, features included (s); the refinements are not counted.
    candidates : tuple of GlobalCandidate
        The method's hypotheses, best first, with their refinements.
    chosen : int
        Index into ``candidates`` of the one whose refinement is the result; -1 when the method
        found none (the result is then a registration from the window's centre, and fails).
    T_initial : (d+1, d+1) float array
        The pose handed to the refinement that became the result.
    margin : float
        Ranking score (``GlobalCandidate.evidence``) of the best *distinct* alternative whose
        verification signals pass, divided by the result's (in [0, 1]; NaN when there is none):
        near 1, the scene has several equally good answers.
    ambiguous : bool
        True when ``margin`` reached ``global_alignment.ambiguity``: the verdict fails.
    details : dict
        The method's facts, JSON-ready (feature voxel, matches, lattice size, ...).
    """

    method: str
    window: str
    time_s: float
    candidates: tuple[GlobalCandidate, ...]
    chosen: int
    T_initial: np.ndarray
    margin: float = float("nan")
    ambiguous: bool = False
    details: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_initial", _frozen(self.T_initial))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (arrays as nested lists)."""
        out: dict[str, Any] = {k: getattr(self, k) for k in ("method", "window", "time_s", "chosen", "margin",
                                                          "ambiguous", "details")}
        out["T_initial"] = self.T_initial.tolist()
        out["candidates"] = [{"T_hypothesis": c.T_hypothesis.tolist(), "score": c.score,
                              "T_refined": None if c.T_refined is None else c.T_refined.tolist(),
                              "evidence": c.evidence, "verified": c.verified} for c in self.candidates]
        return out


_ARRAY_FIELDS = ("T_target_source", "hessian", "linearization_point", "eigenvalues", "eigenvectors",
                 "rotation_scale", "degenerate_directions", "covariance")


@dataclass(frozen=True, eq=False, kw_only=True)
class Diagnostics:
    """Our quality report of one pose: what the minimised metric says about it. Immutable.

    ``Result`` extends it with how the registration got there; ``registration.diagnose`` returns
    it for any pose. Every figure is computed on the finest pyramid level's prepared clouds (what
    was minimised) at ``T_target_source``. Arrays are read-only.

    Attributes
    ----------
    T_target_source : (d+1, d+1) float array
        Homogeneous rigid transform mapping source points into the target frame:
        ``x_target = R @ x_source + t``.
    n_inliers : int
        Inlier correspondences at the pose (after gates, mutual check and trimming).
    fitness : float
        ``n_inliers`` divided by the number of source points (after preprocessing), in [0, 1].
    inlier_rmse : float
        Root mean square of the *unweighted* residuals of the inliers, in the metric that was
        minimised (Euclidean distance for point-to-point, distance along the normal for
        point-to-line/plane, Mahalanobis distance for GICP); metres (unitless for GICP).
    hessian : (k, k) float array
        Gauss-Newton matrix ``J^T W J`` at the pose, k = 3 (SE(2)) or 6 (SE(3)), for a left
        increment ``exp(xi) @ T`` with ``xi = (translation, rotation)`` expressed in the target
        frame, rotation taken about ``linearization_point``. With residuals in metres the
        translation block is unitless, the translation-rotation block is in m and the rotation
        block in m^2 (weights are unitless).
    linearization_point : (d,) float array
        The target-frame point about which rotations in ``hessian`` and ``covariance`` are taken
        (the target cloud's centroid). Choosing it there decouples translation from rotation.
    eigenvalues : (k,) float array
        Eigenvalues of ``hessian`` in ascending order.
    eigenvectors : (k, k) float array
        Matching unit eigenvectors, one per column.
    condition_number : float
        Condition number of the *scaled* Hessian (rotation expressed as arc length at
        ``rotation_scale``, so both blocks are in metres): largest over smallest eigenvalue;
        ``inf`` when singular.
    rotation_scale : (r,) float array
        Lever arm (m) of each rotation axis: the RMS distance of the aligned source inliers from
        the axis through ``linearization_point`` (2D, r = 1: the RMS radius; 3D, r = 3: about the
        target frame's x, y, z axes). The lengths that turn radians into metres when eigenvalues
        are compared. (Of all the finest level's
        source points when a backend reports its Hessian but not which points were inliers: the
        small_gicp backend after convergence.)
    degenerate_directions : (m, k) float array
        Unit twists (rows, in the same coordinates as ``hessian``) along which the problem is
        weakly constrained: scaled eigenvalue below ``degeneracy_threshold`` times the largest.
    covariance : (k, k) float array
        ``sigma^2 * H^-1`` with ``sigma^2`` the weighted residual variance
        ``sum(w r^2) / (sum(w) - k)``; the twist covariance in the coordinates of ``hessian``.
        Along each degenerate direction the information is taken as a millionth of the best
        direction's (``quality.covariance.WEAK_INFORMATION``, scaled coordinates): the data say
        nothing there and the pose kept its initial guess. Finite, so it can be fused.
    sigma2 : float
        The residual variance estimate used for ``covariance`` (units squared).
    quality : QualityVerdict
        Pass/fail against the configured quality gates and verification signals, and why (one
        reason per failed gate or signal).
    resolution : float
        The scene's length scale (m) that the verification's lengths are multiples of, at the
        target's median range: the largest of the finest level's voxel size, the target's
        90th-percentile point spacing and twice its measured noise
        (``quality.diagnostics.resolution_model``; for a single-viewpoint target each point's own
        resolution grows with its range, as the target's spacing does).
    verification : tuple of Check
        The verification signals measured at the pose (``ICPConfig.verify``), skipped ones included.
    scene : SceneReport or None
        Both clouds' scene profiles (spacing, extent, noise, how spacing grows with range, whether
        the frame's origin is a plausible sensor origin, ordering; each in its own frame) and every
        length the run derived from them, with the rule that gave it
        (``registration.scene.distances``). None only for a Diagnostics built by hand.
    n_source, n_target : int
        Points of the finest level, on which the diagnostics are computed (after dropping
        invalid points, cropping, outlier removal and voxel downsampling).
    """

    T_target_source: np.ndarray
    n_inliers: int
    fitness: float
    inlier_rmse: float
    hessian: np.ndarray
    linearization_point: np.ndarray
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    condition_number: float
    rotation_scale: np.ndarray
    degenerate_directions: np.ndarray
    covariance: np.ndarray
    sigma2: float
    quality: QualityVerdict
    n_source: int
    n_target: int
    resolution: float = float("nan")
    verification: tuple[Check, ...] = ()
    scene: Any = None

    def __post_init__(self) -> None:
        for name in _ARRAY_FIELDS:
            object.__setattr__(self, name, _frozen(getattr(self, name)))

    @property
    def dim(self) -> int:
        """Spatial dimension d (2 or 3)."""
        return int(self.T_target_source.shape[0] - 1)

    def check(self, name: str) -> Check | None:
        """The verification signal called ``name``, or None when it was not measured."""
        return next((c for c in self.verification if c.name == name), None)

    @property
    def is_degenerate(self) -> bool:
        """True when at least one weakly constrained direction was found."""
        return self.degenerate_directions.shape[0] > 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary of every field (arrays as nested lists, inf as the string "inf")."""

        def conv(v: Any) -> Any:
            if isinstance(v, np.ndarray):
                return conv(v.tolist())
            if isinstance(v, float) and not np.isfinite(v):
                return str(v)
            if isinstance(v, StopReason):
                return str(v)
            if isinstance(v, (list, tuple)):
                return [conv(x) for x in v]
            if isinstance(v, dict):
                return {k: conv(x) for k, x in v.items()}
            return v

        out = {}
        for name in self.__dataclass_fields__:
            v = getattr(self, name)
            if name == "history":
                v = [r.__dict__ for r in v]
            elif name == "quality":
                v = {"passed": v.passed, "reasons": list(v.reasons)}
            elif name == "verification":
                v = [dict(c.__dict__) for c in v]
            elif name in ("global_alignment", "scene"):
                v = None if v is None else v.to_dict()
            out[name] = conv(v)
        return out


@dataclass(frozen=True, eq=False, kw_only=True)
class Result(Diagnostics):
    """Outcome of one registration: the final pose with our ``Diagnostics`` of it, and how it was reached.

    Immutable; arrays are read-only. Besides every field of ``Diagnostics`` (``T_target_source``,
    ``n_inliers``, ``fitness``, ``inlier_rmse``, ``hessian``, ``linearization_point``,
    ``eigenvalues``, ``eigenvectors``, ``condition_number``, ``rotation_scale``,
    ``degenerate_directions``, ``covariance``, ``sigma2``, ``quality``, ``n_source``,
    ``n_target``, defined there):

    Attributes
    ----------
    converged : bool
        True when a convergence criterion (step size, cost change or a 2-cycle) stopped the
        finest level, False when the iteration cap was hit or the loop had to stop early.
    stop_reason : StopReason
        Why the finest level stopped (a ``str`` enum, see ``StopReason``).
    iterations : int
        Iterations run, over all pyramid levels; -1 when a backend does not report it.
    history : tuple of IterationRecord
        Per-iteration cost, inlier count, step size and kernel scale, in order.
    n_dropped_source, n_dropped_target : int
        Points dropped by preprocessing (NaN/inf, exact zeros, out of range, outliers); voxel
        downsampling is not counted as dropping.
    variant : str
        The variant that was run (after resolving ``"auto"``).
    backend : str
        Who ran the iterations: ``native``, ``open3d`` (legacy pipeline), ``open3d_tensor`` (its
        ``multi_scale_icp``) or ``small_gicp``.
    extras : dict
        Backend-specific facts (e.g. the library's own fitness), JSON-ready.
    global_alignment : GlobalReport or None
        How the initial pose was found when the registration started with a global alignment
        (``init="global"`` or a search window); None otherwise.
    """

    converged: bool
    stop_reason: StopReason
    iterations: int
    history: tuple[IterationRecord, ...]
    n_dropped_source: int = 0
    n_dropped_target: int = 0
    variant: str = ""
    backend: str = "native"
    extras: dict = field(default_factory=dict)
    global_alignment: GlobalReport | None = None

    @property
    def ok(self) -> bool:
        """Converged and every quality gate passed."""
        return self.converged and self.quality.passed
