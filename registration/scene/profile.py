"""The scene profile: a cloud's scale, measured once from its own sampling.

Every length a registration needs (voxels, gates, tolerances, the verification's resolution) has a
natural unit in the data: the distance between neighbouring points, the size of the scene, the
noise of its surfaces. ``measure`` takes them from an even sample of the cloud (``SAMPLE`` points;
the nearest neighbours are searched among *all* points):

* **spacing**: the distance of each sampled point to its nearest other point (median and 90th
  percentile);
* **extent** and **radius**: the bounding box's sides and the RMS distance from the centroid;
* **range growth**: the slope ``b`` of ``log spacing`` on ``log range`` (range: the distance from
  the frame's origin). A single-viewpoint scan samples at a fixed angular step, so its spacing grows
  with range (``b`` near 1: a spinning LiDAR, a 2D laser, a depth camera); a fused fragment, a
  voxelised map or an object scan not expressed in its scanner's frame do not (``b`` near 0).
  ``gap_at(range)`` is the fitted local 90th-percentile spacing (the sampling's gaps);
* **noise**: the median RMS distance of a point's neighbourhood to its best-fitting plane (3D, over
  ``NOISE_K`` neighbours, among surface-like neighbourhoods only: on a raw LiDAR scan the nearest
  points lie along one scan ring, whose "plane" is undefined) or line (2D, ``NOISE_K_2D``): sensor
  noise plus the surface's roughness at the sampling scale (Hoppe et al., SIGGRAPH 1992, for the
  local plane fit);
* **line share**: the share of sampled points whose 7 nearest neighbours lie along a line rather than
  on a surface (3D): the signature of scan rings, which need wider neighbourhoods for normals;
* **self-occlusion** and **viewpoint**: seen from the frame's origin, the share of sampled points
  that lie more than ``OCCLUSION_MARGIN`` spacings behind another point of the same cloud in their
  direction. A single-viewpoint scan sees every one of its points from its origin (about 0); a
  fusion of several viewpoints, or an object scan whose frame's origin is not its scanner's, has
  points hidden from the origin (measured: 1-1.5 % on single LiDAR scans, voxelised or not, and 0 on
  2D laser scans; 2-15 % on fused scans and the Stanford bunny scans). The origin is a plausible
  sensor origin (``viewpoint``) when at most ``VIEWPOINT_MAX_OCCLUSION`` of the points are hidden,
  or when the cloud is an ordered 2D scan (its reader knows);
* **ordering**: ``beams`` (an ordered 2D scan), ``rings`` (a 3D scan with a ``ring`` attribute) or
  ``none``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

from .. import compiled
from ..types import Cloud

if TYPE_CHECKING:
    from ..correspondences.kdtree import KDTreeMatcher

__all__ = ["NOISE_K", "NOISE_K_2D", "OCCLUSION_MARGIN", "SAMPLE", "SceneProfile", "VIEWPOINT_MAX_OCCLUSION",
           "measure"]

#: points the statistics are taken over (an even stride through the cloud)
SAMPLE = 512
#: neighbours of the local plane fit that measures the noise (3D) ...
NOISE_K = 15
#: ... and of the local line fit (2D)
NOISE_K_2D = 7
#: the range fit takes about this many of the sampled points
FIT_SAMPLE = 128
#: neighbours whose shape says "line" (scan rings) or "surface"
SHAPE_K = 7
#: a neighbourhood is surface-like when its middle covariance eigenvalue is at least this share of the largest
SURFACE_RATIO = 0.1
#: points the self-occlusion test takes (an even stride)
OCCLUSION_SAMPLE = 2048
#: a point is hidden when it lies this many of its own spacings behind the nearest point in its direction
OCCLUSION_MARGIN = 3.0
#: the frame's origin is a plausible sensor origin when at most this share of the points is hidden from it
VIEWPOINT_MAX_OCCLUSION = 0.02


@dataclass(frozen=True)
class SceneProfile:
    """What one cloud's sampling says about its scale. Lengths in metres, in the cloud's own frame.

    Attributes
    ----------
    n_points : int
        Points measured (the cleaned cloud: no NaN, no "no return" zeros, cropped).
    dim : int
        2 or 3.
    spacing, spacing_p90 : float
        Median and 90th percentile of the distance from a point to its nearest other point.
    extent : tuple of float
        Side lengths of the axis-aligned bounding box.
    radius : float
        RMS distance of the points from their centroid.
    range_median, range_p90 : float
        Median and 90th percentile of the points' distances from the frame's origin.
    angular_spacing : float
        Median of spacing / range (rad): the angular step of a single-viewpoint scan.
    range_growth : float
        Slope ``b`` of the least-squares fit ``log spacing = a + b log range`` over the sample
        (about 1 for a single-viewpoint scan, about 0 for uniform sampling).
    noise : float
        Median RMS residual of local plane (3D) or line (2D) fits.
    line_share : float
        Share of sampled points whose 7 nearest neighbours are line-like (3D; 0 in 2D).
    self_occlusion : float
        Share of sampled points hidden from the frame's origin behind another point of the cloud
        (0 for an ordered 2D scan, not measured).
    viewpoint : bool
        The frame's origin is a plausible sensor origin: a single-viewpoint scan.
    ordering : str
        ``beams``, ``rings`` or ``none``.
    sample : int
        Points the statistics were taken over.
    """

    n_points: int
    dim: int
    spacing: float
    spacing_p90: float
    extent: tuple[float, ...]
    radius: float
    range_median: float
    range_p90: float
    angular_spacing: float
    range_growth: float
    noise: float
    line_share: float
    self_occlusion: float
    viewpoint: bool
    ordering: str
    sample: int

    @property
    def growth(self) -> float:
        """The range growth the spacing model uses: ``range_growth`` clipped to [0, 1.5] for a
        single-viewpoint cloud (``viewpoint``), 0 otherwise (ranges from an origin that is not the
        sensor's say nothing about the sampling)."""
        return min(max(self.range_growth, 0.0), 1.5) if self.viewpoint and self.range_median > 0 else 0.0

    @property
    def anisotropy(self) -> float:
        """How much wider than its median spacing the sampling's gaps are where its nearest
        neighbours lie along lines (scan rings: ``line_share`` above one half): ``spacing_p90 /
        spacing`` (the median spacing is the spacing along a ring, the 90th percentile that across
        rings); 1 elsewhere (an even sampling, a voxelised cloud, a 2D scan)."""
        if self.line_share > 0.5 and self.spacing > 0:
            return max(self.spacing_p90 / self.spacing, 1.0)
        return 1.0

    def gap_at(self, rng: np.ndarray | float) -> np.ndarray | float:
        """The sampling's local length (m) at ``rng`` metres from the frame's origin: the median
        spacing grown with range, times the ring gaps, ``spacing * anisotropy * (rng / range_median)
        ** growth``."""
        b, s = self.growth, self.spacing * self.anisotropy
        if b == 0.0:
            return np.full_like(np.asarray(rng, dtype=float), s) if np.ndim(rng) else s
        return s * (np.asarray(rng, dtype=float) / self.range_median) ** b

    def to_dict(self) -> dict:
        """JSON-ready fields."""
        out = asdict(self)
        out["extent"] = list(self.extent)
        return out

    def describe(self) -> str:
        """One line for ``registration align -v``."""
        ext = " x ".join(f"{e:.3g}" for e in self.extent)
        view = ("single viewpoint at the frame origin" if self.viewpoint
                else "no single viewpoint at the frame origin")
        return (f"{self.n_points} points, spacing {self.spacing:.3g} m (p90 {self.spacing_p90:.3g}), extent {ext} m, "
                f"radius {self.radius:.3g} m, noise {self.noise:.2g} m, spacing ~ range^{self.range_growth:.2f}, "
                f"{100 * self.self_occlusion:.1f} % hidden from the origin: {view}; ordering {self.ordering}")


def _sample(n: int, m: int = SAMPLE) -> np.ndarray:
    """At most ``m`` indices out of ``n``, an even stride (``np.linspace``, truncated)."""
    if n <= m:
        return np.arange(n)
    return np.linspace(0, n - 1, m).astype(np.int64)


def _knn(points: np.ndarray, query: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(indices (S, k), distances (S, k)) of the k nearest points, the query point itself first."""
    k = min(k, points.shape[0])
    from scipy.spatial import cKDTree  # here, not at import: only the numpy path uses it

    dist, idx = cKDTree(points).query(query, k=k)
    return idx.reshape(len(query), k), dist.reshape(len(query), k)


def _eigenvalues(points: np.ndarray, nbr: np.ndarray) -> np.ndarray:
    """Ascending eigenvalues of each neighbourhood's covariance, (S, d)."""
    P = points[nbr]
    P = P - P.mean(axis=1, keepdims=True)
    C = np.einsum("ski,skj->sij", P, P) / nbr.shape[1]
    if points.shape[1] == 2:  # the closed form of the 2x2 symmetric eigenproblem, as the compiled core's
        half, b = 0.5 * (C[:, 0, 0] - C[:, 1, 1]), C[:, 0, 1]
        r, mid = np.sqrt(half * half + b * b), 0.5 * (C[:, 0, 0] + C[:, 1, 1])
        return np.column_stack([mid - r, mid + r])
    return np.linalg.eigvalsh(C)


def _noise_and_lines(points: np.ndarray, nbr: np.ndarray) -> tuple[float, float]:
    """The median local-fit residual (m) and the share of line-like neighbourhoods (see the module)."""
    d = points.shape[1]
    k = min(NOISE_K if d == 3 else NOISE_K_2D, nbr.shape[1])
    ev = np.maximum(_eigenvalues(points, nbr[:, :k]), 0.0)
    resid = np.sqrt(ev[:, 0])
    if d == 2:
        return float(np.median(resid)), 0.0
    surface = ev[:, 1] >= SURFACE_RATIO * ev[:, 2]
    noise = float(np.median(resid[surface] if surface.mean() >= 0.1 else resid))
    shape = np.maximum(_eigenvalues(points, nbr[:, :min(SHAPE_K + 1, nbr.shape[1])]), 0.0)
    lines = float(np.mean(shape[:, 1] < SURFACE_RATIO * shape[:, 2]))
    return noise, lines


def _range_fit(spacing: np.ndarray, rng: np.ndarray) -> float:
    """Slope of ``log spacing`` on ``log range`` over every ``len // FIT_SAMPLE``-th sampled point (0
    when it cannot be fitted)."""
    every = max(1, len(spacing) // FIT_SAMPLE)
    spacing, rng = spacing[::every], rng[::every]
    ok = (spacing > 0) & (rng > 0) & np.isfinite(spacing)
    if ok.sum() < 10:
        return 0.0
    x, y = np.log(rng[ok]), np.log(spacing[ok])
    x = x - x.mean()
    sxx = float(x @ x)
    return 0.0 if sxx <= 1e-12 else float(x @ (y - y.mean()) / sxx)


def _direction_cells(points: np.ndarray, step: float) -> np.ndarray:
    """(n,) int64 direction cell of each point seen from the origin, on the cube map: the face of
    the largest |coordinate| (the first on ties), the other coordinates divided by it binned by
    ``step`` on [-1, 1] (cells of about ``step`` rad at a face's centre; a gnomonic projection
    needs no trigonometry)."""
    a = np.abs(points)
    m = np.argmax(a, axis=1)
    rows = np.arange(len(points))
    big = a[rows, m]
    big = np.where(big > 0.0, big, 1.0)  # a point at the origin itself: any cell
    key = 2 * m + (points[rows, m] < 0)
    nu = int(math.ceil(2.0 / step))
    for j in range(points.shape[1] - 1):
        # the j-th coordinate other than the face's axis
        col = np.where(m <= j, j + 1, j)
        i = np.floor((points[rows, col] / big + 1.0) / step).astype(np.int64)
        key = key * nu + np.clip(i, 0, nu - 1)
    return key


def _self_occlusion(points: np.ndarray, idx: np.ndarray, spacing: np.ndarray, tree_points: np.ndarray) -> float:
    """Share of an even sample of ``OCCLUSION_SAMPLE`` points hidden from the origin behind another
    point of the cloud (``points``: relative to the origin; ``tree_points``: the same points in the
    tree's coordinates).

    Directions are binned (``_direction_cells``) at the 10th percentile of the profile sample's
    (``idx``, ``spacing``) angular spacing -- fine enough that a surface seen at a grazing angle
    rarely puts two of its points in one cell, coarse enough that a nearer surface covers the
    cells behind it; a point is hidden when the nearest point of its cell is more than
    ``OCCLUSION_MARGIN`` of its own spacings (its nearest other point) in front of it.
    """
    rng_s = np.sqrt(np.einsum("ij,ij->i", points[idx], points[idx]))
    ang = spacing / np.maximum(rng_s, 1e-300)
    ok = np.isfinite(ang) & (ang > 0)
    if ok.sum() < 10:
        return 0.0
    step = min(max(float(np.quantile(ang[ok], 0.1)), math.radians(0.01)), math.radians(5.0))
    oi = _sample(len(points), OCCLUSION_SAMPLE)
    _, dist = _knn(tree_points, tree_points[oi], 2)
    own = dist[:, 1]
    key = _direction_cells(points, step)
    rng = np.sqrt(np.einsum("ij,ij->i", points, points))
    cells, inv = np.unique(key, return_inverse=True)
    nearest = np.full(cells.size, np.inf)
    np.minimum.at(nearest, inv, rng)
    r_o = rng[oi]
    good = np.isfinite(own / np.maximum(r_o, 1e-300)) & (own > 0)
    hidden = r_o > nearest[inv[oi]] + OCCLUSION_MARGIN * own
    return float(np.mean(hidden[good])) if good.any() else 0.0


def _ordering(cloud: Cloud) -> str:
    if cloud.ordered and cloud.dim == 2:
        return "beams"
    if cloud.attributes is not None and "ring" in cloud.attributes:
        return "rings"
    return "none"


_FIELDS = ("spacing", "spacing_p90", "extent", "radius", "range_median", "range_p90", "angular_spacing",
           "range_growth", "noise", "line_share", "self_occlusion", "sample")


def measure(cloud: Cloud, ordering: str | None = None, origin: np.ndarray | None = None,
            tree: KDTreeMatcher | None = None) -> SceneProfile:
    """The profile of a cleaned cloud (no NaN/inf rows, no exact zeros).

    The compiled core computes it in one call (``_core.scene_profile``, src/core/scene.cpp) on the
    kd-tree the registration uses for the cloud anyway; the numpy code here is the reference
    (``REGISTRATION_PURE_PYTHON=1``). An ordered 2D scan (``ordering`` ``beams``) needs no tree: a
    point's neighbours are its consecutive returns (``_beam_neighbours``).

    Parameters
    ----------
    cloud : Cloud
        At least 2 points.
    ordering : str, optional
        The cloud's ordering when its attributes are gone (``rings``); default: read from the cloud.
    origin : (d,) array, optional
        The cloud's own frame's origin in the coordinates of ``cloud.points`` (the candidate sensor
        origin: ranges and directions are taken from it); default zeros (the points are in their
        own frame).
    tree : KDTreeMatcher, optional
        A kd-tree of exactly ``cloud.points`` (reused; built here when needed and not given).

    Returns
    -------
    SceneProfile
    """
    pts = cloud.points
    n, d = pts.shape
    ordering = ordering or _ordering(cloud)
    beams = ordering == "beams"
    o = np.zeros(d) if origin is None else origin
    core = compiled.core()
    fn = None if core is None else getattr(core, "scene_profile", None)  # (a CORE_PARTS build may lack it)
    if fn is not None and n >= 2:
        ctree = None
        if not beams:
            if tree is None or tree.core is None:
                from ..correspondences.kdtree import KDTreeMatcher

                tree = KDTreeMatcher(pts)
            ctree = tree.core
        st = fn(compiled.c_array(pts), compiled.c_array(o), ctree, SAMPLE, NOISE_K, NOISE_K_2D, SHAPE_K, SURFACE_RATIO,
                OCCLUSION_MARGIN, beams, OCCLUSION_SAMPLE)
    else:
        st = _statistics(pts, beams, o)
    occlusion = st[10]
    return SceneProfile(n, d, st[0], st[1], st[2], st[3], st[4], st[5], st[6], st[7], st[8], st[9], occlusion,
                        bool(beams or occlusion <= VIEWPOINT_MAX_OCCLUSION), ordering, st[11])


def _beam_neighbours(pts: np.ndarray, idx: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """An ordered scan's neighbourhoods: for sampled point i the k consecutive returns
    ``[i - k // 2, i - k // 2 + k)`` shifted inside the scan, in scan order (indices (S, k)), and
    its spacing, the distance to the nearest other return of that window ((S,))."""
    n = len(pts)
    k = min(k, n)
    lo = np.minimum(np.maximum(idx - k // 2, 0), n - k)
    nbr = lo[:, None] + np.arange(k)
    d2 = np.sum((pts[nbr] - pts[idx][:, None, :]) ** 2, axis=2)
    d2[nbr == idx[:, None]] = np.inf
    return nbr, np.sqrt(d2.min(axis=1))


def _statistics(pts: np.ndarray, beams: bool, origin: np.ndarray) -> tuple:
    """The numpy reference of ``_core.scene_profile``: the profile's statistics, in ``_FIELDS`` order."""
    n, d = pts.shape
    idx = _sample(n)
    if beams:
        nbr, spacing = _beam_neighbours(pts, idx, NOISE_K_2D)
    else:
        nbr, dist = _knn(pts, pts[idx], (NOISE_K if d == 3 else NOISE_K_2D) + 1)
        spacing = dist[:, 1] if dist.shape[1] > 1 else np.zeros(len(idx))
    noise, lines = _noise_and_lines(pts, nbr)
    cols = [pts[:, a] for a in range(d)]  # per-column reductions: faster than min(axis=0) on tall arrays
    stride = pts[:: max(1, n // 4096)]
    rel = pts - origin
    q = rel[idx]
    rng = np.sqrt(np.einsum("ij,ij->i", q, q))
    with np.errstate(divide="ignore", invalid="ignore"):
        ang = spacing / rng
    ang = ang[np.isfinite(ang)]
    return (float(np.median(spacing)), float(np.quantile(spacing, 0.9)), tuple(float(c.max() - c.min()) for c in cols),
            float(np.sqrt(np.mean(np.sum((stride - stride.mean(axis=0)) ** 2, axis=1)))), float(np.median(rng)),
            float(np.quantile(rng, 0.9)), float(np.median(ang)) if ang.size else 0.0, _range_fit(spacing, rng), noise,
            lines, 0.0 if beams else _self_occlusion(rel, idx, spacing, pts), int(len(idx)))
