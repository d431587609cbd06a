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
from ..correspondences import Matcher
from ..icp.hooks import Inspector
from ..icp.multiscale import Level
from ..preprocess import CentredFrame, FeatureNeeds, features, stride, voxel_downsample
from ..registry import Described
from ..types import Cloud, IterationRecord, RegistrationError, StopReason

if TYPE_CHECKING:
    from ..config.schema import ICPConfig
    from ..solvers import Solver

__all__ = [
    "Backend",
    "BackendBase",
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
    """

    T: np.ndarray
    stop_reason: StopReason
    records: list[IterationRecord] = field(default_factory=list)
    iterations: int = 0
    pairs: tuple[np.ndarray, np.ndarray] | None = None
    matcher: Matcher | None = None
    system: GaussNewtonSystem | None = None
    fixed_point_test: bool = False


@dataclass(frozen=True, eq=False)
class PreparedCloud:
    """One cloud of a level after ``Backend.prepare``: with its features, and the backend's own objects."""

    cloud: Cloud
    handle: Any = None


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
    """

    index: int
    level: Level
    source: Cloud
    target: Cloud
    source_handle: Any = None
    target_handle: Any = None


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
    """

    def __init__(self, source: Cloud, target: Cloud, levels: list[Level],
                 prepare: Callable[[Cloud, Role, FeatureNeeds], PreparedCloud],
                 needs_normals: bool, needs_covariances: bool, normal_gate: bool, threads: int | None = None) -> None:
        self.source, self.target = source, target
        self.threads = threads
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
            self._built[i] = LevelClouds(i, level, stride(src.cloud, level.stride), stride(tgt.cloud, level.stride),
                                         *handles)
        return self._built[i]

    def build(self) -> None:
        """Prepare every level now (otherwise each is prepared when a backend first uses it)."""
        for _ in self:
            pass

    def with_levels(self, levels: list[Level]) -> Pyramid:
        """The same clouds and preparation with other levels (nothing prepared yet)."""
        return Pyramid(self.source, self.target, levels, self._prepare, *self._needs, self.threads)

    def finest(self) -> LevelClouds:
        """The last (full-resolution or finest-voxel) level, on which the diagnostics are computed."""
        return self[-1]

    def _voxel_level(self, voxel: float | None) -> tuple[PreparedCloud, PreparedCloud]:
        if voxel not in self._by_voxel:
            needs_normals, needs_covariances, normal_gate = self._needs
            pair = []
            roles: tuple[tuple[Role, Cloud, bool], ...] = (("source", self.source, normal_gate),
                                                           ("target", self.target, needs_normals or normal_gate))
            for role, cloud, normals in roles:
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
    """

    cfg: ICPConfig
    solver: Solver
    frame: CentredFrame
    prior: Prior | None = None
    inspector: Inspector | None = None
    progress: Progress | None = None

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
    """

    def run_level(self, lc: LevelClouds, T: np.ndarray, ctx: RunContext, first_iteration: int) -> LevelOutcome:
        """Run one level from the centred pose ``T``; ``first_iteration`` numbers its iterations."""
        raise NotImplementedError

    def run(self, pyramid: Pyramid, T: np.ndarray, ctx: RunContext) -> LevelOutcome:
        history: list[IterationRecord] = []
        n_iter = 0
        outcome = None
        for lc in pyramid:
            ctx.level_started(lc)
            outcome = self.run_level(lc, T, ctx, len(history))
            T = outcome.T
            history.extend(outcome.records)
            n_iter = -1 if (n_iter < 0 or outcome.iterations < 0) else n_iter + outcome.iterations
        assert outcome is not None  # a pyramid has at least its finest level
        outcome.records = history
        outcome.iterations = n_iter
        return outcome
