"""Generalized-ICP: ``sum e^T (C_q + R C_p R^T)^-1 e`` with ``e = R p + t - q``.

Segal, Haehnel & Thrun, *Generalized-ICP*, RSS 2009. Covariances come from k neighbours and are
plane-regularised (eigenvalues replaced by (eps, 1, 1) in 3D, (eps, 1) in 2D) in ``preprocess``.
The information matrices are recomputed by the loop each iteration with the current rotation;
within one Gauss-Newton step they are held fixed, as in Segal et al.
"""

from __future__ import annotations

import numpy as np

from . import VARIANTS, Variant
from .base import Pairs, Truncation, point_jacobian, solve_increment


class GICP:
    """Gauss-Newton on the GICP Mahalanobis cost."""

    name = "gicp"
    needs_normals = False
    needs_covariances = True
    scene_from_normals = False

    def translation_metric(self, pairs: Pairs) -> np.ndarray | None:
        return pairs.info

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

    def geometry_hessian(self, pairs: Pairs, w: np.ndarray) -> np.ndarray | None:
        return None  # the metric's own Hessian says what the scene constrains

    def step(self, pairs: Pairs, w: np.ndarray, prior, r: np.ndarray | None = None,
             degeneracy_threshold: float | None = None) -> np.ndarray | None:
        def geometry() -> np.ndarray:  # the pairs' own constraint, every kept pair counted once
            return self.linearize(pairs, (w > 0.0).astype(float))[0]

        return solve_increment(*self.linearize(pairs, w), prior,
                               Truncation.for_pairs(degeneracy_threshold, pairs.src, geometry))


VARIANTS.register(Variant(
    name="gicp",
    description="Generalized-ICP: Mahalanobis distance under both points' plane-regularised covariances",
    solver=GICP,
    dims=(2, 3),
    defaults={"kernel": "none"},
    reference="Segal, Haehnel & Thrun, Generalized-ICP, RSS 2009",
    order=4,
))
