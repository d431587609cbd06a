"""Generalized-ICP: ``sum e^T (C_q + R C_p R^T)^-1 e`` with ``e = R p + t - q`` (lesson, section 6).

Segal, Haehnel & Thrun, *Generalized-ICP*, RSS 2009. Covariances come from k neighbours and are
plane-regularised (eigenvalues replaced by (eps, 1, 1) in 3D, (eps, 1) in 2D) in ``preprocess``.
The information matrices are recomputed by the loop each iteration with the current rotation;
within one Gauss-Newton step they are held fixed, as in Segal et al.
"""

from __future__ import annotations

import numpy as np

from .base import Pairs, point_jacobian, solve_increment


class GICP:
    """Gauss-Newton on the GICP Mahalanobis cost."""

    name = "gicp"
    needs_normals = False
    needs_covariances = True

    def residuals(self, pairs: Pairs) -> np.ndarray:
        e = pairs.src - pairs.tgt
        return np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", e, pairs.info, e), 0.0))

    def linearize(self, pairs: Pairs, w: np.ndarray, r: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        J = point_jacobian(pairs.src)
        e = pairs.src - pairs.tgt
        MJ = np.einsum("nij,njk->nik", pairs.info, J)
        H = np.einsum("n,nij,nik->jk", w, J, MJ)
        g = np.einsum("n,nij,ni->j", w, MJ, e)
        return H, g

    def step(self, pairs: Pairs, w: np.ndarray, prior, r: np.ndarray | None = None) -> np.ndarray | None:
        return solve_increment(*self.linearize(pairs, w), prior)
