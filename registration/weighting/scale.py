"""The kernel scale: re-estimated from the residuals (MAD), with a floor that anneals from the voxel size."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from .kernels import KERNELS

__all__ = ["kernel_scale_floor", "mad_scale", "mad_sigma"]

# 1 / Phi^-1(3/4): makes the median absolute deviation a consistent estimator of a Gaussian sigma.
_MAD_TO_SIGMA = 1.482602218505602


class ScaleOptions(Protocol):
    """The options the floor reads (``ICPConfig`` has them)."""

    kernel_scale_min: float | None
    kernel_scale_anneal: bool | None


def mad_scale(residuals: np.ndarray, kernel: str, floor: float = 0.0) -> float:
    """Kernel scale re-estimated from the residuals: ``k * 1.4826 * median(|r|)``, at least ``floor``.

    ``k`` is the kernel's tuning constant (``Kernel.tuning``). The median of ``|r|`` (zero-centred
    MAD) is used because ICP residuals are centred on zero at the solution; see Bergström &
    Edlund, *Robust registration of point sets using iteratively reweighted least squares*,
    Comput. Optim. Appl. 2014.
    """
    tuning = KERNELS.get(kernel).tuning
    return max((1.0 if tuning is None else tuning) * mad_sigma(residuals), floor, 1e-12)


def mad_sigma(residuals: np.ndarray) -> float:
    """``1.4826 * median(|r|)``: a Gaussian sigma consistent estimate from the residuals (0 for none)."""
    if residuals.size == 0:
        return 0.0
    a = np.abs(residuals)
    m = a.size // 2
    part = np.partition(a, [m - 1, m] if a.size % 2 == 0 else m)
    med = part[m] if a.size % 2 else 0.5 * (part[m - 1] + part[m])
    return _MAD_TO_SIGMA * float(med)


def kernel_scale_floor(cfg: ScaleOptions, voxel: float | None) -> tuple[float, float]:
    """Floors of the MAD kernel scale at a level with voxels of ``voxel`` (m; None: not voxelised).

    Returns ``(start, end)``: the loop's first level anneals its floor from ``start`` to ``end``,
    halving it every iteration (graduated robustness, as in graduated non-convexity: Yang et al.,
    *Graduated non-convexity for robust spatial perception*, RA-L 2020); later levels, and the
    diagnostics, use ``end``. ``end`` is ``cfg.kernel_scale_min`` (a registration derives it from
    the clouds' measured noise, ``scene.distances``; 5 mm for a configuration used outside one);
    ``start`` is the voxel size when that is larger and annealing is on
    (``cfg.kernel_scale_anneal``, by default: unless ``kernel_scale_min`` was given), else ``end``.

    Why: far from the solution the MAD of the many pairs that already fit (the ground) sets a
    scale of millimetres, and IRLS then treats every wall still a metre from its place as an
    outlier and crawls (weights ~ c / |r|, an L1 regime); residuals below the sampling resolution
    are no evidence of an outlier. docs/measurements.md ("The loop") has the measurements behind
    the choice of the voxel size as the starting floor.
    """
    end = 0.005 if cfg.kernel_scale_min is None else cfg.kernel_scale_min
    anneal = cfg.kernel_scale_anneal if cfg.kernel_scale_anneal is not None else cfg.kernel_scale_min is None
    if not anneal or voxel is None:
        return end, end
    return max(end, float(voxel)), end
