"""The IRLS weights of one iteration: the configured kernel at its fixed or MAD-estimated scale."""

from __future__ import annotations

import numpy as np

from .kernels import KERNELS
from .scale import mad_sigma

__all__ = ["IRLS"]


class IRLS:
    """The configured kernel, looked up once: the weights and the scale of one iteration's residuals.

    Parameters
    ----------
    kernel : str
        A registered kernel name (``KERNELS``).
    fixed_scale : float or None
        ``cfg.kernel_scale``: used as is; None re-estimates the scale from each iteration's
        residuals (``mad_scale``).
    """

    __slots__ = ("_weight", "_tuning", "_fixed")

    def __init__(self, kernel: str, fixed_scale: float | None) -> None:
        k = KERNELS.get(kernel)
        self._weight = k.weight
        self._tuning = 1.0 if k.tuning is None else k.tuning
        self._fixed = fixed_scale

    def __call__(self, r: np.ndarray, floor: float) -> tuple[np.ndarray, float | None]:
        """``(w (K,), scale)`` for residuals ``r`` (K,); the scale is at least ``floor`` (``kernel_scale_floor``)."""
        if self._weight is None:
            return np.ones_like(r), None
        scale = self._fixed
        if scale is None:
            scale = max(self._tuning * mad_sigma(r), floor, 1e-12)
        return self._weight(r, scale), scale

