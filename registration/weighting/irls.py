"""The IRLS weights of one iteration: the configured kernel at its fixed or MAD-estimated scale."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from .kernels import kernel_weights
from .scale import mad_scale

__all__ = ["irls_weights"]


class KernelOptions(Protocol):
    """The options the weights read (``ICPConfig`` has them)."""

    kernel: str
    kernel_scale: float | None


def irls_weights(r: np.ndarray, cfg: KernelOptions, floor: float) -> tuple[np.ndarray, float | None]:
    """IRLS weights of residuals ``r`` (K,) and the kernel scale used (None without a kernel).

    The scale is ``cfg.kernel_scale`` when set, else the MAD scale of ``r`` (``mad_scale``), at
    least ``floor`` (``kernel_scale_floor``).
    """
    if cfg.kernel == "none":
        return np.ones_like(r), None
    scale = cfg.kernel_scale
    if scale is None:
        scale = mad_scale(r, cfg.kernel, floor)
    return kernel_weights(r, cfg.kernel, scale), scale
