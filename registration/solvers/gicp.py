"""Generalized-ICP: ``sum e^T (C_q + R C_p R^T)^-1 e`` with ``e = R p + t - q`` (lesson, section 6).

Segal, Haehnel & Thrun, *Generalized-ICP*, RSS 2009. Covariances come from k neighbours and are
plane-regularised (eigenvalues replaced by (eps, 1, 1) in 3D, (eps, 1) in 2D) in ``preprocess``.
The information matrices are recomputed by the loop each iteration with the current rotation;
within one Gauss-Newton step they are held fixed, as in Segal et al.
"""

from __future__ import annotations

import numpy as np

from .base import Pairs, point_jacobian, solve_increment


def inv_sym(C: np.ndarray) -> np.ndarray:
    """Inverses of a stack of symmetric 2x2 or 3x3 matrices ``(K, d, d)`` by the adjugate formula:
    the same result as ``np.linalg.inv`` for well-conditioned matrices, several times faster."""
    if C.shape[1] == 2:
        a, b, c = C[:, 0, 0], C[:, 0, 1], C[:, 1, 1]
        det = a * c - b * b
        out = np.empty_like(C)
        out[:, 0, 0], out[:, 1, 1] = c / det, a / det
        out[:, 0, 1] = out[:, 1, 0] = -b / det
        return out
    a, b, c = C[:, 0, 0], C[:, 0, 1], C[:, 0, 2]
    e, f, i = C[:, 1, 1], C[:, 1, 2], C[:, 2, 2]
    A = e * i - f * f
    B = c * f - b * i
    Cc = b * f - c * e
    det = a * A + b * B + c * Cc
    out = np.empty_like(C)
    out[:, 0, 0] = A / det
    out[:, 1, 1] = (a * i - c * c) / det
    out[:, 2, 2] = (a * e - b * b) / det
    out[:, 0, 1] = out[:, 1, 0] = B / det
    out[:, 0, 2] = out[:, 2, 0] = Cc / det
    out[:, 1, 2] = out[:, 2, 1] = (b * c - a * f) / det
    return out


class GICP:
    """Gauss-Newton on the GICP Mahalanobis cost."""

    name = "gicp"
    needs_normals = False
    needs_covariances = True

    def residuals(self, pairs: Pairs) -> np.ndarray:
        e = pairs.src - pairs.tgt
        return np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", e, pairs.info, e), 0.0))

    def linearize(self, pairs: Pairs, w: np.ndarray, r: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        J = point_jacobian(pairs.src)  # (K, d, k)
        e = pairs.src - pairs.tgt
        k_pts, d, k = J.shape
        MJ = np.matmul(pairs.info, J)  # (K, d, k)
        # sum_n w_n J_n^T M_n J_n and sum_n w_n (M_n J_n)^T e_n as single matrix products over the
        # stacked rows (an order of magnitude faster than the equivalent einsum on 6k pairs)
        wMJ = (MJ * w[:, None, None]).reshape(k_pts * d, k)
        H = wMJ.T @ J.reshape(k_pts * d, k)
        g = wMJ.T @ e.reshape(-1)
        return 0.5 * (H + H.T), g

    def step(self, pairs: Pairs, w: np.ndarray, prior, r: np.ndarray | None = None) -> np.ndarray | None:
        return solve_increment(*self.linearize(pairs, w), prior)
