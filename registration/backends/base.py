"""The backend contract: what the loop hands a backend, and what a backend hands back.

A backend runs the iterations of a registration (small_gicp's model, ``registration.hpp``: a
registration is a composition of components that are given what they need and never call back
into their caller). The loop (``registration.icp.loop.ICP``):

1. validates the input, prepares both clouds once (invalid points, crop, outliers) and centres
   them (``preprocess.CentredFrame``);
2. asks the backend to ``check`` the configuration against what it can run, before any work;
3. builds a ``Pyramid`` of levels, coarse to fine, whose clouds are voxelised by us and given
   their features by the backend's ``prepare`` (ours by default; small_gicp estimates its own and
   keeps its objects as the cloud's ``handle``);
4. calls ``run(pyramid, T, ctx)`` once: the backend runs the levels (``LevelBackend`` runs them in
   turn through ``run_level``; the Open3D tensor backend hands the whole pyramid to Open3D) and
   returns a ``LevelOutcome`` for the finest level, with the history of all levels;
5. computes *our* diagnostics at the returned pose on the finest level's clouds
   (``quality.diagnostics.diagnose_level``), reusing the evidence the outcome carries (the final
   correspondences, a nearest-neighbour index, or the library's own Gauss-Newton system).

Poses and clouds handed to a backend are in the centred frames; ``T`` maps the centred source
into the centred target.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np

from .. import lie
from ..correspondences import KDTreeMatcher, Matcher
from ..icp.hooks import Inspector
from ..icp.multiscale import Level
from ..preprocess import CentredFrame, FeatureNeeds, features, stride, voxel_downsample
from ..registry import Described
from ..types import Cloud, IterationRecord, RegistrationError, StopReason

if TYPE_CHECKING:
    from ..config.schema import ICPConfig
    from ..scene.distances import SceneReport
    from ..solvers import Solver

__all__ = [
    "Backend",
    "BackendBase",
    "FinestClouds",
    "Prior",
    "Progress",
    "GaussNewtonSystem",
    "LevelBackend",
    "LevelClouds",
    "LevelOutcome",
    "PreparedCloud",
    "Pyramid",
    "Role",
    "RunContext",
]

Role = Literal["source", "target"]
Prior = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
#: ``(level, iteration, cost, n_inliers) -> None``: told after every iteration (``RunContext.progress``)
Progress = Callable[[int, int, float, int], None]


@dataclass(frozen=True, eq=False)
class GaussNewtonSystem:
    """A library's own Gauss-Newton system of the minimised cost at its final pose.

    Attributes
    ----------
    H : (k, k) array
        ``J^T W J`` in the coordinates of ``Result.hessian`` (left increment, translation first,
        centred frame).
    sse : float
        Sum of squared residuals of the inliers (units squared).
    n_inliers : int
        Correspondences that entered ``H``.
    """

    H: np.ndarray
    sse: float
    n_inliers: int


@dataclass
class LevelOutcome:
    """What a level's solve hands back (and, from ``Backend.run``, the whole run's outcome).

    Attributes
    ----------
    T : (d+1, d+1) array
        Final centred pose.
    stop_reason : StopReason
        Why the (finest) level stopped.
    records : list of IterationRecord
        Per-iteration history (all levels, from ``run``); may be empty when a library reports none.
    iterations : int
        Iterations run (all levels, from ``run``); -1 when a library does not report it.
    pairs : (sel, tidx) or None
        Correspondences at the final pose, when the backend has them: the diagnostics re-score
        them instead of searching again.
    matcher : Matcher or None
        A nearest-neighbour index of the level's target the backend already built, for the
        diagnostics' search when ``pairs`` is None.
    system : GaussNewtonSystem or None
        The minimised cost's own system at the final pose, from a library that has it but no
        correspondences (small_gicp): the diagnostics then use it instead of a search.
    fixed_point_test : bool
        The backend could not say whether it converged: the diagnostics decide from the step one
        more Gauss-Newton iteration would take at the final pose with the final pairs
        (``STEP_SIZE`` below the tolerances, else ``BACKEND``).
    notes : dict
        What the run decided on the way, JSON-ready (``Result.extras``): ``coarse_levels`` when the
        finest level started from the initial guess rather than the coarse levels' pose
        (``LevelBackend.run``'s guard).
    """

    T: np.ndarray
    stop_reason: StopReason
    records: list[IterationRecord] = field(default_factory=list)
    iterations: int = 0
    pairs: tuple[np.ndarray, np.ndarray] | None = None
    matcher: Matcher | None = None
    system: GaussNewtonSystem | None = None
    fixed_point_test: bool = False
    notes: dict = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class PreparedCloud:
    """One cloud of a level after ``Backend.prepare``: with its features, and the backend's own objects."""

    cloud: Cloud
    handle: Any = None


@dataclass(frozen=True, eq=False)
class FinestClouds:
    """The finest level's clouds as preparation measured them, with their kd-trees (one build each,
    shared by the scene profile, our loop's association and the diagnostics).

    Attributes
    ----------
    voxel : float or None
        The finest level's voxel size (None: every point).
    source, target : Cloud
        The centred clouds at that voxel size, before features.
    source_tree, target_tree : KDTreeMatcher
        Their kd-trees.
    """

    voxel: float | None
    source: Cloud
    target: Cloud
    source_tree: KDTreeMatcher
    target_tree: KDTreeMatcher


@dataclass(frozen=True, eq=False)
class LevelClouds:
    """One pyramid level as a backend sees it.

    Attributes
    ----------
    index : int
        0 for the coarsest level.
    level : Level
        Voxel size, stride, distance gate and iteration cap of the level.
    source, target : Cloud
        The level's clouds in the centred frames, with the features the variant needs.
    source_handle, target_handle : object or None
        What the backend's ``prepare`` kept for each cloud (None after a stride: the handles
        describe the un-strided clouds).
    source_tree, target_tree : KDTreeMatcher or None
        Kd-trees of exactly ``source.points`` / ``target.points`` when preparation built them
        (the finest level's, ``FinestClouds``), else None.
    """

    index: int
    level: Level
    source: Cloud
    target: Cloud
    source_handle: Any = None
    target_handle: Any = None
    source_tree: KDTreeMatcher | None = None
    target_tree: KDTreeMatcher | None = None


class Pyramid:
    """The coarse-to-fine levels of one registration, each prepared on first use and kept.

    Levels with the same voxel size share one preparation (voxels, then features by the backend's
    ``prepare``); a stride is applied after it.

    Parameters
    ----------
    source, target : Cloud
        The prepared, centred full-resolution clouds.
    levels : list of Level
        Coarsest first.
    prepare : callable
        ``(cloud, role, needs) -> PreparedCloud``: the backend's feature estimation.
    needs_normals, needs_covariances : bool
        The variant's needs (normals on the target; covariances on both).
    normal_gate : bool
        The normal gate is on: both clouds need normals.
    threads : int or None
        Threads of the voxel downsampling (``ICPConfig.threads``; None: the measured default).
    finest : FinestClouds or None
        The finest voxel level's clouds and kd-trees as preparation already made them (reused).
    """

    def __init__(self, source: Cloud, target: Cloud, levels: list[Level],
                 prepare: Callable[[Cloud, Role, FeatureNeeds], PreparedCloud],
                 needs_normals: bool, needs_covariances: bool, normal_gate: bool, threads: int | None = None,
                 finest: FinestClouds | None = None) -> None:
        self.source, self.target = source, target
        self.threads = threads
        self.finest_clouds = finest
        self.levels = list(levels)
        self._prepare = prepare
        self._needs = (needs_normals, needs_covariances, normal_gate)
        self._by_voxel: dict[float | None, tuple[PreparedCloud, PreparedCloud]] = {}
        self._built: dict[int, LevelClouds] = {}

    def __len__(self) -> int:
        return len(self.levels)

    def __iter__(self) -> Iterator[LevelClouds]:
        return (self[i] for i in range(len(self.levels)))

    def __getitem__(self, i: int) -> LevelClouds:
        i = range(len(self.levels))[i]  # negative indices; IndexError beyond
        if i not in self._built:
            level = self.levels[i]
            src, tgt = self._voxel_level(level.voxel_size)
            handles = (src.handle, tgt.handle) if level.stride == 1 else (None, None)
            f = self.finest_clouds
            same = (f is not None and level.stride == 1 and f.voxel == level.voxel_size
                    and len(f.source) == len(src.cloud) and len(f.target) == len(tgt.cloud))
            trees = (f.source_tree, f.target_tree) if same and f is not None else (None, None)
            self._built[i] = LevelClouds(i, level, stride(src.cloud, level.stride), stride(tgt.cloud, level.stride),
                                         *handles, *trees)
        return self._built[i]

    def build(self) -> None:
        """Prepare every level now (otherwise each is prepared when a backend first uses it)."""
        for _ in self:
            pass

    def with_levels(self, levels: list[Level]) -> Pyramid:
        """The same clouds and preparation with other levels (nothing prepared yet)."""
        return Pyramid(self.source, self.target, levels, self._prepare, *self._needs, self.threads,
                       self.finest_clouds)

    def finest(self) -> LevelClouds:
        """The last (full-resolution or finest-voxel) level, on which the diagnostics are computed."""
        return self[-1]

    def _voxel_level(self, voxel: float | None) -> tuple[PreparedCloud, PreparedCloud]:
        if voxel not in self._by_voxel:
            needs_normals, needs_covariances, normal_gate = self._needs
            pair = []
            roles: tuple[tuple[Role, Cloud, bool], ...] = (("source", self.source, normal_gate),
                                                           ("target", self.target, needs_normals or normal_gate))
            f = self.finest_clouds
            done = {"source": f.source, "target": f.target} if f is not None and f.voxel == voxel else {}
            for role, cloud, normals in roles:
                if role in done:
                    c = done[role]
                else:
                    c = cloud if voxel is None else voxel_downsample(cloud, voxel, self.threads)
                if len(c) < lie.dof(c.dim):
                    raise RegistrationError(
                        f"{role} has {len(c)} points at voxel size {voxel}; use a smaller voxel_size"
                    )
                pair.append(self._prepare(c, role, FeatureNeeds(normals, needs_covariances, voxel is not None)))
            self._by_voxel[voxel] = (pair[0], pair[1])
        return self._by_voxel[voxel]


@dataclass(frozen=True, eq=False)
class RunContext:
    """Everything a backend's ``run`` reads besides the pyramid and the initial pose.

    Attributes
    ----------
    cfg : ICPConfig
        The resolved configuration.
    solver : Solver
        The variant's solver (stateless).
    frame : CentredFrame
        The centroids: the inspector's states are in the original target frame, and projective
        matching needs the target sensor's origin.
    prior : callable or None
        ``(H, g, T) -> (H, g)`` adding the Tikhonov / prior-pose terms (``solvers.prior``).
    inspector : Inspector or None
        Receives ``on_level`` / ``on_iteration``; None costs nothing.
    progress : callable or None
        ``(level, iteration, cost, n_inliers) -> None``, called after every iteration of our loop
        (the CLI's progress display of long registrations); None costs nothing.
    scene : SceneReport or None
        The clouds' scene profiles (``scene.distances``): the coarse-to-fine guard scores poses
        with the verification's resolution (None: the finest gate).
    """

    cfg: ICPConfig
    solver: Solver
    frame: CentredFrame
    prior: Prior | None = None
    inspector: Inspector | None = None
    progress: Progress | None = None
    scene: SceneReport | None = None

    def level_started(self, lc: LevelClouds) -> None:
        """Tell the inspector a level starts (its clouds are centred: the centroids come along)."""
        if self.inspector is not None:
            self.inspector.on_level(lc.index, lc.source, lc.target, source_centroid=self.frame.source_centroid,
                                    target_centroid=self.frame.target_centroid)


class Backend(Described, Protocol):
    """Who runs the iterations of a registration. Entries of ``registration.backends.BACKENDS``.

    Attributes
    ----------
    name : str
        The configuration's ``backend`` value.
    description : str
        One line: the library and what of it runs.
    order : int
        Listing order.
    dims : tuple of int
        Spatial dimensions it registers.
    variants : tuple of str
        Variants it runs.
    supports_prior : bool
        Accepts a prior pose (``ICP.register(..., prior_pose=...)``).
    single_blas_thread_from : int or None
        From this many points in the larger input cloud the whole registration runs with one
        BLAS thread (``registration._threads``); None: never.
    """

    @property
    def dims(self) -> tuple[int, ...]: ...

    @property
    def variants(self) -> tuple[str, ...]: ...

    @property
    def supports_prior(self) -> bool: ...

    @property
    def single_blas_thread_from(self) -> int | None: ...

    def defaults(self, variant: str) -> Mapping[str, Any] | None:
        """The recommended options of ``variant`` on this backend, or None for the variant's own."""
        ...

    def check(self, cfg: ICPConfig, dim: int) -> None:
        """Raise ``RegistrationError`` naming an option this backend cannot honour (before any work)."""
        ...

    def prepare(self, cloud: Cloud, role: Role, needs: FeatureNeeds, cfg: ICPConfig) -> PreparedCloud:
        """One level's cloud with the features ``needs`` asks for (and the backend's own objects)."""
        ...

    def run(self, pyramid: Pyramid, T: np.ndarray, ctx: RunContext) -> LevelOutcome:
        """Run every level from the centred initial pose ``T``; the finest level's outcome."""
        ...


class BackendBase:
    """Defaults for a backend: our own features in ``prepare``, no option refused, the variant's own defaults.

    Subclasses set the class attributes of ``Backend`` and implement ``run`` (or derive from
    ``LevelBackend`` and implement ``run_level``).
    """

    name = "base"
    description = ""
    order = 100
    dims: tuple[int, ...] = (2, 3)
    variants: tuple[str, ...] = ()
    supports_prior = False
    single_blas_thread_from: int | None = None
    #: variant -> its recommended options on this backend (what ``defaults`` returns)
    recommended: Mapping[str, Mapping[str, Any]] = {}

    def defaults(self, variant: str) -> Mapping[str, Any] | None:
        return self.recommended.get(variant)

    def check(self, cfg: ICPConfig, dim: int) -> None:
        pass

    def prepare(self, cloud: Cloud, role: Role, needs: FeatureNeeds, cfg: ICPConfig) -> PreparedCloud:
        return PreparedCloud(features(cloud, needs, cfg))

    def run(self, pyramid: Pyramid, T: np.ndarray, ctx: RunContext) -> LevelOutcome:
        raise NotImplementedError


class LevelBackend(BackendBase):
    """Base of the backends that run one pyramid level at a time (``run_level``), coarse to fine.

    ``run`` chains the levels (each starts from the previous one's pose), tells the inspector
    when each starts, and returns the last level's outcome with the records and the iteration
    count of all levels (-1 as soon as one level does not report it).

    Coarse levels widen the basin of a poor guess; they must not throw a good guess away. So before
    the finest level the pose the coarse levels reached and the initial guess are scored on the
    finest level's clouds as the verification scores a pose -- the share of sampled source points
    within their resolution of the target, less the share in the target's free space when its
    sensor origin is known (``guard_score``) -- and the finest level starts from the guess when it
    explains more than ``GUARD_RATIO`` times what the coarse levels' pose does (a coarse level that
    flipped or slid a right start away: on the tuning split of the simulated rooms, such poses
    scored 0.4 of the truth's); ``LevelOutcome.notes`` says so. It cannot catch a slide that
    explains about as much as the start (a partial-overlap pair sliding along its floor and walls
    scored 0.9-1.3 times the truth, as did right corrections along a street: 1.1): the default
    guess uncertainty keeps the coarse gates from reaching such slides (``scene.distances``).
    """

    def run_level(self, lc: LevelClouds, T: np.ndarray, ctx: RunContext, first_iteration: int) -> LevelOutcome:
        """Run one level from the centred pose ``T``; ``first_iteration`` numbers its iterations."""
        raise NotImplementedError

    def run(self, pyramid: Pyramid, T: np.ndarray, ctx: RunContext) -> LevelOutcome:
        history: list[IterationRecord] = []
        n_iter = 0
        outcome = None
        T_init = T
        notes: dict = {}
        last = len(pyramid) - 1
        for lc in pyramid:
            if lc.index == last and last > 0:
                T, notes = _guarded_start(lc, T, T_init, ctx)
                T = _remapped_start(lc, T, T_init, ctx)
            ctx.level_started(lc)
            outcome = self.run_level(lc, T, ctx, len(history))
            T = outcome.T
            history.extend(outcome.records)
            n_iter = -1 if (n_iter < 0 or outcome.iterations < 0) else n_iter + outcome.iterations
        assert outcome is not None  # a pyramid has at least its finest level
        outcome.records = history
        outcome.iterations = n_iter
        outcome.notes = {**outcome.notes, **notes}
        return outcome


#: source points the guard scores (an even stride)
GUARD_SAMPLE = 1000
#: the initial guess replaces the coarse levels' pose when it scores more than this many times it
GUARD_RATIO = 1.5


def guard_score(lc: LevelClouds, T: np.ndarray, ctx: RunContext) -> float:
    """The evidence for the centred pose ``T`` on a level's clouds, as the verification measures it
    (``globalreg.pipeline.evidence``): the share of (at most ``GUARD_SAMPLE``, an even stride of) its
    source points within their resolution of the target (the verification's resolution model,
    ``quality.diagnostics.resolution_model``; the level's gate without a scene profile), minus the
    share of them in the target's free space when its sensor origin is known."""
    from ..correspondences import KDTreeMatcher
    from ..scene.resolution import Resolution, resolution_model, sensor_origin

    src = lc.source.points
    idx = np.linspace(0, len(src) - 1, min(GUARD_SAMPLE, len(src))).astype(np.int64)
    tree = lc.target_tree if lc.target_tree is not None else KDTreeMatcher(lc.target.points)
    d = lc.source.dim
    q = src[idx] @ T[:d, :d].T + T[:d, d]
    o = sensor_origin(ctx.cfg, d)
    sensor = None if o is None else o - ctx.frame.target_centroid
    if ctx.scene is None:
        res = Resolution(float(lc.level.max_correspondence_distance or 1.0))
    else:
        res = resolution_model(ctx.cfg, lc.level, ctx.scene.target, sensor)
    r = res.of(q)
    dist, hit = tree.match(q, float(r.max()))
    score = float(np.mean((hit >= 0) & (dist <= r)))
    if sensor is not None:
        from ..quality.verify.signals.free_space import in_free_space

        free = in_free_space(lc.target, sensor, q, res.base, ctx.cfg.verify.free_space_margin * r)
        if not isinstance(free, str):
            score -= free[0] / len(q)
    return score


def _remapped_start(lc: LevelClouds, T: np.ndarray, T_init: np.ndarray, ctx: RunContext) -> np.ndarray:
    """The finest level's start with the coarse levels' motion taken back along the finest level's
    degenerate directions (``remap_degenerate``): solution remapping (Zhang, Kaess & Singh, ICRA
    2016) across the pyramid, whose every level takes no step where *its* data say nothing -- but a
    coarse level sees a scene otherwise (a tunnel's voxelised open ends constrain it along its axis,
    its full-resolution walls do not). The finest level's Hessian is taken at ``T`` over the guard's
    sample of its source points, with the loop's gates and IRLS weights; the motion
    ``xi = log(T T_init^-1)`` loses its components along the weak eigenvectors of the scaled
    Hessian (``quality.degeneracy``)."""
    cfg = ctx.cfg
    if not cfg.remap_degenerate or np.array_equal(T, T_init):
        return T
    from ..correspondences import KDTreeMatcher, associate
    from ..quality.degeneracy import analyse_degeneracy
    from ..solvers import make_pairs
    from ..solvers.base import rotation_scales
    from ..weighting import IRLS, kernel_scale_floor

    idx = np.linspace(0, len(lc.source) - 1, min(GUARD_SAMPLE, len(lc.source))).astype(np.int64)
    src = lc.source.select(idx)
    tree = lc.target_tree if lc.target_tree is not None else KDTreeMatcher(lc.target.points)
    src_t, sel, tidx = associate(tree, src, lc.target, T, lc.level.max_correspondence_distance,
                                 cfg.model_copy(update={"mutual": False}))
    k = lie.dof(src.dim)
    if sel.size < 2 * k:
        return T
    pairs = make_pairs(ctx.solver, src, lc.target, src_t, sel, tidx, T)
    r = ctx.solver.residuals(pairs)
    w, _ = IRLS(cfg.kernel, cfg.kernel_scale)(r, kernel_scale_floor(cfg, lc.level.voxel_size)[1])
    H = ctx.solver.geometry_hessian(pairs, w)
    if H is None:
        H = ctx.solver.linearize(pairs, w, r)[0]
    deg = analyse_degeneracy(H, rotation_scales(pairs.src), cfg.degeneracy_threshold)
    if not deg.weak.any():
        return T
    s = deg.scale
    xi_s = s * lie.log(T @ lie.inverse(T_init))
    V = deg.scaled_eigenvectors[:, deg.weak]
    return lie.exp((xi_s - V @ (V.T @ xi_s)) / s) @ T_init


def _guarded_start(lc: LevelClouds, T: np.ndarray, T_init: np.ndarray, ctx: RunContext) -> tuple[np.ndarray, dict]:
    """The finest level's start: the coarse levels' pose ``T``, or the initial guess when it explains
    clearly more (``LevelBackend``'s guard)."""
    if np.array_equal(T, T_init):
        return T, {}
    s_coarse, s_init = guard_score(lc, T, ctx), guard_score(lc, T_init, ctx)
    if GUARD_RATIO * s_coarse < s_init:
        return T_init, {"coarse_levels": f"not taken: their evidence {s_coarse:.2f} (the share of points within "
                                         f"their resolution, less those in free space) against the initial guess's "
                                         f"{s_init:.2f} (more than {GUARD_RATIO:g} times theirs): the finest level "
                                         "started from the guess"}
    return T, {}
