"""Shared algebra of point-to-line (2D) and point-to-plane (3D): residual along the target normal.

Chen & Medioni, *Object modelling by registration of multiple range images*, IVC 1992. The
residual and its linearisation for a left increment ``exp(xi)``: ``r = n^T (s - q)``,
``dr/dv = n^T``, ``dr/d omega = n^T (d s / d omega)`` (2D: ``n^T J s``; 3D: ``(s x n)^T``).
"""

from __future__ import annotations

import numpy as np

from .base import Pairs, Truncation, solve_increment


def normal_residuals(pairs: Pairs) -> np.ndarray:
    """(K,) signed distances of the source points to the target lines/planes."""
    return np.einsum("ij,ij->i", pairs.src - pairs.tgt, pairs.tgt_normals)


def normal_jacobian(pairs: Pairs) -> np.ndarray:
    """(K, k) rows ``[n^T, (d s / d omega)^T n]`` of the linearised residual."""
    s, n = pairs.src, pairs.tgt_normals
    k_pts, d = s.shape
    A = np.empty((k_pts, 3 if d == 2 else 6))
    A[:, :d] = n
    if d == 2:
        A[:, 2] = s[:, 0] * n[:, 1] - s[:, 1] * n[:, 0]
    else:
        A[:, 3:] = np.cross(s, n)
    return A


class PointToNormal:
    """Gauss-Newton on the point-to-line / point-to-plane metric (``PointToLine``, ``PointToPlane``)."""

    name = "point_to_normal"
    needs_normals = True
    needs_covariances = False
    scene_from_normals = False

    def translation_metric(self, pairs: Pairs) -> np.ndarray | None:
        n = pairs.tgt_normals
        return n[:, :, None] * n[:, None, :]

    def residuals(self, pairs: Pairs) -> np.ndarray:
        return normal_residuals(pairs)

    def linearize(self, pairs: Pairs, w: np.ndarray, r: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        if r is None:
            r = normal_residuals(pairs)
        # H = A^T W A and g = A^T W r from one Gram matrix of [A | r] (one pass over the pairs)
        s, n = pairs.src, pairs.tgt_normals
        k_pts, d = s.shape
        k = 3 if d == 2 else 6
        Ar = np.empty((k_pts, k + 1))
        Ar[:, :d] = n
        if d == 2:
            Ar[:, 2] = s[:, 0] * n[:, 1] - s[:, 1] * n[:, 0]
        else:  # s x n
            Ar[:, 3] = s[:, 1] * n[:, 2] - s[:, 2] * n[:, 1]
            Ar[:, 4] = s[:, 2] * n[:, 0] - s[:, 0] * n[:, 2]
            Ar[:, 5] = s[:, 0] * n[:, 1] - s[:, 1] * n[:, 0]
        Ar[:, k] = r
        G = (Ar.T * w) @ Ar
        return G[:k, :k], G[:k, k]

    def geometry_hessian(self, pairs: Pairs, w: np.ndarray) -> np.ndarray | None:
        return None  # the metric's own Hessian says what the scene constrains

    def step(self, pairs: Pairs, w: np.ndarray, prior, r: np.ndarray | None = None,
             degeneracy_threshold: float | None = None) -> np.ndarray | None:
        def geometry() -> np.ndarray:  # the pairs' own constraint, every kept pair counted once
            return self.linearize(pairs, (w > 0.0).astype(float), r)[0]

        return solve_increment(*self.linearize(pairs, w, r), prior,
                               Truncation.for_pairs(degeneracy_threshold, pairs.src, geometry))
