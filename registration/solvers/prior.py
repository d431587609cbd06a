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

import numpy as np

from .. import lie

__all__ = ["PosePrior", "make_prior"]


class PosePrior:
    """The configured prior terms: ``prior(H, g, T) -> (H, g)`` adds them to one Gauss-Newton system.

    Its raw terms are public so that the compiled loop (``_core.run_level``) adds the same terms.

    Parameters
    ----------
    tikhonov : float
        ``lambda`` of the Tikhonov term (0: none).
    init_pose : (d+1, d+1) array
        ``T_init``, the initial guess the Tikhonov term pulls towards (centred frames).
    prior_pose : (d+1, d+1) array or None
        ``T_prior`` (centred frames), or None for no prior pose.
    prior_information : (k, k) array or None
        ``Omega``, the prior pose's information (needed with ``prior_pose``).

    Attributes
    ----------
    tikhonov : float
    init_inv : (d+1, d+1) array
        ``T_init^-1``.
    prior_inv : (d+1, d+1) array or None
        ``T_prior^-1``.
    information : (k, k) array or None
        ``Omega``.
    """

    __slots__ = ("tikhonov", "init_inv", "prior_inv", "information")

    def __init__(self, tikhonov: float, init_pose: np.ndarray, prior_pose: np.ndarray | None,
                 prior_information: np.ndarray | None) -> None:
        if prior_pose is not None and prior_information is None:
            raise ValueError("prior_pose needs prior_information (a k x k information matrix)")
        self.tikhonov = float(tikhonov)
        self.init_inv = lie.inverse(init_pose)
        self.prior_inv = None if prior_pose is None else lie.inverse(prior_pose)
        self.information = None if prior_pose is None else np.asarray(prior_information, dtype=float)

    def __call__(self, H: np.ndarray, g: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(H, g)`` of a left increment of ``T`` ((k, k), (k,)) with the prior terms added (new arrays)."""
        H = H.copy()
        g = g.copy()
        if self.tikhonov > 0.0:
            H += self.tikhonov * np.eye(H.shape[0])
            g += self.tikhonov * lie.log(T @ self.init_inv)
        if self.prior_inv is not None:
            e0 = lie.log(T @ self.prior_inv)
            H += self.information
            g += self.information @ e0
        return H, g


def make_prior(
    tikhonov: float,
    init_pose: np.ndarray,
    prior_pose: np.ndarray | None,
    prior_information: np.ndarray | None,
) -> PosePrior | None:
    """Return ``add(H, g, T) -> (H, g)`` adding the configured terms, or None when there are none.

    ``H`` and ``g`` are the Gauss-Newton system of a left increment of ``T``; all poses in the same
    (centred) coordinates as ``T``. The returned ``PosePrior`` also exposes the raw terms.
    """
    if tikhonov <= 0.0 and prior_pose is None:
        return None
    return PosePrior(tikhonov, init_pose, prior_pose, prior_information)
