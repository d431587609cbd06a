"""The registration, top to bottom: prepare -> the backend runs the pyramid's levels -> diagnose -> Result.

``ICP.register`` prepares both clouds once (invalid points, crop, outlier removal) and centres them
(``preprocess.CentredFrame``), builds the coarse-to-fine ``Pyramid`` whose levels the configured
backend prepares and runs (``registration.backends``: our own loop is the ``native`` backend), and
computes the same diagnostics for every backend at the final pose on the finest level's clouds
(``quality.diagnostics``). ``ICP.diagnose`` runs the same preparation and diagnostics at a given
pose without registering.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from .. import lie
from .._threads import single_blas_thread
from ..backends import BACKENDS
from ..backends.base import (
    Backend,
    FinestClouds,
    LevelOutcome,
    PreparedCloud,
    Prior,
    Progress,
    Pyramid,
    Role,
    RunContext,
)
from ..config.schema import ICPConfig
from ..correspondences import KDTreeMatcher
from ..preprocess import (
    CentredFrame,
    FeatureNeeds,
    centroid,
    crop_range,
    drop_invalid,
    remove_statistical_outliers,
    voxel_downsample,
)
from ..quality.diagnostics import Rerun, diagnose_level
from ..scene import SceneProfile, measure
from ..scene.distances import Guess, SceneReport, finest_voxel, resolve
from ..solvers import VARIANTS, make_prior
from ..types import Cloud, Diagnostics, RegistrationError, Result, StopReason
from .hooks import Inspector, NullInspector
from .multiscale import Level, build_levels

__all__ = ["ICP", "PreparedPair"]


@dataclass(frozen=True, eq=False)
class _Prepared:
    """A cleaned, centred cloud, its centroid, how many points preparation dropped, its ordering
    (``SceneProfile.ordering``) and role name."""

    cloud: Cloud
    centroid: np.ndarray
    n_dropped: int
    ordering: str | None
    name: str


@dataclass(frozen=True, eq=False)
class _Measured:
    """The finest level's clouds with their trees, and their profiles (source, target)."""

    clouds: FinestClouds
    profiles: tuple[SceneProfile, SceneProfile]


@dataclass(frozen=True, eq=False)
class PreparedPair:
    """A pair as ``ICP.register`` hands it to the backend.

    Attributes
    ----------
    source, target : Cloud
        The cleaned (invalid points, crop, outliers), centred full-resolution clouds.
    frame : CentredFrame
        Their centroids.
    pyramid : Pyramid
        The coarse-to-fine levels, each prepared (voxels, features) on first use.
    T_init, T_centred : (d+1, d+1) arrays
        The initial ``T_target_source`` between the original frames, and between the centred ones.
    n_dropped_source, n_dropped_target : int
        Points dropped by the cleaning.
    cfg : ICPConfig
        The configuration of this pair's run: the ``ICP``'s with every ``auto`` length derived from
        the clouds' profiles (``scene.distances.resolve``).
    scene : SceneReport
        The profiles and the derived lengths, with their reasons.
    """

    source: Cloud
    target: Cloud
    frame: CentredFrame
    pyramid: Pyramid
    T_init: np.ndarray
    T_centred: np.ndarray
    n_dropped_source: int
    n_dropped_target: int
    cfg: ICPConfig
    scene: SceneReport


CloudPreparer = Callable[[Cloud, Role, FeatureNeeds, ICPConfig], PreparedCloud]


