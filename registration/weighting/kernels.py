"""Robust M-estimator kernels as IRLS weights ``w(r) = psi(r) / r`` (lesson, section 5).

Formulas follow Zhang, *Parameter estimation techniques: a tutorial with application to conic
fitting* (1997), table 1, and Babin et al., *Analysis of robust functions for registration
algorithms*, ICRA 2019. ``c`` is the kernel scale in residual units.

=============  =====================================  ==========================
kernel         rho(r)                                 w(r)
=============  =====================================  ==========================
huber          r^2/2 (|r|<=c), c|r| - c^2/2           1, or c/|r|
cauchy         c^2/2 log(1 + (r/c)^2)                 1 / (1 + (r/c)^2)
geman_mcclure  (r^2/2) / (1 + (r/c)^2)                1 / (1 + (r/c)^2)^2
tukey          c^2/6 (1 - (1 - (r/c)^2)^3), |r|<=c    (1 - (r/c)^2)^2, 0 beyond c
welsch         c^2/2 (1 - exp(-(r/c)^2))              exp(-(r/c)^2)
=============  =====================================  ==========================
"""

from __future__ import annotations

import numpy as np

# Tuning constants k: with the MAD scale sigma, the kernel scale is c = k * sigma. Huber, Cauchy,
# Tukey and Welsch use the classic 95 %-efficiency constants (Zhang 1997, Holland & Welsch 1977).
# Geman-McClure has no classic constant: k = 2.0 is our choice, not a derived value.
KERNEL_TUNING: dict[str, float] = {
    "huber": 1.345,
    "cauchy": 2.3849,
    "geman_mcclure": 2.0,
    "tukey": 4.6851,
    "welsch": 2.9846,
}

# 1 / Phi^-1(3/4): makes the median absolute deviation a consistent estimator of a Gaussian sigma.
_MAD_TO_SIGMA = 1.482602218505602


def mad_scale(residuals: np.ndarray, kernel: str, floor: float = 0.0) -> float:
    """Kernel scale re-estimated from the residuals: ``k * 1.4826 * median(|r|)``, at least ``floor``.

    The median of ``|r|`` (zero-centred MAD) is used because ICP residuals are centred on zero at
    the solution; see Bergström & Edlund, *Robust registration of point sets using iteratively
    reweighted least squares*, Comput. Optim. Appl. 2014.
    """
    if residuals.size == 0:
        return max(floor, 1e-12)
    a = np.abs(residuals)
    m = a.size // 2
    part = np.partition(a, [m - 1, m] if a.size % 2 == 0 else m)
    med = part[m] if a.size % 2 else 0.5 * (part[m - 1] + part[m])
    sigma = _MAD_TO_SIGMA * float(med)
    return max(KERNEL_TUNING[kernel] * sigma, floor, 1e-12)


def kernel_weights(residuals: np.ndarray, kernel: str, scale: float) -> np.ndarray:
    """IRLS weights of a robust kernel.

    Parameters
    ----------
    residuals : (K,) array
        Residuals of the minimised metric (signed or absolute; only ``|r|`` matters).
    kernel : str
        One of ``none``, ``huber``, ``cauchy``, ``geman_mcclure``, ``tukey``, ``welsch``.
    scale : float
        Kernel scale ``c`` (residual units), > 0.

    Returns
    -------
    (K,) array
        Weights in [0, 1].
    """
    if kernel == "none":
        return np.ones_like(residuals)
    u2 = (residuals / scale) ** 2
    if kernel == "huber":
        a = np.abs(residuals)
        return np.where(a <= scale, 1.0, scale / np.maximum(a, 1e-300))
    if kernel == "cauchy":
        return 1.0 / (1.0 + u2)
    if kernel == "geman_mcclure":
        return 1.0 / (1.0 + u2) ** 2
    if kernel == "tukey":
        return np.where(u2 < 1.0, (1.0 - u2) ** 2, 0.0)
    if kernel == "welsch":
        return np.exp(-u2)
    raise ValueError(f"unknown kernel {kernel!r}")
