"""Preparation shared by every variant and backend: validation, invalid points, voxels, normals, covariances."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

from . import compiled, lie
from .types import Cloud, RegistrationError

__all__ = [
    "FeatureNeeds",
    "as_cloud",
    "centroid",
    "crop_range",
    "drop_invalid",
    "features",
    "gicp_covariances",
    "neighbours",
    "pca_normals",
    "scan_normals",
    "stride",
    "valid_mask",
    "voxel_downsample",
]


class FeatureOptions(Protocol):
    """The options feature estimation reads (``ICPConfig`` has them)."""

    normals: Literal["auto", "scan", "pca"]
    normal_k: int | None
    normal_max_gap: float | None
    min_linearity: float
    threads: int | None


@dataclass(frozen=True)
class FeatureNeeds:
    """What one cloud of a pyramid level needs before a solver can use it.

    Attributes
    ----------
    normals : bool
        Unit normals (the target of point-to-line / point-to-plane; both clouds for the normal gate).
    covariances : bool
        Per-point covariances (both clouds of GICP).
    voxelised : bool
        The cloud was voxel-downsampled (chooses the neighbourhood size, ``neighbours``).
    """

    normals: bool
    covariances: bool
    voxelised: bool


def neighbours(cfg: FeatureOptions, dim: int, voxelised: bool) -> int:
    """The neighbourhood size for normals / covariances: ``cfg.normal_k``, else 7, or 15 for a raw
    (not voxel-downsampled) 3D cloud.

    Raw 3D scans need more: on a spinning LiDAR at full resolution the 7 nearest neighbours of a
    point lie on its own scan ring (a line), whose PCA normal is arbitrary (the scene profile's
    ``line_share`` measures it: 86 % of the LiDAR pair's). After voxel downsampling 7 neighbours
    are better: 15 span so large an area that normals blur. (docs/measurements.md, "Preparation",
    has the measurements behind both numbers.)
    """
    if cfg.normal_k is not None:
        return cfg.normal_k
    return 15 if (dim == 3 and not voxelised) else 7


def features(cloud: Cloud, needs: FeatureNeeds, cfg: FeatureOptions) -> Cloud:
    """``cloud`` with the normals and covariances ``needs`` asks for, estimated where missing.

    Normals: from the scan's neighbouring beams for ordered 2D scans (``normals="scan"``, or
    ``"auto"``), else a PCA of ``neighbours(...)`` nearest points (Open3D's in 3D). With
    ``min_linearity > 0`` points whose neighbourhood is not line- or plane-like enough are dropped.
    Covariances: plane-regularised GICP covariances (Segal et al. 2009).
    """
    changes = {}
    quality: np.ndarray | None = None
    k = neighbours(cfg, cloud.dim, needs.voxelised)
    if needs.normals and cloud.normals is None:
        use_scan = cfg.normals == "scan" or (cfg.normals == "auto" and cloud.ordered and cloud.dim == 2)
        if use_scan:
            if not cloud.ordered:
                raise RegistrationError("normals='scan' needs an ordered scan; use normals='pca'")
            normals, quality = scan_normals(cloud, cfg.normal_max_gap)
        elif cloud.dim == 3 and cfg.min_linearity == 0.0:
            normals, quality = o3d_normals(cloud.points, k, cfg.threads), None
        else:
            normals, quality = pca_normals(cloud.points, k, cfg.threads)
        changes["normals"] = normals
        if cfg.min_linearity > 0.0 and quality is not None:
            cloud = cloud.with_(**changes).select(quality >= cfg.min_linearity)
            changes = {}
    if needs.covariances and cloud.covariances is None:
        if cloud.dim == 3 and quality is None and "normals" in changes:
            # the normals just estimated are o3d_gicp_covariances' own (same points, same k)
            changes["covariances"] = plane_covariances(changes["normals"])
        elif cloud.dim == 3:
            changes["covariances"] = o3d_gicp_covariances(cloud.points, k, threads=cfg.threads)
        else:
            changes["covariances"] = gicp_covariances(cloud.points, k, threads=cfg.threads)
    return cloud.with_(**changes) if changes else cloud


def as_cloud(x: object, name: str) -> Cloud:
    """Accept a ``Cloud`` or an ``(N, 2|3)`` array; anything else is a clear ``RegistrationError``."""
    if isinstance(x, Cloud):
        return x
    if isinstance(x, np.ndarray) and np.iscomplexobj(x):  # float() would drop the imaginary part, warning only
        raise RegistrationError(f"{name}: complex coordinates; expected real numbers")
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise RegistrationError(f"{name}: expected an (N, 2) or (N, 3) array of numbers") from None
    if arr.ndim != 2 or arr.shape[1] not in (2, 3):
        raise RegistrationError(f"{name}: expected an (N, 2) or (N, 3) array, got shape {arr.shape}")
    return Cloud(arr)


def centroid(points: np.ndarray) -> np.ndarray:
    """Mean of an (N, d) array via a BLAS matrix-vector product (``mean(axis=0)``'s strided reduction
    is slow on tall arrays: docs/measurements.md, "Preparation")."""
    return np.ones(points.shape[0]) @ points / points.shape[0]


def valid_mask(cloud: Cloud) -> np.ndarray:
    """Which points registration uses: finite, not exactly at the origin, with finite normals.

    The origin is a sensor's "no return" (organised PCD files, KITTI-style scans); NaN/inf rows
    are invalid returns. :func:`drop_invalid` keeps exactly these points.

    Returns
    -------
    (N,) bool array
        True for a valid point.
    """
    core = compiled.core()
    if core is not None and cloud.points.shape[0]:  # the same test in one pass over the points
        return _core_valid(core, cloud)[0]
    p = cloud.points
    # one pass: |p|^2 is NaN/inf when any coordinate is, and 0 only at the origin (faster than
    # isfinite(p).all(1) & p.any(1): docs/measurements.md; coordinates beyond 1e154 m would overflow)
    with np.errstate(over="ignore", invalid="ignore"):  # inf / NaN rows are what this looks for
        s2 = (p * p) @ np.ones(p.shape[1])
    keep = np.isfinite(s2) & (s2 > 0.0)
    if cloud.normals is not None:
        keep &= np.all(np.isfinite(cloud.normals), axis=1)
    return keep


def _core_valid(core: Any, cloud: Cloud) -> tuple[np.ndarray, int, float]:
    """``_core.valid_mask``: (the mask, how many finite invalid points overflow, their largest |coordinate|)."""
    normals = None if cloud.normals is None else compiled.c_array(cloud.normals)
    keep, n_big, worst = core.valid_mask(compiled.c_array(cloud.points), normals)
    return keep, int(n_big), float(worst)


def _refuse_overflow(dropped: np.ndarray, name: str) -> None:
    """Finite points whose squared norm overflows (beyond ~1e154 m) are a unit or encoding error,
    not "no returns": say so instead of dropping them silently."""
    with np.errstate(invalid="ignore"):
        big = np.isfinite(dropped).all(axis=1) & (np.abs(dropped).max(axis=1, initial=0.0) > 1e150)
    if big.any():  # (the origin and NaN/inf rows are the expected invalid points)
        _overflow_error(name, int(big.sum()), float(np.abs(dropped[big]).max()))


def _overflow_error(name: str, n: int, worst: float) -> None:
    raise RegistrationError(f"{name}: {n} points have coordinates up to {worst:.3g}, beyond what float64 "
                            f"can square (~1e154): not metres, or not coordinates")


def drop_invalid(cloud: Cloud, name: str, min_points: int) -> tuple[Cloud, int]:
    """Drop NaN/inf points and points at exactly the origin (a sensor's "no return"): :func:`valid_mask`.

    Returns the cleaned cloud and the number of points dropped. Raises ``RegistrationError`` when
    fewer than ``min_points`` remain.
    """
    p = cloud.points
    core = compiled.core()
    if core is not None and p.shape[0]:
        keep, n_big, worst = _core_valid(core, cloud)
        if n_big:
            _overflow_error(name, n_big, worst)
    else:
        keep = valid_mask(cloud)
        if not keep.all():
            _refuse_overflow(cloud.points[~keep], name)
    n_drop = int(p.shape[0] - np.count_nonzero(keep))
    if n_drop:
        cloud = cloud.select(keep)
    if len(cloud) < min_points:
        what = "is empty" if p.shape[0] == 0 else f"has {len(cloud)} valid points"
        raise RegistrationError(f"{name} {what}; at least {min_points} are needed")
    return cloud, n_drop


def _pca(points: np.ndarray, nbr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eigen-decomposition of each neighbourhood's covariance: (eigenvalues asc, eigenvectors, cov)."""
    P = points[nbr]  # (N, k, d)
    P = P - P.mean(axis=1, keepdims=True)
    C = np.einsum("nki,nkj->nij", P, P) / nbr.shape[1]
    evals, evecs = np.linalg.eigh(C)
    return evals, evecs, C


def _neighbours(points: np.ndarray, k: int) -> np.ndarray:
    k = min(k, points.shape[0])
    from scipy.spatial import cKDTree  # here, not at import: only the numpy path uses it (CLI start-up)
    _, nbr = cKDTree(points).query(points, k=k, workers=-1 if points.shape[0] > 20000 else 1)
    return nbr.reshape(points.shape[0], k)


def pca_normals(points: np.ndarray, k: int, threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Normals from a PCA of the k nearest neighbours (Hoppe et al., SIGGRAPH 1992).

    Parameters
    ----------
    points : (N, d) array
        Points, d = 2 or 3 (any frame, any units).
    k : int
        Neighbourhood size (the point itself included).
    threads : int, optional
        Threads of the compiled core (None: all cores on large clouds).

    Returns
    -------
    normals : (N, d) array
        Unit eigenvector of the smallest eigenvalue (unoriented: the compiled core and numpy may
        give opposite signs).
    linearity : (N,) array
        ``1 - lambda_min / lambda_next`` in [0, 1]: 1 on a clean line (2D) or plane (3D), 0 when
        the neighbourhood is isotropic and the normal is meaningless.

    Notes
    -----
    With the compiled core (``registration.compiled``) the covariance of each neighbourhood is
    decomposed in C++ (Jacobi's method in 3D, the closed form in 2D): normals and linearity within
    ~1e-12 of numpy's ``eigh`` wherever the k-th neighbour is not tied in distance with the next
    (ties are broken by index there, arbitrarily by ``cKDTree`` here).
    """
    core = compiled.core()
    if core is not None and points.shape[0] > 0:
        normals, linearity = core.pca_normals(compiled.c_array(points), int(k), compiled.threads_arg(threads))
        return normals, linearity
    evals, evecs, _ = _pca(points, _neighbours(points, k))
    normals = evecs[:, :, 0]
    linearity = 1.0 - evals[:, 0] / np.maximum(evals[:, 1], 1e-300)
    return normals, np.clip(linearity, 0.0, 1.0)


def scan_normals(cloud: Cloud, max_gap: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Normals of an ordered 2D scan from its neighbouring beams (normals of the scan's polyline).

    The tangent at point i is ``p[i+1] - p[i-1]`` over consecutive returns. Where a neighbour is
    farther than ``max_gap`` (a depth jump, an occlusion edge) the one-sided difference is used,
    and where both are, the point gets weight 0 in ``linearity``.

    Parameters
    ----------
    cloud : Cloud
        An ordered 2D scan.
    max_gap : float, optional
        The largest distance (m) between consecutive returns of one surface; default the 90th
        percentile (nearest rank below) of the scan's own consecutive distances.

    Returns
    -------
    normals : (N, 2) array
    linearity : (N,) array
        1 where the normal came from close neighbours, 0 where it could not be estimated.
    """
    p = cloud.points
    n = p.shape[0]
    if n < 3:
        return np.tile([1.0, 0.0], (n, 1)), np.zeros(n)
    prev = np.vstack([p[:1], p[:-1]])
    nxt = np.vstack([p[1:], p[-1:]])
    d_prev = np.linalg.norm(p - prev, axis=1)
    d_next = np.linalg.norm(nxt - p, axis=1)
    if max_gap is None:  # the 90th percentile (nearest rank below) of the consecutive distances
        gaps = d_next[:-1]
        max_gap = float(np.partition(gaps, int(0.9 * (gaps.size - 1)))[int(0.9 * (gaps.size - 1))])
    ok_prev = (d_prev > 0) & (d_prev <= max_gap)
    ok_next = (d_next > 0) & (d_next <= max_gap)
    a = np.where(ok_prev[:, None], prev, p)
    b = np.where(ok_next[:, None], nxt, p)
    tang = b - a
    norm = np.linalg.norm(tang, axis=1)
    good = norm > 1e-12
    normals = np.column_stack([-tang[:, 1], tang[:, 0]]) / np.where(good, norm, 1.0)[:, None]
    normals[~good] = [1.0, 0.0]
    return normals, (good & (ok_prev | ok_next)).astype(float)


def gicp_covariances(points: np.ndarray, k: int, eps: float = 1e-3, threads: int | None = None) -> np.ndarray:
    """Plane-regularised covariances for GICP (Segal et al. 2009, section III.B).

    Each neighbourhood's covariance keeps its eigenvectors but has its eigenvalues replaced by
    ``(eps, 1, 1)`` (3D) or ``(eps, 1)`` (2D), smallest first: the point is a small disc (segment)
    of the local surface, whatever its sampling density.

    Parameters
    ----------
    points : (N, d) array
        Points, d = 2 or 3 (any frame, any units).
    k : int
        Neighbourhood size (the point itself included).
    eps : float
        Variance along the normal relative to the in-plane variance 1.
    threads : int, optional
        Threads of the compiled core (None: all cores on large clouds).

    Returns
    -------
    (N, d, d) array
        With the compiled core: ``I - (1 - eps) n n^T`` of its ``pca_normals`` (the same matrix,
        as the other eigenvalues are all 1), within ~1e-12 of the numpy path.
    """
    core = compiled.core()
    if core is not None and points.shape[0] > 0:
        normals, _ = core.pca_normals(compiled.c_array(points), int(k), compiled.threads_arg(threads))
        return plane_covariances(normals, eps)
    _, evecs, _ = _pca(points, _neighbours(points, k))
    d = points.shape[1]
    lam = np.ones(d)
    lam[0] = eps
    return np.einsum("nij,j,nkj->nik", evecs, lam, evecs)


def stride(cloud: Cloud, step: int) -> Cloud:
    """Every ``step``-th point (the 2D pyramid's subsampling); ``step == 1`` returns the cloud."""
    if step <= 1:
        return cloud
    return cloud.select(np.arange(0, len(cloud), step))


def crop_range(cloud: Cloud, min_range: float, max_range: float | None) -> tuple[Cloud, int]:
    """Keep points with ``min_range <= |p| <= max_range`` (distance from the sensor origin)."""
    if min_range <= 0.0 and max_range is None:
        return cloud, 0
    r = np.linalg.norm(cloud.points, axis=1)
    keep = r >= min_range
    if max_range is not None:
        keep &= r <= max_range
    n_drop = int((~keep).sum())
    return (cloud.select(keep) if n_drop else cloud), n_drop


def _to_o3d(points: np.ndarray) -> Any:
    import open3d as o3d

    p3 = points if points.shape[1] == 3 else np.column_stack([points, np.zeros(len(points))])
    # Open3D needs a writeable, contiguous float64 buffer (Cloud arrays are read-only)
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(p3, dtype=np.float64, order="C")))


def remove_statistical_outliers(cloud: Cloud, neighbors: int, std_ratio: float) -> tuple[Cloud, int]:
    """Open3D's statistical outlier removal (Rusu et al. 2008): drop points whose mean distance to
    their ``neighbors`` nearest is more than ``std_ratio`` standard deviations above the average."""
    _, keep = _to_o3d(cloud.points).remove_statistical_outlier(neighbors, std_ratio)
    keep = np.asarray(keep, dtype=np.int64)
    n_drop = len(cloud) - keep.size
    return (cloud.select(keep) if n_drop else cloud), n_drop


def voxel_downsample(cloud: Cloud, voxel: float, threads: int | None = None) -> Cloud:
    """Average the points in each ``voxel``-sized cube (square in 2D); per-point fields are dropped.

    Uses Open3D's ``voxel_down_sample`` (2D points are lifted to z = 0 and back). Open3D returns
    the voxels in hash order; they are put in Morton (Z-curve) order of their voxel cells
    (``spatial_order``) so that consecutive points are neighbours in space, which makes every later
    batch kd-tree query of these points cache-friendly (docs/measurements.md, "Preparation").

    Parameters
    ----------
    cloud : Cloud
        N points, d = 2 or 3 (any frame; ``voxel`` in its units).
    voxel : float
        Edge of the voxel (> 0).
    threads : int, optional
        Threads of the compiled core (None: all cores on large clouds).

    Returns
    -------
    Cloud
        The M voxel centroids, in ``spatial_order(centroids, voxel)`` order. The compiled core
        (``registration.compiled``) computes the same grid and sums (bit-identical centroids, same
        order); it falls back to Open3D for grids beyond 2**63 cells.
    """
    core = compiled.core()
    if core is not None:
        down = core.voxel_downsample(compiled.c_array(cloud.points), float(voxel), compiled.threads_arg(threads))
        if down is not None:
            return Cloud(down)
    down = np.asarray(_to_o3d(cloud.points).voxel_down_sample(voxel).points)[:, : cloud.dim]
    return Cloud(np.ascontiguousarray(down[spatial_order(down, voxel)]))


def _spread_bits(v: np.ndarray, dim: int) -> np.ndarray:
    """Spread the low 21 (3D) / 32 (2D) bits of ``v`` so that ``dim`` keys interleave (Morton codes)."""
    v = v.astype(np.uint64)
    if dim == 3:
        v &= np.uint64(0x1FFFFF)
        for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                            (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
            v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    else:
        v &= np.uint64(0xFFFFFFFF)
        for shift, mask in ((16, 0x0000FFFF0000FFFF), (8, 0x00FF00FF00FF00FF), (4, 0x0F0F0F0F0F0F0F0F),
                            (2, 0x3333333333333333), (1, 0x5555555555555555)):
            v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def spatial_order(points: np.ndarray, cell: float) -> np.ndarray:
    """Permutation putting ``points`` in Morton (Z-curve) order of ``cell``-sized grid cells.

    Parameters
    ----------
    points : (N, d) array
        Points, d = 2 or 3 (any frame, any units).
    cell : float
        Grid cell size (same units); scenes wider than 2**21 cells use proportionally larger cells.

    Returns
    -------
    (N,) int array
        Indices such that ``points[order]`` visits the cells along a Z-curve. Points in one cell
        are ordered by (x, y, z) lexicographically, then by index: a total order, the same as the
        compiled core's (``_core.spatial_order``).
    """
    n, dim = points.shape
    if n < 2:
        return np.arange(n)
    cols = [points[:, a] for a in range(dim)]  # per-column reductions: faster than min(axis=0)
    lo = [float(c.min()) for c in cols]
    extent = max(float(c.max()) - m for c, m in zip(cols, lo, strict=True))
    bits = 21 if dim == 3 else 32
    cell = max(float(cell), extent / (2**bits - 1), 1e-12)
    key = _spread_bits((cols[0] - lo[0]) / cell, dim)
    for a in range(1, dim):
        key |= _spread_bits((cols[a] - lo[a]) / cell, dim) << np.uint64(a)
    order = np.argsort(key)  # introsort: faster than a stable sort of uint64 keys; ties fixed below
    return _break_ties(order, key, points)


def _break_ties(order: np.ndarray, key: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``order`` (sorting ``key``) with each run of equal keys sorted by (x, y, z, index).

    Only the tied points are sorted again (a few percent of the voxels: two centroids in one
    Morton cell), so the total order costs little more than the argsort.
    """
    ks = key[order]
    tied = ks[1:] == ks[:-1]
    if not tied.any():
        return order
    in_run = np.zeros(order.size, dtype=bool)
    in_run[1:] = tied
    in_run[:-1] |= tied
    pos = np.flatnonzero(in_run)
    sub = order[pos]
    ksub, x = key[sub], points[sub, 0]
    # np.lexsort: the last key is the primary one; the runs stay in their key's positions. By x
    # first (half the voxels at 0.25 m share a Morton cell with another one: the full five-key
    # sort would cost twice as much), then all keys where x ties too (rare)
    r = np.lexsort((x, ksub))
    if np.any((ksub[r][1:] == ksub[r][:-1]) & (x[r][1:] == x[r][:-1])):
        coords = [points[sub, a] for a in reversed(range(points.shape[1]))]
        r = np.lexsort((sub, *coords, ksub))
    order[pos] = sub[r]
    return order


def o3d_normals(points: np.ndarray, k: int, threads: int | None = None) -> np.ndarray:
    """3D normals from Open3D's ``estimate_normals`` with k nearest neighbours (unoriented).

    Parameters
    ----------
    points : (N, 3) array
        Points (2D ones are lifted to z = 0, as Open3D does).
    k : int
        Neighbourhood size (the point itself included).
    threads : int, optional
        Threads of the compiled core (None: all cores on large clouds).

    Returns
    -------
    (N, 3) array
        Unit normals, with Open3D's signs. The compiled core follows Open3D's method (the
        covariance from raw moments of the k nearest, Eberly's closed-form eigensolver): the same
        bits wherever both find the same neighbours in the same order; where the k-th neighbour
        is tied in distance with the next, the two may pick different ones.
    """
    core = compiled.core()
    if core is not None:
        p3 = points if points.shape[1] == 3 else np.column_stack([points, np.zeros(len(points))])
        normals: np.ndarray = core.normals(compiled.c_array(p3), int(k), compiled.threads_arg(threads))
        return normals
    import open3d as o3d

    pc = _to_o3d(points)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k))
    return np.asarray(pc.normals).copy()


def plane_covariances(normals: np.ndarray, eps: float = 1e-3) -> np.ndarray:
    """Plane-regularised GICP covariances ``C = I - (1 - eps) n n^T`` (Segal et al. 2009, sec. 3.2).

    Parameters
    ----------
    normals : (N, d) array
        Unit normals (the eigenvector of the smallest eigenvalue of each neighbourhood's covariance),
        d = 3, or 2 for the 2D covariances (``V diag(eps, 1) V^T``).
    eps : float
        Variance along the normal relative to the in-plane variance 1.

    Returns
    -------
    (N, d, d) array
        ``V diag(eps, 1, 1) V^T`` for the eigenvectors V of each neighbourhood, which only needs the
        normal: the in-plane eigenvalues are equal, so their eigenvectors do not matter.
    """
    n = np.asarray(normals, dtype=np.float64)
    d = n.shape[1]
    C = -(1.0 - eps) * (n[:, :, None] * n[:, None, :])
    C[:, range(d), range(d)] += 1.0
    return C


def o3d_gicp_covariances(points: np.ndarray, k: int, eps: float = 1e-3, threads: int | None = None) -> np.ndarray:
    """Plane-regularised GICP covariances from Open3D's normals of k neighbours (``plane_covariances``).

    Same matrices as an eigen-decomposition of Open3D's ``estimate_covariances`` with the
    eigenvalues replaced by ``(eps, 1, 1)`` (Open3D solves the 3x3 eigenproblem in closed form for
    its normals), in a third of the time (docs/measurements.md, "Preparation").

    Parameters
    ----------
    points : (N, 3) array
        Points (any frame, any units).
    k : int
        Neighbourhood size (the point itself included).
    eps : float
        Variance along the normal relative to the in-plane variance 1.
    threads : int, optional
        Threads of the compiled core's normals (None: all cores on large clouds).

    Returns
    -------
    (N, 3, 3) array
        ``I - (1 - eps) n n^T`` of :func:`o3d_normals` (compiled core or Open3D).
    """
    return plane_covariances(o3d_normals(points, k, threads), eps)


def translation(v: np.ndarray) -> np.ndarray:
    """The homogeneous ``(d+1, d+1)`` translation by ``v`` (d,)."""
    T = np.eye(v.size + 1)
    T[:-1, -1] = v
    return T


@dataclass(frozen=True, eq=False)
class CentredFrame:
    """Both clouds of a registration centred on their own centroids.

    Rotations are then linearised about the scene rather than a far-away origin: clouds with
    UTM-sized coordinates register as well as clouds near zero, and the translation and rotation
    blocks of the Hessian decouple. A pose ``T`` between the original frames is
    ``T_c = Tr(-c_t) T Tr(c_s)`` between the centred ones.

    Attributes
    ----------
    source_centroid, target_centroid : (d,) arrays
        ``c_s`` and ``c_t``, in the source's and the target's frame (m).
    """

    source_centroid: np.ndarray
    target_centroid: np.ndarray
    _to_centred: np.ndarray = field(init=False, repr=False)
    _from_centred: np.ndarray = field(init=False, repr=False)
    _to_original: np.ndarray = field(init=False, repr=False)
    _from_original: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        from_c = translation(self.source_centroid)
        object.__setattr__(self, "_to_centred", translation(-self.target_centroid))
        object.__setattr__(self, "_from_centred", from_c)
        object.__setattr__(self, "_to_original", translation(self.target_centroid))
        object.__setattr__(self, "_from_original", lie.inverse(from_c))

    def centred(self, T: np.ndarray) -> np.ndarray:
        """``T_c = Tr(-c_t) T Tr(c_s)`` for a pose ``T`` between the original frames."""
        return self._to_centred @ T @ self._from_centred

    def original(self, T_c: np.ndarray) -> np.ndarray:
        """The pose between the original frames for a centred pose ``T_c``."""
        return self._to_original @ T_c @ self._from_original

    @property
    def sensor_origin(self) -> np.ndarray:
        """The target sensor's origin (the target frame's origin) in centred coordinates."""
        return -self.target_centroid
