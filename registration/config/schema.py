"""The configuration schema: one pydantic model, the single source of truth for every option.

Unknown keys are errors (``extra="forbid"``) and every number has its valid range, so a typo in a
YAML preset fails with the key's path instead of being silently ignored. The allowed variants,
kernels and backends are the names in their registries (``solvers.VARIANTS``,
``weighting.KERNELS``, ``backends.BACKENDS``): a new module there is a new allowed value here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..backends import BACKENDS
from ..globalreg.base import GLOBAL_METHODS
from ..solvers import VARIANTS
from ..weighting import KERNELS

if TYPE_CHECKING:
    VariantName = str
    KernelName = str
    BackendName = str
    GlobalMethodName = str
else:  # the registries' names, as Literals: pydantic lists them in its errors
    VariantName = Literal[VARIANTS.names()]
    KernelName = Literal[KERNELS.names()]
    BackendName = Literal[BACKENDS.names()]
    GlobalMethodName = Literal[("auto", *GLOBAL_METHODS.names())]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


class PyramidLevel(_Strict):
    """One level of a coarse-to-fine pyramid, solved before the finer ones."""

    stride: int = Field(1, ge=1, le=64, description="2D scans: keep every stride-th point of both scans.")
    voxel_size: float | None = Field(None, gt=0, description="Voxel downsampling at this level (m).")
    max_correspondence_distance: float | None = Field(
        None, gt=0, description="Distance gate at this level (m); None keeps the run's value."
    )
    max_iterations: int | None = Field(None, ge=1, le=10000, description="Iteration cap at this level.")


class QualityGates(_Strict):
    """Thresholds that decide the pass/fail verdict of a result (None switches a gate off)."""

    min_inliers: int | None = Field(10, ge=0, description="Fewest inlier correspondences accepted.")
    min_fitness: float | None = Field(
        0.3, ge=0, le=1, description="Smallest accepted share of source points with an inlier."
    )
    max_rmse: float | None = Field(None, gt=0, description="Largest accepted inlier RMSE (metric units).")
    max_condition_number: float | None = Field(
        1e4, gt=1, description="Largest accepted condition number of the scaled Hessian."
    )
    max_translation: float | None = Field(
        None, gt=0, description="Largest accepted translation from the initial guess (m): rejects jumps."
    )
    max_rotation_deg: float | None = Field(
        None, gt=0, le=180, description="Largest accepted rotation from the initial guess (degrees)."
    )
    fail_on_degenerate: bool = Field(True, description="A degenerate direction fails the verdict.")


class VerifyOptions(_Strict):
    """Verification: signals beyond the gates that tell a right alignment from a wrong local minimum.

    Lengths are multiples of the scene's resolution (``Diagnostics.resolution``: the finest voxel
    size, or the target's point spacing when not voxelised), so one setting holds from object
    scans to street-scale LiDAR. The defaults come from labelled studies
    (``registration/resources/studies/verification.yaml``; figures in the README).
    """

    mode: Literal["off", "cheap", "thorough"] = Field(
        "cheap",
        description="off: the gates only; cheap: free space, residuals, overlap; thorough: also the "
                    "swap (round-trip) test and restarts from perturbed guesses.",
    )
    sensor_origin: Literal["auto", "frame", "none"] | list[float] = Field(
        "auto",
        description="Where the target's sensor was, in the target frame: 'auto' (its frame's origin when the "
                    "target's profile says it is a single-viewpoint scan seen from there, else unknown), 'frame' "
                    "(its origin), 'none' (unknown: the free-space check is skipped) or [x, y(, z)] (m).",
    )
    resolution: float | None = Field(
        None, gt=0,
        description="The verification's length unit (m); None: from the scene (the finest voxel, else the local "
                    "point spacing at each point's range, never below the measured noise).",
    )
    max_free_space: float = Field(
        0.05, ge=0, le=1,
        description="Largest accepted share of aligned source points lying in the target's observed free space.",
    )
    free_space_margin: float = Field(
        3.0, gt=0, description="A point is in free space when it is this many resolutions in front of a return."
    )
    min_tight_fitness: float = Field(
        0.35, ge=0, le=1,
        description="Smallest accepted share of source points within one resolution of the target.",
    )
    min_reverse_overlap: float = Field(
        0.2, ge=0, le=1,
        description="Smallest accepted share of target points with a source point within the distance gate.",
    )
    swap_tolerance: float = Field(
        10.0, gt=0, description="Thorough: largest accepted round-trip error T_ab T_ba (resolutions) ..."
    )
    swap_tolerance_deg: float = Field(2.0, gt=0, description="... and degrees.")
    restarts: int = Field(4, ge=0, le=64, description="Thorough: restarts from perturbed guesses.")
    restart_translation: float = Field(
        10.0, gt=0, description="Thorough: restart perturbation (resolutions) ..."
    )
    restart_rotation_deg: float = Field(15.0, gt=0, le=180, description="... and degrees.")


class GlobalOptions(_Strict):
    """Global alignment (``init="global"``, or a search window about a guess): how hypotheses are
    found, how many are refined, and when the answer is ambiguous.

    The defaults come from the global-alignment studies (``registration/resources/studies/
    global_2d.yaml``, ``global_3d.yaml``; figures in the README).
    """

    method: GlobalMethodName = Field(
        "auto", description="Who proposes hypotheses: auto (correlative in 2D, tls in 3D) or a global method's name."
    )
    hypotheses: int = Field(8, ge=1, le=50, description="Hypotheses refined by ICP and verified, best first.")
    min_relative_score: float = Field(
        0.75, gt=0, le=1, description="Hypotheses scoring below this share of the best one's score are not refined ..."
    )
    retry_relative_score: float | None = Field(
        0.6, gt=0, le=1,
        description="... unless no refined one passes verification: then those down to this share are refined "
                    "too (None: no second pass).",
    )
    ambiguity: float = Field(
        0.8, gt=0, le=1,
        description="Ambiguous when a distinct refined hypothesis whose verification signals pass reaches this "
                    "share of the best's evidence (tight fitness minus the share in free space).",
    )
    separation: float = Field(
        10.0, gt=0, description="Hypotheses farther apart than this (resolutions) ..."
    )
    separation_deg: float = Field(10.0, gt=0, le=180, description="... or this (degrees) are distinct.")
    slide_probes: float | None = Field(
        None, ge=0,
        description="Register again from the result shifted this far (resolutions) both ways along its weakest "
                    "translation: a probe that settles elsewhere as well makes it ambiguous (0: off; None: 6 in "
                    "2D, where the studies measured fewer false accepts, 0 in 3D, where they measured no gain).",
    )
    ambiguity_separation: float = Field(
        3.0, gt=0,
        description="A refined alternative this far (resolutions) or separation_deg from the result is a rival "
                    "for the ambiguity test.",
    )
    feature_points: int = Field(
        3000, ge=100, le=200000,
        description="3D: the feature voxel is chosen so the target keeps about this many points.",
    )
    feature_voxel: float | None = Field(None, gt=0, description="3D: a fixed feature voxel (m) instead.")
    noise_bound: float = Field(
        1.5, gt=0, description="3D: largest residual of a right feature match (feature voxels)."
    )
    ransac_iterations: int = Field(100000, ge=1, description="3D ransac: iteration cap ...")
    ransac_confidence: float = Field(0.999, gt=0, lt=1, description="... and its confidence.")
    resolution: float | None = Field(
        None, gt=0, description="2D correlative: grid cell (m); None: the target's median point spacing."
    )


class ICPConfig(_Strict):
    """Every option of a registration. ``registration variants`` prints this table."""

    variant: VariantName = Field("point_to_line", description="Error metric minimised.")
    backend: BackendName = Field(
        "native",
        description="Who runs the iterations: our loop, Open3D (legacy or tensor), or small_gicp (same Result).",
    )
    # --- prepare (shared by every backend)
    voxel_size: float | list[float] | Literal["auto"] | None = Field(
        "auto", description="Voxel downsampling (m); a list (coarse to fine) is a coarse-to-fine pyramid; None keeps "
                            "every point in one level; auto: a pyramid from the scene profile (3D)."
    )
    voxel_points: int | None = Field(
        None, ge=100,
        description="voxel_size auto: the finest level keeps about this many points (None: every point up to "
                    "150,000).",
    )
    max_range: float | None = Field(None, gt=0, description="Drop points farther than this from the sensor (m).")
    min_range: float = Field(0.0, ge=0, description="Drop points closer than this to the sensor (m).")
    remove_outliers: bool = Field(False, description="Statistical outlier removal (Open3D) before registering.")
    outlier_neighbors: int = Field(20, ge=2, le=200, description="Neighbours for statistical outlier removal.")
    outlier_std_ratio: float = Field(2.0, gt=0, description="Std-dev multiple beyond which a point is an outlier.")
    threads: int | None = Field(None, ge=1, le=256, description=(
        "Threads for the compiled core, the kd-tree and the backends (None: all cores where the work is "
        "large enough to pay)."))
    # --- associate
    correspondence: Literal["kdtree", "projective"] = Field(
        "kdtree", description="Nearest neighbour by kd-tree, or projective matching (ordered 2D scans; 3D range image)."
    )
    projective_window: int = Field(
        4, ge=0, le=100, description="Projective matching: beams searched either side of the projected beam."
    )
    projective_rows: int = Field(64, ge=1, le=4096, description="3D projective: range-image rows (beams).")
    projective_cols: int = Field(1024, ge=8, le=65536, description="3D projective: range-image azimuth bins.")
    projective_row_window: int = Field(1, ge=0, le=32, description="3D projective: rows searched either side.")
    max_correspondence_distance: float | Literal["auto"] | None = Field(
        "auto", description="Distance gate (m) of the finest level: pairs farther apart are rejected. None: no gate; "
                            "auto: from the scene and the guess's uncertainty."
    )
    gate_voxels: float | None = Field(
        None, gt=0,
        description="Auto gates: a voxel level's gate in voxels after the first level (None: 4; scene.distances).",
    )
    init_uncertainty: list[float | None] | None = Field(
        None, min_length=2, max_length=2,
        description="[metres, degrees]: how far the initial guess may be from the truth; it sets the first level's "
                    "gate and how coarse an auto pyramid starts. None (or either as null): from the scene "
                    "(0.1 x its lever arm; 15 degrees for a single-viewpoint scan, 30 otherwise).",
    )
    mutual: bool = Field(False, description="Keep only reciprocal nearest neighbours.")
    normal_gate_deg: float | None = Field(
        None, gt=0, le=90, description="Reject pairs whose normals differ by more than this (degrees)."
    )
    trim_ratio: float | Literal["auto"] = Field(
        1.0, description="Trimmed ICP: keep this share of the gated pairs with smallest distance; auto: the share "
                         "their distances say overlaps (fractional RMSD, weighting.trimming.auto_ratio)."
    )
    # --- weight
    kernel: KernelName = Field("none", description="IRLS robust kernel.")
    kernel_scale: float | None = Field(
        None, gt=0, description="Fixed kernel scale (residual units); None re-estimates it by MAD each iteration."
    )
    kernel_scale_min: float | None = Field(
        None, ge=0,
        description="Floor of the MAD kernel scale (residual units). None: the measured noise of the clouds.",
    )
    kernel_scale_anneal: bool | None = Field(
        None,
        description="Anneal the floor from the first level's voxel size down to kernel_scale_min. None: unless "
                    "kernel_scale_min is given.",
    )
    vgicp_resolution: float | Literal["auto"] | None = Field(
        None,
        description="small_gicp backend, gicp: register to a Gaussian voxel map of this cell size (m), VGICP; "
                    "auto: the gate's voxels (4 finest voxels, scene.distances).",
    )
    # --- solve
    tikhonov: float = Field(
        0.0, ge=0, description="Tikhonov term lambda*||xi||^2 on the motion xi away from the initial guess."
    )
    remap_degenerate: bool = Field(
        True,
        description="Take no step along directions the data (and prior) do not constrain, as judged by "
                    "degeneracy_threshold (solution remapping, Zhang et al. 2016). Our loop only.",
    )
    normals: Literal["auto", "scan", "pca"] = Field(
        "auto", description="Target normals: from scan neighbours, from a PCA of k neighbours, or auto."
    )
    normal_k: int | None = Field(
        None, ge=3, le=100,
        description="Neighbours for normals and GICP covariances (None: 7; 15 for a cloud whose neighbourhoods "
                    "lie along scan rings, not voxelised).",
    )
    normal_max_gap: float | None = Field(
        None, gt=0,
        description="2D scan normals: consecutive returns farther apart than this are not joined (m). None: from "
                    "the scene.",
    )
    min_linearity: float = Field(
        0.0, ge=0, le=1, description="Drop target points whose PCA neighbourhood is less line/plane-like."
    )
    # --- check
    max_iterations: int = Field(50, ge=1, le=10000, description="Iteration cap (per pyramid level).")
    translation_tolerance: float | None = Field(
        None, ge=0, description="Stop when the step is below this (m) ... (None: a hundredth of the point spacing)")
    rotation_tolerance: float = Field(1e-4, ge=0, description="... and below this (rad).")
    cost_tolerance: float = Field(
        1e-8, ge=0, description="Stop when the relative change of the cost is below this."
    )
    pyramid: list[PyramidLevel] | None = Field(
        None, description="Coarse-to-fine levels, coarsest first; the full-resolution run follows."
    )
    # --- inspect
    degeneracy_threshold: float = Field(
        1e-2, gt=0, lt=1, description="Relative (scaled) eigenvalue under which a direction counts as degenerate."
    )
    quality: QualityGates = Field(default_factory=QualityGates)
    verify: VerifyOptions = Field(default_factory=VerifyOptions)
    global_alignment: GlobalOptions = Field(default_factory=GlobalOptions)

    @model_validator(mode="after")
    def _check(self) -> ICPConfig:
        if self.vgicp_resolution is not None and (self.backend != "small_gicp" or self.variant != "gicp"):
            raise ValueError("vgicp_resolution needs variant 'gicp' with backend 'small_gicp'")
        vg = self.vgicp_resolution
        if isinstance(vg, float) and not (math.isfinite(vg) and vg > 0):
            raise ValueError("vgicp_resolution must be > 0 (or auto)")
        if self.kernel == "none" and self.kernel_scale is not None:
            raise ValueError("kernel_scale is set but kernel is 'none'")
        if isinstance(self.voxel_size, list):
            if not self.voxel_size or not all(math.isfinite(v) and v > 0 for v in self.voxel_size):
                raise ValueError("voxel_size: a list of positive sizes, coarse to fine")
            if self.pyramid:
                raise ValueError("give either a voxel_size list or a pyramid, not both")
        elif isinstance(self.voxel_size, float) and not (math.isfinite(self.voxel_size) and self.voxel_size > 0):
            raise ValueError("voxel_size must be > 0")
        tr = self.trim_ratio
        if isinstance(tr, float) and not (0.0 < tr <= 1.0):
            raise ValueError("trim_ratio must be in (0, 1] or auto")
        gate = self.max_correspondence_distance
        if isinstance(gate, float) and not (math.isfinite(gate) and gate > 0):
            raise ValueError("max_correspondence_distance must be > 0 (None: no gate; auto: from the scene)")
        if self.init_uncertainty is not None and not all(v is None or (math.isfinite(v) and v > 0)
                                                         for v in self.init_uncertainty):
            raise ValueError("init_uncertainty: [metres, degrees], each > 0 or null (from the scene)")
        return self


def recommended_defaults(backend: str, variant: str) -> Mapping[str, Any]:
    """The options a user who names only ``variant`` gets on ``backend``.

    The backend's own recommendation for the variant (``Backend.defaults``: libraries lack some of
    our layers, so theirs differ), else the variant's (``Variant.defaults``); nothing for names that
    are not registered (the schema then reports them).
    """
    if backend in BACKENDS:
        own = BACKENDS.get(backend).defaults(variant)
        if own is not None:
            return own
    if variant in VARIANTS:
        return VARIANTS.get(variant).defaults
    return {}
