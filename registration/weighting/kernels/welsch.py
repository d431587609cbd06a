"""Welsch (Leclerc): Gaussian weights (Dennis & Welsch 1978; Zhang 1997, table 1).

Open3D's legacy pipeline has no counterpart. Its tensor pipeline's ``GeneralizedLoss`` (Barron,
*A general and adaptive robust loss function*, CVPR 2019) tends to Welsch as its shape goes to
-infinity: below -1e7 Open3D evaluates that limit, ``exp(-(r/k)^2 / 2)``, which is ours for
``k = c / sqrt(2)``.
"""

import math

import numpy as np

from . import KERNELS, Kernel, LibraryLoss


def weight(r: np.ndarray, c: float) -> np.ndarray:
    """``exp(-(r/c)^2)``."""
    return np.exp(-((r / c) ** 2))


def _barron_scale(c: float) -> float:
    return c / math.sqrt(2.0)


KERNELS.register(Kernel(
    name="welsch",
    description="rho = c^2/2 (1 - exp(-(r/c)^2)); w = exp(-(r/c)^2)",
    weight=weight,
    tuning=2.9846,  # 95 % efficiency at the Gaussian (Zhang 1997)
    libraries={"open3d_tensor": LibraryLoss("GeneralizedLoss", _barron_scale, shape=-1e8)},
    reference="Dennis & Welsch 1978; Zhang 1997, table 1",
    order=5,
))
