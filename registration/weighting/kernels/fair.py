"""Fair: convex, weights fall as ``c / |r|`` like Huber's but smoothly (Fair 1974; Zhang 1997, table 1)."""

import numpy as np

from . import KERNELS, Kernel


def weight(r: np.ndarray, c: float) -> np.ndarray:
    """``1 / (1 + |r| / c)``."""
    return 1.0 / (1.0 + np.abs(r) / c)


KERNELS.register(Kernel(
    name="fair",
    description="rho = c^2 (|r|/c - log(1 + |r|/c)); w = 1 / (1 + |r|/c)",
    weight=weight,
    tuning=1.3998,  # 95 % efficiency at the Gaussian (Zhang 1997)
    libraries={},  # neither Open3D pipeline nor small_gicp has it: their backends refuse it
    reference="Fair, On the robust estimation of econometric models, 1974; Zhang 1997, table 1",
    order=6,
))
