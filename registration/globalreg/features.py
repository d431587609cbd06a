"""3D local features for global alignment: a voxel level from the scene's scale, FPFH, mutual matches.

FPFH (Rusu et al., *Fast Point Feature Histograms (FPFH) for 3D registration*, ICRA 2009) is
Open3D's implementation. The feature voxel is chosen so that the downsampled target has about
``GlobalOptions.feature_points`` points, whatever the scene's size (an object scan in millimetres
or a street in metres): the features' radii are multiples of it (normals 2x, FPFH 5x, as in
Open3D's global-registration tutorial and KISS-Matcher's defaults, ``normal_r_gain = 3``,
``fpfh_r_gain = 5``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..types import RegistrationError
from .base import MethodOutput

if TYPE_CHECKING:
    from ..config.schema import GlobalOptions

__all__ = ["Features", "PairFeatures", "auto_voxel", "feature_voxel", "fpfh", "matched", "mutual_matches",
           "pair_features", "voxel_for_count"]

#: fewest points a cloud must keep at the feature voxel for FPFH matching to mean anything
MIN_FEATURE_POINTS = 20


@dataclass(frozen=True)
class Features:
    """Keypoints and their descriptors.

    Attributes
    ----------
    points : (n, 3) array
        The voxel-downsampled points (metres, the cloud's own frame).
    descriptors : (n, 33) array
        FPFH histograms, one row per point.
    """

    points: np.ndarray
    descriptors: np.ndarray


def _occupied(points: np.ndarray, voxel: float) -> int:
    """Number of voxels of size ``voxel`` the points occupy (keys packed into one int64 each)."""
    keys = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    span = keys.max(axis=0) + 1
    packed = keys[:, 0]
    for j in range(1, keys.shape[1]):
        packed = packed * span[j] + keys[:, j]
    return int(np.unique(packed).size)


def feature_voxel(points: np.ndarray, n_points: int) -> float:
    """The voxel size (m) at which ``points`` occupy about ``n_points`` voxels (within 10 %).

    Counted on an even sample of at most 50,000 points (``voxel_for_count``).
    """
    pts = points if len(points) <= 50_000 else points[np.linspace(0, len(points) - 1, 50_000).astype(np.int64)]
    return voxel_for_count(lambda v: _occupied(pts, v), pts, min(n_points, len(pts)))


def voxel_for_count(count: Callable[[float], int], points: np.ndarray, goal: int) -> float:
    """The voxel size (m) at which ``count(voxel)`` -- the voxels ``points`` occupy -- is ``goal`` (within 10 %).

    The count falls as a power of the size (about ``v^-2`` on surfaces): secant steps on the
    log-log curve from ``diag / sqrt(goal)`` converge in a few counts; bisection on the
    bracket takes over if they do not.
    """
    diag = float(np.linalg.norm([float(c.max() - c.min()) for c in points.T]))
    if not np.isfinite(diag) or diag <= 0:
        raise RegistrationError("the cloud has no extent: every point is at the same place")
    lo, hi = np.log(diag * 1e-5), np.log(diag)  # log sizes: too many voxels below lo, too few above hi
    x, slope = np.log(diag / np.sqrt(goal)), -2.0
    prev: tuple[float, float] | None = None
    for _ in range(25):
        n = count(float(np.exp(x)))
        y = np.log(max(n, 1))
        if abs(n - goal) <= 0.1 * goal:
            break
        if n > goal:
            lo = max(lo, x)
        else:
            hi = min(hi, x)
        if prev is not None and abs(x - prev[0]) > 1e-9:
            slope = min(-0.5, (y - prev[1]) / (x - prev[0]))
        prev = (x, y)
        x_new = x + (np.log(goal) - y) / slope
        x = x_new if lo < x_new < hi else 0.5 * (lo + hi)
    return float(np.exp(x))


def fpfh(points: np.ndarray, voxel: float, name: str) -> Features:
    """Voxel-downsample ``points`` and compute FPFH descriptors (Open3D).

    Parameters
    ----------
    points : (N, 3) array
        The cloud (metres).
    voxel : float
        Voxel size (m); normals from neighbours within 2 voxels (at most 30), oriented towards
        the origin (the sensor), FPFH within 5 (at most 100).
    name : str
        ``source`` / ``target``, for messages.

    Returns
    -------
    Features

    Raises
    ------
    RegistrationError
        When fewer than ``MIN_FEATURE_POINTS`` points remain at the voxel size.
    """
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(points, dtype=float)))
    down = pcd.voxel_down_sample(voxel)
    n = len(down.points)
    if n < MIN_FEATURE_POINTS:
        raise RegistrationError(f"{name} has {n} points at the feature voxel {voxel:.3g} m; global alignment "
                                f"needs at least {MIN_FEATURE_POINTS}")
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.0 * voxel, max_nn=30))
    # FPFH depends on the normals' signs: point them at the sensor (the cloud's origin) so that the
    # same surface gets the same sign in both scans, whatever the pose between them
    down.orient_normals_towards_camera_location(np.zeros(3))
    feat = o3d.pipelines.registration.compute_fpfh_feature(  # type: ignore[call-arg]  # indices: optional
        down, o3d.geometry.KDTreeSearchParamHybrid(radius=5.0 * voxel, max_nn=100))
    return Features(np.asarray(down.points), np.asarray(feat.data).T.copy())


def _nearest(a: np.ndarray, b: np.ndarray, chunk: int = 2048) -> tuple[np.ndarray, np.ndarray]:
    """For each row of ``a``, the index of and squared distance to its nearest row of ``b``.

    Brute force by blocks of ``||a||^2 + ||b||^2 - 2 a b^T`` (a matrix product): a kd-tree does
    little in 33 dimensions, a product of a few thousand rows is a few milliseconds.
    """
    a32, b32 = a.astype(np.float32), b.astype(np.float32)
    bb = np.einsum("ij,ij->i", b32, b32)
    idx = np.empty(len(a), dtype=np.int64)
    d2 = np.empty(len(a), dtype=np.float64)
    for lo in range(0, len(a), chunk):
        blk = a32[lo:lo + chunk]
        dist = bb[None, :] - 2.0 * (blk @ b32.T)
        j = np.argmin(dist, axis=1)
        idx[lo:lo + chunk] = j
        d2[lo:lo + chunk] = np.maximum(dist[np.arange(len(blk)), j] + np.einsum("ij,ij->i", blk, blk), 0.0)
    return idx, d2


def mutual_matches(source: Features, target: Features) -> tuple[np.ndarray, np.ndarray]:
    """Mutual nearest neighbours in descriptor space, best (closest descriptors) first.

    Returns
    -------
    (m,) int array, (m,) int array
        Indices into ``source.points`` and ``target.points`` of the matched pairs.
    """
    a, b = source.descriptors, target.descriptors
    if len(a) * len(b) <= 16_000_000:
        # one buffer for both directions' products, filled in place: fresh large arrays cost more
        # in page faults than the products themselves
        a32, b32 = a.astype(np.float32), b.astype(np.float32)
        aa, bb = np.einsum("ij,ij->i", a32, a32), np.einsum("ij,ij->i", b32, b32)
        buf = np.empty(len(a) * len(b), dtype=np.float32)
        dist = buf.reshape(len(a), len(b))
        np.matmul(a32, b32.T, out=dist)
        dist *= -2.0
        dist += bb[None, :]
        s_to_t = np.argmin(dist, axis=1)
        d2 = dist[np.arange(len(a)), s_to_t].astype(np.float64) + aa
        dist_t = buf.reshape(len(b), len(a))
        np.matmul(b32, a32.T, out=dist_t)
        dist_t *= -2.0
        dist_t += aa[None, :]
        t_to_s = np.argmin(dist_t, axis=1)
    else:
        s_to_t, d2 = _nearest(a, b)
        t_to_s, _ = _nearest(b, a)
    src = np.flatnonzero(t_to_s[s_to_t] == np.arange(len(s_to_t)))
    order = np.argsort(d2[src], kind="stable")
    src = src[order]
    return src, s_to_t[src]


@dataclass(frozen=True)
class PairFeatures:
    """Both clouds' features at one voxel size, and their mutual matches.

    Attributes
    ----------
    source, target : Features
    voxel : float
        The feature voxel (m), chosen from the target (``feature_voxel``) unless configured.
    src_idx, tgt_idx : (m,) int arrays
        The mutual matches, best first.
    time_s : float
        Wall time of downsampling, normals, FPFH and matching (s).
    """

    source: Features
    target: Features
    voxel: float
    src_idx: np.ndarray
    tgt_idx: np.ndarray
    time_s: float

    def open3d_inputs(self) -> tuple[Any, Any, Any]:
        """The keypoint clouds and the matches as Open3D takes them (RANSAC, FGR)."""
        import open3d as o3d

        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.source.points))
        tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.target.points))
        corr = o3d.utility.Vector2iVector(np.stack([self.src_idx, self.tgt_idx], axis=1).astype(np.int32))
        return src, tgt, corr

    def details(self) -> dict:
        """JSON-ready facts for the report."""
        return {"feature_voxel": self.voxel, "source_keypoints": len(self.source.points),
                "target_keypoints": len(self.target.points), "matches": len(self.src_idx),
                "features_time_s": self.time_s}


def auto_voxel(points: np.ndarray, n_points: int) -> float:
    """The feature voxel (m) of a cloud: ``feature_voxel(points, n_points)``, but at least 1.5 times
    its median point spacing (a cloud already sparser than the goal, voxelised before, must not get
    voxels smaller than its spacing: the FPFH radii would hold too few neighbours)."""
    v = feature_voxel(points, n_points)
    if _occupied(points, v) < 0.8 * len(points):
        return v  # the voxel merges points: it is coarser than the spacing already
    from ..quality.verify.base import median_spacing  # not at import: the registry loads the methods early

    return max(v, 1.5 * median_spacing(points))


def pair_features(source: np.ndarray, target: np.ndarray, voxel: float | None, n_points: int) -> PairFeatures:
    """FPFH of both clouds at one voxel (``voxel``, else ``auto_voxel(target, n_points)``) and
    their mutual matches."""
    import time

    t0 = time.perf_counter()
    v = auto_voxel(target, n_points) if voxel is None else float(voxel)
    fs = fpfh(source, v, "source")
    ft = fpfh(target, v, "target")
    si, ti = mutual_matches(fs, ft)
    return PairFeatures(fs, ft, v, si, ti, time.perf_counter() - t0)


def matched(source: np.ndarray, target: np.ndarray, opts: GlobalOptions) -> PairFeatures | MethodOutput:
    """``pair_features`` at the configured feature voxel / point count, or, with fewer than 3
    mutual matches, the empty ``MethodOutput`` that says so (what every feature method returns then)."""
    feats = pair_features(source, target, opts.feature_voxel, opts.feature_points)
    if len(feats.src_idx) < 3:
        return MethodOutput((), {**feats.details(), "why": f"only {len(feats.src_idx)} mutual feature matches"})
    return feats
