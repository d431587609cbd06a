"""The configuration schema: one pydantic model, the single source of truth for every option.

Unknown keys are errors (``extra="forbid"``) and every number has its valid range, so a typo in a
YAML preset fails with the key's path instead of being silently ignored.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

Variant = Literal["point_to_point", "point_to_line", "point_to_plane", "gicp"]
Kernel = Literal["none", "huber", "cauchy", "geman_mcclure", "tukey", "welsch"]

VARIANTS: tuple[str, ...] = ("point_to_point", "point_to_line", "point_to_plane", "gicp")
KERNELS: tuple[str, ...] = ("none", "huber", "cauchy", "geman_mcclure", "tukey", "welsch")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


Backend = Literal["native", "open3d", "open3d_tensor", "small_gicp"]
BACKENDS: tuple[str, ...] = ("native", "open3d", "open3d_tensor", "small_gicp")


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


class ICPConfig(_Strict):
    """Every option of a registration. ``registration variants`` prints this table."""

    variant: Variant = Field("point_to_line", description="Error metric minimised.")
    backend: Backend = Field(
        "native",
        description="Who runs the iterations: our loop, Open3D (legacy or tensor), or small_gicp (same Result).",
    )
    # --- prepare (shared by every backend)
    voxel_size: float | list[float] | None = Field(
        None, description="Voxel downsampling (m); a list (coarse to fine) is a coarse-to-fine pyramid."
    )
    max_range: float | None = Field(None, gt=0, description="Drop points farther than this from the sensor (m).")
    min_range: float = Field(0.0, ge=0, description="Drop points closer than this to the sensor (m).")
    remove_outliers: bool = Field(False, description="Statistical outlier removal (Open3D) before registering.")
    outlier_neighbors: int = Field(20, ge=2, le=200, description="Neighbours for statistical outlier removal.")
    outlier_std_ratio: float = Field(2.0, gt=0, description="Std-dev multiple beyond which a point is an outlier.")
    threads: int | None = Field(None, ge=1, le=256, description="Threads for the kd-tree and backends (None: all).")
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
    max_correspondence_distance: float | None = Field(
        0.5, gt=0, description="Distance gate (m): pairs farther apart are rejected. None: no gate."
    )
    mutual: bool = Field(False, description="Keep only reciprocal nearest neighbours.")
    normal_gate_deg: float | None = Field(
        None, gt=0, le=90, description="Reject pairs whose normals differ by more than this (degrees)."
    )
    trim_ratio: float = Field(
        1.0, gt=0, le=1, description="Trimmed ICP: keep this share of the gated pairs with smallest distance."
    )
    # --- weight
    kernel: Kernel = Field("none", description="IRLS robust kernel.")
    kernel_scale: float | None = Field(
        None, gt=0, description="Fixed kernel scale (residual units); None re-estimates it by MAD each iteration."
    )
    kernel_scale_min: float | None = Field(
        None, ge=0,
        description="Floor of the MAD kernel scale (residual units). None: 5 mm, annealed from the voxel size.",
    )
    vgicp_resolution: float | None = Field(
        None, gt=0,
        description="small_gicp backend, gicp: register to a Gaussian voxel map of this cell size (m), VGICP.",
    )
    # --- solve
    tikhonov: float = Field(
        0.0, ge=0, description="Tikhonov term lambda*||xi||^2 on the motion xi away from the initial guess."
    )
    normals: Literal["auto", "scan", "pca"] = Field(
        "auto", description="Target normals: from scan neighbours, from a PCA of k neighbours, or auto."
    )
    normal_k: int | None = Field(
        None, ge=3, le=100,
        description="Neighbours for normals and GICP covariances (None: 7; 15 for raw, not voxelised, 3D).",
    )
    min_linearity: float = Field(
        0.0, ge=0, le=1, description="Drop target points whose PCA neighbourhood is less line/plane-like."
    )
    # --- check
    max_iterations: int = Field(50, ge=1, le=10000, description="Iteration cap (per pyramid level).")
    translation_tolerance: float = Field(1e-4, ge=0, description="Stop when the step is below this (m) ...")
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

    @model_validator(mode="after")
    def _check(self) -> ICPConfig:
        if self.vgicp_resolution is not None and (self.backend != "small_gicp" or self.variant != "gicp"):
            raise ValueError("vgicp_resolution needs variant 'gicp' with backend 'small_gicp'")
        if self.kernel == "none" and self.kernel_scale is not None:
            raise ValueError("kernel_scale is set but kernel is 'none'")
        if isinstance(self.voxel_size, list):
            if not self.voxel_size or any(v <= 0 for v in self.voxel_size):
                raise ValueError("voxel_size: a list of positive sizes, coarse to fine")
            if self.pyramid:
                raise ValueError("give either a voxel_size list or a pyramid, not both")
        elif self.voxel_size is not None and self.voxel_size <= 0:
            raise ValueError("voxel_size must be > 0")
        return self


def neighbours(cfg: ICPConfig, dim: int, voxelised: bool) -> int:
    """The neighbourhood size for normals / covariances: ``cfg.normal_k``, else 7, or 15 for a raw
    (not voxel-downsampled) 3D cloud.

    Raw 3D scans need more: on a spinning LiDAR at full resolution the 7 nearest neighbours of a
    point lie on its own scan ring (a line), whose PCA normal is arbitrary; with 7, point-to-plane
    on the full-resolution lidar pair stopped 0.50 m off, with 10 it ends 1.4 cm off, with 15
    0.5 cm. After voxel downsampling (0.25 m) 7 neighbours are better: 15 span so large an area
    that normals blur (single-level GICP from the identity then fails on that pair).
    """
    if cfg.normal_k is not None:
        return cfg.normal_k
    return 15 if (dim == 3 and not voxelised) else 7


def kernel_scale_floor(cfg: ICPConfig, voxel: float | None) -> tuple[float, float]:
    """Floors of the MAD kernel scale at a level with voxels of ``voxel`` (m; None: not voxelised).

    Returns ``(start, end)``: the loop's first level anneals its floor from ``start`` to ``end``,
    halving it every iteration (graduated robustness, as in graduated non-convexity, Yang et al.
    2020, "GNC for robust spatial perception"); later levels, and the diagnostics, use ``end``.
    ``end`` is ``cfg.kernel_scale_min`` (default 5 mm); ``start`` is the voxel size when that is
    larger and ``kernel_scale_min`` was not set (else ``end``: no annealing).

    Why: far from the solution the MAD of the many pairs that already fit (the ground) sets a
    scale of millimetres, and IRLS then treats every wall still a metre from its place as an
    outlier and crawls (weights ~ c / |r|, an L1 regime); residuals below the sampling resolution
    are no evidence of an outlier. Measured with point-to-plane, trimming 0.9 and Huber at 0.25 m
    voxels on the simulated 64-beam pair (1.0 m / 2 deg initial error): a fixed 5 mm floor took
    17 iterations (0.4 mm error); a fixed floor of voxel / 5 took 8 but ended less accurate (1.7 mm
    there, 0.052 deg against 0.030 on the 32-beam test pair); annealing from voxel / 5 took 11,
    from voxel / 2 10, from the voxel size 7, from twice or four times the voxel 9 and 10, all at
    0.4 mm. On the real lidar pair: 7 iterations against 8, the same pose to 0.1 mm.
    """
    end = 0.005 if cfg.kernel_scale_min is None else cfg.kernel_scale_min
    if cfg.kernel_scale_min is not None or voxel is None:
        return end, end
    return max(end, float(voxel)), end


# The recommended configuration of each variant: what a user who names only the variant gets.
# Measured on the ACES relations (2D) and documented in the README.
# Backends run only what their library offers (no trimming; Open3D has kernels for
# point-to-plane only, small_gicp none), so their recommended defaults differ.
BACKEND_DEFAULTS: dict[str, dict[str, dict]] = {
    "open3d": {
        "point_to_point": {"kernel": "none", "max_correspondence_distance": 0.5},
        "point_to_plane": {"kernel": "huber", "max_correspondence_distance": 1.0},
        "gicp": {"kernel": "none", "max_correspondence_distance": 1.0},
    },
    # the tensor pipeline has the legacy one's kernels (and Welsch) but no GICP: the backend refuses it.
    # multi_scale_icp keeps one kernel for the whole pyramid: its MAD scale is estimated once, at the
    # initial pose, and capped at finest voxel / 5 (see open3d_tensor_backend); on the lidar pair's
    # pyramid from two sets of 12 guesses (0.5 m / 10 deg) 12/12 and 12/12 within 5 cm / 0.5 deg
    # (no kernel: 11/12 and 12/12).
    "open3d_tensor": {
        "point_to_point": {"kernel": "none", "max_correspondence_distance": 0.5},
        "point_to_plane": {"kernel": "huber", "max_correspondence_distance": 1.0},
    },
    # small_gicp has no robust kernel, so the gate is its only outlier rejection. point_to_plane
    # on the lidar pair's pyramid (1 / 0.5 / 0.25 m) from 12 guesses of 0.5 m / 10 deg: a 1 m gate
    # ends all 12 at the least-squares optimum 0.9 deg off, 0.5 m all 12 within 1.5 cm / 0.25 deg.
    "small_gicp": {
        "point_to_point": {"kernel": "none", "max_correspondence_distance": 0.5},
        "point_to_plane": {"kernel": "none", "max_correspondence_distance": 0.5},
        "gicp": {"kernel": "none", "max_correspondence_distance": 1.0},
    },
}

VARIANT_DEFAULTS: dict[str, dict] = {
    "point_to_point": {"kernel": "huber", "trim_ratio": 0.9, "max_correspondence_distance": 0.5},
    # Cauchy with a MAD scale: 0.030 m / 0.32 deg mean on ACES, vs 0.031 m / 0.33 deg for Huber
    "point_to_line": {"kernel": "cauchy", "max_correspondence_distance": 0.5},
    "point_to_plane": {"kernel": "huber", "max_correspondence_distance": 1.0},
    "gicp": {"kernel": "none", "max_correspondence_distance": 1.0},
}
