"""Covariance of the estimate, ``sigma^2 (J^T W J)^-1``: the Gauss-Newton (inverse Hessian) covariance of a
least-squares fit (Bengtsson & Baerveldt, *Robot localization based on scan-matching: estimating the
covariance matrix for the IDC algorithm*, RAS 2003).

``sigma^2`` is estimated from the weighted residuals as ``sum(w r^2) / (sum(w) - k)``. This is the
Gauss-Newton (Hessian) covariance; it ignores correspondence uncertainty, so it is optimistic
where correspondences are ambiguous (Censi, *An accurate closed-form estimate of ICP's
covariance*, ICRA 2007, discusses the missing term).

Along a degenerate direction the little curvature the Hessian has comes from noise (the normals'
small components along a corridor's axis), and the degeneracy-aware solve did not use it: the pose
there is the initial guess. Its information is therefore replaced by ``WEAK_INFORMATION`` times the
best direction's (in scaled coordinates), so its standard deviation is 1000 times the best
direction's and a filter or pose graph that fuses the covariance takes next to nothing from the
registration along it. (A fixed huge variance would leak into the constrained directions through
the weak eigenvector's small tilt: 1e6 m^2 times a 2e-4 tilt squared is 4 cm^2 in y on a corridor.)
"""

from __future__ import annotations

import numpy as np

from .degeneracy import Degeneracy

#: information along a degenerate direction, relative to the largest (scaled) eigenvalue
WEAK_INFORMATION = 1e-6


def covariance_from_hessian(
    H: np.ndarray,
    residuals: np.ndarray | None,
    w: np.ndarray | None,
    degeneracy: Degeneracy,
    sigma2: float | None = None,
) -> tuple[np.ndarray, float]:
    """Return ``(covariance (k, k), sigma2)``.

    Parameters
    ----------
    H : (k, k) array
        The Gauss-Newton matrix at the pose.
    residuals, w : (K,) arrays or None
        Residuals and weights, for ``sigma2`` (unless ``sigma2`` is passed: a backend that reports
        only the sum of squares).
    degeneracy : Degeneracy
        ``analyse_degeneracy(H, ...)``: the scaled eigen-decomposition and which directions are weak.
    sigma2 : float, optional
        The residual variance, when known.
    """
    k = H.shape[0]
    if sigma2 is None:
        assert w is not None and residuals is not None
        wsum = float(w.sum())
        sigma2 = float(w @ residuals**2) / max(wsum - k, 1.0)
    if not np.all(np.isfinite(H)) or not np.isfinite(sigma2):
        return np.full((k, k), np.inf), sigma2
    lam, V, weak = degeneracy.scaled_eigenvalues, degeneracy.scaled_eigenvectors, degeneracy.weak
    if not lam[-1] > 0.0:
        return np.full((k, k), np.inf), sigma2
    # weak: lam < threshold * lam[-1]; every other eigenvalue is positive
    var = sigma2 / np.where(weak, WEAK_INFORMATION * lam[-1], lam)
    s = degeneracy.scale
    # scaled twist y = S xi: cov(xi) = S^-1 cov(y) S^-1
    cov = (V * var) @ V.T / np.outer(s, s)
    return 0.5 * (cov + cov.T), sigma2
