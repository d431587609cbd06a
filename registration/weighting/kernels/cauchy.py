"""Cauchy (Lorentzian): logarithmic growth, weights fall as ``1 / r^2`` (Zhang 1997, table 1)."""

import numpy as np

from . import KERNELS, Kernel, LibraryLoss


def weight(r: np.ndarray, c: float) -> np.ndarray:
    """``1 / (1 + (r/c)^2)``."""
    return 1.0 / (1.0 + (r / c) ** 2)


KERNELS.register(Kernel(
    name="cauchy",
    description="rho = c^2/2 log(1 + (r/c)^2); w = 1 / (1 + (r/c)^2)",
    weight=weight,
    tuning=2.3849,  # 95 % efficiency at the Gaussian (Zhang 1997)
    libraries={"open3d": LibraryLoss("CauchyLoss"), "open3d_tensor": LibraryLoss("CauchyLoss")},
    reference="Zhang 1997, table 1",
    order=2,
))
