"""Priors added to the Gauss-Newton system of any solver.

* Tikhonov regularisation ``lambda ||xi||^2`` where ``xi = log(T T_init^-1)`` is the whole motion
  away from the initial guess (Tikhonov regularisation; at the first iteration this is exactly
  ``lambda ||xi||^2`` on the step). Regularising the total motion rather than each increment
  gives the loop one fixed objective: a weakly observable direction (along a corridor) stays
  where the initial guess put it instead of drifting a little every iteration.
* A prior pose ``T_prior`` with information ``Omega`` (k x k, in the coordinates of
  ``Result.hessian``): the cost ``||log(T T_prior^-1)||^2_Omega``, linearised to first order as
  ``||xi + e0||^2_Omega`` with ``e0 = log(T T_prior^-1)``: ``H += Omega``, ``g += Omega e0``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .. import lie


def make_prior(
    tikhonov: float,
    init_pose: np.ndarray,
    prior_pose: np.ndarray | None,
    prior_information: np.ndarray | None,
) -> Callable | None:
    """Return ``add(H, g, T) -> (H, g)`` adding the configured terms, or None when there are none.

    ``H`` and ``g`` are the Gauss-Newton system of a left increment of ``T``; all poses in the same
    (centred) coordinates as ``T``.
    """
    if tikhonov <= 0.0 and prior_pose is None:
        return None
    init_inv = lie.inverse(init_pose)
    if prior_pose is not None:
        if prior_information is None:
            raise ValueError("prior_pose needs prior_information (a k x k information matrix)")
        prior_inv = lie.inverse(prior_pose)

    def add(H: np.ndarray, g: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        H = H.copy()
        g = g.copy()
        if tikhonov > 0.0:
            H += tikhonov * np.eye(H.shape[0])
            g += tikhonov * lie.log(T @ init_inv)
        if prior_pose is not None:
            e0 = lie.log(T @ prior_inv)
            H += prior_information
            g += prior_information @ e0
        return H, g

    return add
