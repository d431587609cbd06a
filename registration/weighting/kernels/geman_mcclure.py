"""Geman-McClure: bounded, redescending (Geman & McClure 1987; Zhang 1997, table 1).

Open3D's ``GMLoss(k)`` weight is ``k / (k + r^2)^2``, ours ``1 / (1 + (r/c)^2)^2`` up to a
constant factor when ``k = c^2``: hence the squared parameter.
"""

import numpy as np

from . import KERNELS, Kernel, LibraryLoss


def weight(r: np.ndarray, c: float) -> np.ndarray:
    """``1 / (1 + (r/c)^2)^2``."""
    return 1.0 / (1.0 + (r / c) ** 2) ** 2


def _squared(c: float) -> float:
    return c * c


KERNELS.register(Kernel(
    name="geman_mcclure",
    description="rho = (r^2/2) / (1 + (r/c)^2); w = 1 / (1 + (r/c)^2)^2",
    weight=weight,
    tuning=2.0,  # no classic constant exists: 2.0 is our choice, not a derived value
    libraries={"open3d": LibraryLoss("GMLoss", _squared), "open3d_tensor": LibraryLoss("GMLoss", _squared)},
    reference="Geman & McClure 1987; Zhang 1997, table 1",
    order=3,
))
