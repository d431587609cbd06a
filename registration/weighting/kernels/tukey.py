"""Tukey's biweight: redescending, zero weight beyond ``c`` (Beaton & Tukey 1974; Zhang 1997, table 1)."""

import numpy as np

from . import KERNELS, Kernel, LibraryLoss


def weight(r: np.ndarray, c: float) -> np.ndarray:
    """``(1 - (r/c)^2)^2`` for ``|r| < c``, else 0."""
    u2 = (r / c) ** 2
    return np.where(u2 < 1.0, (1.0 - u2) ** 2, 0.0)


KERNELS.register(Kernel(
    name="tukey",
    description="rho = c^2/6 (1 - (1 - (r/c)^2)^3) for |r| <= c; w = (1 - (r/c)^2)^2, 0 beyond c",
    weight=weight,
    tuning=4.6851,  # 95 % efficiency at the Gaussian (Zhang 1997)
    libraries={"open3d": LibraryLoss("TukeyLoss"), "open3d_tensor": LibraryLoss("TukeyLoss")},
    reference="Beaton & Tukey 1974; Zhang 1997, table 1",
    order=4,
))
