"""No kernel: plain least squares, every weight 1."""

from . import KERNELS, Kernel

KERNELS.register(Kernel(
    name="none",
    description="plain least squares: rho = r^2/2, w = 1",
    weight=None,
    tuning=None,
    libraries={},  # every backend runs plain least squares without a loss
    order=0,
))
