"""Huber: quadratic near zero, linear beyond ``c`` (Huber, *Robust estimation of a location parameter*, 1964)."""

import numpy as np

from . import KERNELS, Kernel, LibraryLoss


def weight(r: np.ndarray, c: float) -> np.ndarray:
    """``1`` for ``|r| <= c``, else ``c / |r|``."""
    a = np.abs(r)
    return np.where(a <= c, 1.0, c / np.maximum(a, 1e-300))


KERNELS.register(Kernel(
    name="huber",
    description="rho = r^2/2 (|r| <= c), c|r| - c^2/2 beyond; w = 1 or c/|r|",
    weight=weight,
    tuning=1.345,  # 95 % efficiency at the Gaussian (Zhang 1997; Holland & Welsch 1977)
    libraries={"open3d": LibraryLoss("HuberLoss"), "open3d_tensor": LibraryLoss("HuberLoss")},
    reference="Huber 1964; tuning constant: Holland & Welsch 1977",
    order=1,
))