class ICP:
    """A configured registration; ``register`` runs it on one pair, ``diagnose`` judges a given pose.

    Parameters
    ----------
    config : ICPConfig
        The resolved configuration (see ``registration.config.resolve_config``).
    inspector : Inspector or None
        Receives ``on_level`` / ``on_iteration`` / ``on_result``; None (the default) costs nothing.
    progress : callable or None
        ``(level, iteration, cost, n_inliers) -> None`` after every iteration of our loop
        (``RunContext.progress``); None costs nothing.
    """

    def __init__(self, config: ICPConfig, inspector: Inspector | None = None,
                 progress: Progress | None = None) -> None:
        self.cfg = config
        self.variant = VARIANTS.get(config.variant)
        self.solver = self.variant.solver()
        # the null inspector is dropped here, so the loop builds no states for it at all
        self.inspector = None if isinstance(inspector, NullInspector) else inspector
        self.backend: Backend = BACKENDS.get(config.backend)
        self.progress = progress

    # ------------------------------------------------------------------ the registration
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
        limit = self.backend.single_blas_thread_from
        if limit is not None and max(len(source), len(target)) >= limit:
            with single_blas_thread():
                return self._register(source, target, init, prior_pose, prior_information)
        return self._register(source, target, init, prior_pose, prior_information)

    def _register(self, source: Cloud, target: Cloud, init: np.ndarray | None, prior_pose: np.ndarray | None,
                  prior_information: np.ndarray | None) -> Result:
        backend = self.backend
        if prior_pose is not None and not backend.supports_prior:
            raise RegistrationError(f"prior_pose is only supported by the native backend, not {self.cfg.backend}")
        pair = self.prepare(source, target, init)
        prior = self._prior(pair, prior_pose, prior_information)
        outcome = backend.run(pair.pyramid, pair.T_centred, self.context(pair, prior))
        reruns = self._reruns(pair, source, target, prior, backend) if pair.cfg.verify.mode == "thorough" else None
        result = self.result(pair, outcome, reruns)
        if self.inspector is not None:
            self.inspector.on_result(result)
        return result

    def register_prepared(self, pair: PreparedPair, source: Cloud, target: Cloud, init: np.ndarray) -> Result:
        """Register a pair that ``prepare`` already prepared, from the initial pose ``init``.

        The global alignment's refinements: several hypotheses on one pair, whose pyramid levels
        are prepared once. ``source`` and ``target`` are the clouds ``prepare`` was given (the
        thorough verification's swap registers them from scratch). The inspector, if any, is not
        told of the result (the caller chooses which one is).

        Parameters
        ----------
        pair : PreparedPair
        source, target : Cloud
        init : (d+1, d+1) array
            Initial ``T_target_source`` between the clouds' own frames.

        Returns
        -------
        Result
        """
        p = replace(pair, T_init=np.asarray(init, dtype=float), T_centred=pair.frame.centred(init))
        outcome = self.backend.run(p.pyramid, p.T_centred, self.context(p, None))
        reruns = self._reruns(p, source, target, None, self.backend) if p.cfg.verify.mode == "thorough" else None
        return self.result(p, outcome, reruns)

    def prepare(self, source: Cloud, target: Cloud, init: np.ndarray | None = None,
                guess: Guess | None = None) -> PreparedPair:
        """Validate and prepare a pair exactly as ``register`` does before the backend runs.

        Both clouds are cleaned and measured (``scene.measure``), the configuration's ``auto``
        lengths are derived from the profiles and the guess (``scene.distances.resolve``), then the
        backend's ``check`` runs (an option it cannot honour fails before any registration work);
        the pyramid's levels are built, with the backend's ``prepare``, when first used.

        Parameters
        ----------
        source, target : Cloud
        init : (d+1, d+1) array, optional
            Initial ``T_target_source`` (identity when None).
        guess : Guess, optional
            How good ``init`` is known to be (a global hypothesis's accuracy); default: a plain guess.

        Returns
        -------
        PreparedPair
        """
        T0 = self._validate(source, target, init, "init")
        return self._prepare_pair(source, target, T0, self.backend.prepare, guess, check=True)

    def context(self, pair: PreparedPair, prior: Prior | None = None) -> RunContext:
        """What the backend's ``run`` reads besides the pyramid (the pair's configuration, solver, frame,
        prior, inspector)."""
        return RunContext(pair.cfg, self.solver, pair.frame, prior, self.inspector, self.progress, pair.scene)

    def diagnose(self, source: Cloud, target: Cloud, T: np.ndarray, init: np.ndarray | None = None) -> Diagnostics:
        """Our diagnostics of the pose ``T`` (``T_target_source``), as ``register`` computes them at its end.

        Both clouds are prepared as for a registration (our own features, whatever the backend)
        and the diagnostics are computed on the finest level's clouds with one fresh association.

        Parameters
        ----------
        source, target : Cloud
            Clouds in their own frames, same dimension d.
        T : (d+1, d+1) array
            The pose to judge.
        init : (d+1, d+1) array, optional
            The guess ``T`` started from, for the jump gates; default ``T`` (no jump).

        Returns
        -------
        Diagnostics
        """
        T0 = self._validate(source, target, T, "T")
        # our own features whatever the configured backend: the native backend's preparation
        pair = self._prepare_pair(source, target, T0, BACKENDS.get("native").prepare, Guess("exact"))
        finest = pair.pyramid.finest()
        T_init = None if init is None else np.asarray(init, dtype=float)
        reruns = (self._reruns(pair, source, target, None, BACKENDS.get("native"), adopt=False)
                  if pair.cfg.verify.mode == "thorough" else None)
        fields, _, _ = diagnose_level(finest.source, finest.target, finest.level, pair.T_centred, pair.cfg,
                                      self.solver, pair.frame, None, T_init, reruns, pair.scene,
                                      (finest.source_tree, finest.target_tree))
        return Diagnostics(**fields, scene=pair.scene)

    # ------------------------------------------------------------------ steps
    def _validate(self, source: Cloud, target: Cloud, init: np.ndarray | None, what: str) -> np.ndarray:
        """The initial pose as a rigid ``(d+1, d+1)`` array, once the clouds fit the variant."""
        cfg = self.cfg
        if source.dim != target.dim:
            raise RegistrationError(f"source is {source.dim}D but target is {target.dim}D")
        d = source.dim
        dims = self.variant.dims
        if d not in dims:
            other = "point_to_plane" if d == 3 else "point_to_line"
            raise RegistrationError(f"variant {cfg.variant} is for {dims[0]}D data; this is {d}D (try {other})")
        T0 = np.eye(d + 1) if init is None else np.asarray(init, dtype=float)
        if T0.shape != (d + 1, d + 1) or not lie.is_rigid(T0):
            raise RegistrationError(f"{what} must be a rigid {d + 1}x{d + 1} transform")
        return T0

    def _prepare_pair(self, source: Cloud, target: Cloud, T0: np.ndarray, prepare: CloudPreparer,
                      guess: Guess | None = None, check: bool = False) -> PreparedPair:
        """Clean, measure and centre both clouds, derive the pair's configuration, centre the initial
        pose, set up the pyramid (``check``: the backend's check of the derived configuration)."""
        src = self._prepare(source, "source")
        tgt = self._prepare(target, "target")
        _check_voxels(_given_voxels(self.cfg), src.cloud, tgt.cloud)  # before any voxel grid is built
        finest = self._measure(src, tgt)
        cfg, scene = resolve(self.cfg, finest.profiles[0], finest.profiles[1], guess, finest.clouds.voxel)
        if check:
            self.backend.check(cfg, source.dim)
        frame = CentredFrame(src.centroid, tgt.centroid)
        levels = build_levels(cfg)
        _check_voxels(levels, src.cloud, tgt.cloud)
        pyramid = Pyramid(src.cloud, tgt.cloud, levels,
                          lambda cloud, role, needs: prepare(cloud, role, needs, cfg),
                          self.solver.needs_normals, self.solver.needs_covariances, cfg.normal_gate_deg is not None,
                          cfg.threads, finest.clouds)
        return PreparedPair(src.cloud, tgt.cloud, frame, pyramid, T0, frame.centred(T0), src.n_dropped, tgt.n_dropped,
                            cfg, scene)

    def _measure(self, src: _Prepared, tgt: _Prepared) -> _Measured:
        """The finest level's clouds (``scene.distances.finest_voxel``), their kd-trees and profiles.

        Each cloud is measured as the registration's finest level will see it (every point by
        default; the voxel the user chose), in its own frame (ranges from its frame's origin), on
        the kd-tree that level's association and the diagnostics reuse.
        """
        cfg = self.cfg
        voxel = finest_voxel(cfg, src.cloud, tgt.cloud)
        clouds, trees, profiles = [], [], []
        for p in (src, tgt):
            c = p.cloud if voxel is None else voxel_downsample(p.cloud, voxel, cfg.threads)
            if len(c) < lie.dof(c.dim):
                raise RegistrationError(f"{p.name} has {len(c)} points at voxel size {voxel}; use a smaller voxel_size")
            tree = KDTreeMatcher(c.points, cfg.threads)
            clouds.append(c)
            trees.append(tree)
            profiles.append(measure(c, p.ordering, -p.centroid, tree))
        finest = FinestClouds(voxel, clouds[0], clouds[1], trees[0], trees[1])
        return _Measured(finest, (profiles[0], profiles[1]))

    def _prepare(self, cloud: Cloud, name: str) -> _Prepared:
        """Drop invalid points, crop by range, remove outliers, measure the profile, centre (once per cloud)."""
        cfg = self.cfg
        min_pts = lie.dof(cloud.dim)
        rings = cloud.attributes is not None and "ring" in cloud.attributes
        if cloud.attributes is not None:  # registration never reads them: no row selection to pay for
            cloud = cloud.with_(attributes=None)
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
            # (saves an allocation and a pass over the points)
            pts.setflags(write=True)
            pts -= c
            centred = pts
        else:
            centred = pts - c
        centred.setflags(write=False)  # fresh array: the Cloud takes it without a copy
        return _Prepared(cloud.with_(points=centred), c, n_drop + n_crop + n_out, "rings" if rings else None, name)

    def _reruns(self, pair: PreparedPair, source: Cloud, target: Cloud, prior: Prior | None,
                backend: Backend, adopt: bool = True) -> Rerun:
        """The registrations the thorough verification runs: restarts on the same prepared pair
        (its levels are already prepared), and the swapped pair from scratch."""
        quiet = self.cfg.model_copy(update={"verify": self.cfg.verify.model_copy(update={"mode": "off"})})
        ctx = RunContext(pair.cfg, self.solver, pair.frame, prior, None, self.progress, pair.scene)

        def rerun(T0_centred: np.ndarray) -> LevelOutcome:
            return backend.run(pair.pyramid, T0_centred, ctx)

        def swap(T: np.ndarray) -> tuple[np.ndarray, bool]:
            res = ICP(quiet).register(target, source, init=lie.inverse(T))
            return res.T_target_source, res.converged

        return Rerun(rerun, swap, adopt)

    def _prior(self, pair: PreparedPair, prior_pose: np.ndarray | None,
               prior_information: np.ndarray | None) -> Prior | None:
        """The Tikhonov / prior-pose term in centred coordinates, or None."""
        cfg = pair.cfg
        if cfg.tikhonov <= 0.0 and prior_pose is None:
            return None
        k = lie.dof(pair.source.dim)
        prior_c = None if prior_pose is None else pair.frame.centred(np.asarray(prior_pose, float))
        info = None if prior_information is None else np.asarray(prior_information, float)
        if info is not None and info.shape != (k, k):
            raise RegistrationError(f"prior_information must be {k}x{k}")
        if prior_c is not None and info is None:
            raise RegistrationError("prior_pose needs prior_information")
        return make_prior(cfg.tikhonov, pair.T_centred, prior_c, info)

    def result(self, pair: PreparedPair, outcome: LevelOutcome, reruns: Rerun | None = None) -> Result:
        """The frozen ``Result`` of a run: the outcome's pose and history, our diagnostics at that pose.

        ``register`` is ``prepare`` -> ``backend.run`` -> ``result``; the three steps are public so
        that a caller can time or inspect them apart (``scripts/bench_3d.py``).
        """
        cfg = pair.cfg
        finest = pair.pyramid.finest()
        trees = (finest.source_tree, finest.target_tree)
        fields, fixed_point, better = diagnose_level(finest.source, finest.target, finest.level, outcome.T, cfg,
                                                     self.solver, pair.frame, outcome, pair.T_init, reruns, pair.scene,
                                                     trees)
        extras: dict = dict(outcome.notes)
        if better is not None:
            # a restart found a clearly better alignment: it is the result (the restarts' check says so,
            # and is kept); the other signals, swap included, are measured again at the new pose
            checks = [c for c in fields["verification"] if c.name == "restarts"]
            outcome = better
            again = None if reruns is None else Rerun(None, reruns.swap, reruns.adopt)
            fields, fixed_point, _ = diagnose_level(finest.source, finest.target, finest.level, outcome.T, cfg,
                                                    self.solver, pair.frame, outcome, pair.T_init, again, pair.scene,
                                                    trees)
            kept = tuple(c for c in fields["verification"] if c.name != "restarts") + tuple(checks)
            fields["verification"] = kept
            extras["taken_from_restart"] = True
        stop = StopReason(outcome.stop_reason if fixed_point is None else fixed_point)
        return Result(
            **fields,
            converged=stop.converged,
            stop_reason=stop,
            iterations=outcome.iterations,
            history=tuple(outcome.records),
            n_dropped_source=pair.n_dropped_source,
            n_dropped_target=pair.n_dropped_target,
            variant=cfg.variant,
            backend=cfg.backend,
            extras=extras,
            scene=pair.scene,
        )


