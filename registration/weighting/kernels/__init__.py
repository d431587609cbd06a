"""Robust M-estimator kernels as IRLS weights ``w(r) = psi(r) / r``: one module per kernel.

Each module defines one ``Kernel`` and registers it in ``KERNELS``; the configuration schema's
allowed ``kernel`` values, ``registration variants`` and the backends' kernel mappings all read
this registry. A kernel is a small type with its own settings, as small_gicp's robust kernels
(``factors/robust_kernel.hpp``): the weight function, the tuning constant that turns a MAD scale
into the kernel scale, and the loss each library backend implements it with.

Formulas follow Zhang, *Parameter estimation techniques: a tutorial with application to conic
fitting*, IVC 1997, table 1, and Babin et al., *Analysis of robust functions for registration
algorithms*, ICRA 2019. ``c`` is the kernel scale in residual units.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from ...registry import Registry

__all__ = ["KERNELS", "Kernel", "LibraryLoss", "kernel_weights"]


def _same(c: float) -> float:
    return c


@dataclass(frozen=True)
class LibraryLoss:
    """How a library implements a kernel: its loss's name and parameter for our scale ``c``.

    Attributes
    ----------
    loss : str
        The library's loss name (Open3D: ``HuberLoss``, ``GMLoss``, ``GeneralizedLoss``, ...).
    parameter : callable
        ``c -> k``: the loss's parameter for our scale ``c`` (same units).
    shape : float or None
        A second parameter where the loss has one (Open3D tensor ``GeneralizedLoss``'s shape).
    """

    loss: str
    parameter: Callable[[float], float] = _same
    shape: float | None = None


@dataclass(frozen=True)
class Kernel:
    """A robust kernel: ``w(r) = psi(r) / r`` for IRLS.

    Attributes
    ----------
    name : str
        The configuration's ``kernel`` value.
    description : str
        ``rho(r)`` and ``w(r)`` in one line.
    weight : callable or None
        ``(r (K,), c) -> w (K,)`` in [0, 1]; None for ``"none"`` (all weights 1, no scale).
    tuning : float or None
        ``k`` with ``c = k * sigma`` when the scale is estimated from the residuals' MAD sigma.
    libraries : mapping
        Backend name -> ``LibraryLoss``: the backends that can run this kernel, and how.
    reference : str
        Where the formula and the tuning constant come from.
    order : int
        Listing order.
    """

    name: str
    description: str
    weight: Callable[[np.ndarray, float], np.ndarray] | None
    tuning: float | None
    libraries: Mapping[str, LibraryLoss] = field(default_factory=dict)
    reference: str = ""
    order: int = 100

    @property
    def robust(self) -> bool:
        """False for ``"none"`` (plain least squares)."""
        return self.weight is not None


KERNELS: Registry[Kernel] = Registry("kernel", discover=__name__)


def kernel_weights(residuals: np.ndarray, kernel: str, scale: float) -> np.ndarray:
    """IRLS weights of the kernel called ``kernel``.

    Parameters
    ----------
    residuals : (K,) array
        Residuals of the minimised metric (signed or absolute; only ``|r|`` matters).
    kernel : str
        A registered kernel name (``KERNELS.names()``).
    scale : float
        Kernel scale ``c`` (residual units), > 0.

    Returns
    -------
    (K,) array
        Weights in [0, 1].
    """
    weight = KERNELS.get(kernel).weight
    if weight is None:
        return np.ones_like(residuals)
    return weight(residuals, scale)
