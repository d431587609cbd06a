"""Covariance of the estimate, ``sigma^2 (J^T W J)^-1``: the Gauss-Newton (inverse Hessian) covariance of a
least-squares fit (Bengtsson & Baerveldt, *Robot localization based on scan-matching: estimating the
covariance matrix for the IDC algorithm*, RAS 2003).

``sigma^2`` is estimated from the weighted residuals as ``sum(w r^2) / (sum(w) - k)``. This is the
Gauss-Newton (Hessian) covariance; it ignores correspondence uncertainty, so it is optimistic
where correspondences are ambiguous (Censi, *An accurate closed-form estimate of ICP's
covariance*, ICRA 2007, discusses the missing term).
"""

from __future__ import annotations

import numpy as np


def covariance_from_hessian(
    H: np.ndarray,
    residuals: np.ndarray | None,
    w: np.ndarray | None,
    eig: tuple[np.ndarray, np.ndarray] | None = None,
    sigma2: float | None = None,
) -> tuple[np.ndarray, float]:
    """Return ``(covariance (k, k), sigma2)``.

    ``residuals`` (K,) and weights ``w`` (K,) give ``sigma2``, unless ``sigma2`` is passed (a
    backend that reports only the sum of squares). ``eig``: ``np.linalg.eigh(H)`` when the caller
    already has it. A singular ``H`` (an exactly degenerate scene) is regularised by
    ``1e-12 * lambda_max`` so the covariance stays finite but is very large along the
    unconstrained direction.
    """
    k = H.shape[0]
    if sigma2 is None:
        wsum = float(w.sum())
        sigma2 = float(w @ residuals**2) / max(wsum - k, 1.0)
    if not np.all(np.isfinite(H)):
        return np.full((k, k), np.inf), sigma2
    lam, V = np.linalg.eigh(H) if eig is None else eig
    top = float(lam[-1])
    if top <= 0.0:
        return np.full((k, k), np.inf), sigma2
    lam_r = np.maximum(lam, 0.0) + 1e-12 * top
    cov = sigma2 * (V / lam_r) @ V.T
    return 0.5 * (cov + cov.T), sigma2
