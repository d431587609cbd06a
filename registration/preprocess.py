"""Preparation shared by every variant: validation, invalid-point removal, normals, covariances."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .types import Cloud, RegistrationError

__all__ = [
    "as_cloud",
    "drop_invalid",
    "pca_normals",
    "scan_normals",
    "gicp_covariances",
    "stride",
]


def as_cloud(x, name: str) -> Cloud:
    """Accept a ``Cloud`` or an ``(N, 2|3)`` array; anything else is a clear ``RegistrationError``."""
    if isinstance(x, Cloud):
        return x
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise RegistrationError(f"{name}: expected an (N, 2) or (N, 3) array of numbers") from None
    if arr.ndim != 2 or arr.shape[1] not in (2, 3):
        raise RegistrationError(f"{name}: expected an (N, 2) or (N, 3) array, got shape {arr.shape}")
    return Cloud(arr)


def drop_invalid(cloud: Cloud, name: str, min_points: int) -> tuple[Cloud, int]:
    """Drop NaN/inf points and points at exactly the origin (a sensor's "no return").

    Returns the cleaned cloud and the number of points dropped. Raises ``RegistrationError`` when
    fewer than ``min_points`` remain.
    """
    p = cloud.points
    keep = np.all(np.isfinite(p), axis=1) & np.any(p != 0.0, axis=1)
    if cloud.normals is not None:
        keep &= np.all(np.isfinite(cloud.normals), axis=1)
    n_drop = int(p.shape[0] - keep.sum())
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
    _, nbr = cKDTree(points).query(points, k=k, workers=-1 if points.shape[0] > 20000 else 1)
    return nbr.reshape(points.shape[0], k)


def pca_normals(points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Normals from a PCA of the k nearest neighbours (Hoppe et al., SIGGRAPH 1992).

    Parameters
    ----------
    points : (N, d) array
    k : int
        Neighbourhood size (the point itself included).

    Returns
    -------
    normals : (N, d) array
        Unit eigenvector of the smallest eigenvalue (unoriented).
    linearity : (N,) array
        ``1 - lambda_min / lambda_next`` in [0, 1]: 1 on a clean line (2D) or plane (3D), 0 when
        the neighbourhood is isotropic and the normal is meaningless.
    """
    evals, evecs, _ = _pca(points, _neighbours(points, k))
    normals = evecs[:, :, 0]
    linearity = 1.0 - evals[:, 0] / np.maximum(evals[:, 1], 1e-300)
    return normals, np.clip(linearity, 0.0, 1.0)


def scan_normals(cloud: Cloud, max_gap: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """Normals of an ordered 2D scan from its neighbouring beams (the lesson's polyline normals).

    The tangent at point i is ``p[i+1] - p[i-1]`` over consecutive returns. Where a neighbour is
    farther than ``max_gap`` (a depth jump, an occlusion edge) the one-sided difference is used,
    and where both are, the point gets weight 0 in ``linearity``.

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


def gicp_covariances(points: np.ndarray, k: int, eps: float = 1e-3) -> np.ndarray:
    """Plane-regularised covariances for GICP (Segal et al. 2009, section III.B).

    Each neighbourhood's covariance keeps its eigenvectors but has its eigenvalues replaced by
    ``(eps, 1, 1)`` (3D) or ``(eps, 1)`` (2D), smallest first: the point is a small disc (segment)
    of the local surface, whatever its sampling density.

    Returns
    -------
    (N, d, d) array
    """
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