MAX_VOXELS_PER_AXIS = 1_000_000
"""Most voxels a level's grid may span along one axis of the clouds' bounding box."""


def _given_voxels(cfg: ICPConfig) -> list[float]:
    """The voxel sizes the user gave (``voxel_size`` as a size or a list, the pyramid's levels)."""
    vox = cfg.voxel_size
    out = list(vox) if isinstance(vox, list) else [vox] if isinstance(vox, float) else []
    return out + [lv.voxel_size for lv in cfg.pyramid or [] if lv.voxel_size is not None]


def _check_voxels(levels: list[Level] | list[float], source: Cloud, target: Cloud) -> None:
    """Refuse a voxel size so small for the clouds' extent that its grid cannot be indexed.

    Open3D indexes voxels with 32-bit integers and our Morton order with 21 bits per axis; far
    before either overflows, a voxel below a millionth of the extent keeps every point anyway.
    """
    given = [lv if isinstance(lv, float) else lv.voxel_size for lv in levels]
    voxels = [v for v in given if v is not None]
    if not voxels:
        return
    # per-column reductions: np.ptp(axis=0) costs 8x as much on a tall (N, 3) array (2.8 ms on
    # the 70k-point LiDAR scan, twice per registration)
    extent = max(float(col.max() - col.min()) for c in (source, target) for col in c.points.T)
    if extent <= 0.0:
        return
    for v in voxels:
        cells = extent / v
        if cells > MAX_VOXELS_PER_AXIS:
            raise RegistrationError(
                f"voxel_size {v:g} m: the clouds span {extent:.4g} m, which is {cells:.3g} voxels along one "
                f"axis (at most {MAX_VOXELS_PER_AXIS:,}); use a voxel of at least "
                f"{extent / MAX_VOXELS_PER_AXIS:.3g} m, or no voxel_size to keep every point"
            )
