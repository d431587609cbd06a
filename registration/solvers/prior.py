"""Priors added to the Gauss-Newton system of any solver (lesson, section 7).

* Tikhonov damping ``lambda ||xi||^2``: ``H += lambda I``. It pulls each *increment* towards zero,
  so a weakly observable direction (along a corridor) stays where the initial guess put it.
* A prior pose ``T_prior`` with information ``Omega`` (k x k, in the coordinates of
  ``Result.hessian``): the cost ``||log(T T_prior^-1)||^2_Omega``, linearised to first order as
  ``||xi + e0||^2_Omega`` with ``e0 = log(T T_prior^-1)``: ``H += Omega``, ``g += Omega e0``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .. import lie


def make_prior(
    tikhonov: float, prior_pose: np.ndarray | None, prior_information: np.ndarray | None
) -> Callable | None:
    """Return ``add(H, g, T) -> (H, g)`` adding the configured terms, or None when there are none."""
    if tikhonov <= 0.0 and prior_pose is None:
        return None

    def add(H: np.ndarray, g: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        H = H.copy()
        g = g.copy()
        if tikhonov > 0.0:
            H += tikhonov * np.eye(H.shape[0])
        if prior_pose is not None:
            e0 = lie.log(T @ lie.inverse(prior_pose))
            H += prior_information
            g += prior_information @ e0
        return H, g

    return add
