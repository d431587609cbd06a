"""The solver protocol and the pieces every solver shares.

A solver turns fixed, weighted correspondences into a pose increment. It exposes
``residuals`` (for the kernel weights and trimming statistics), ``linearize`` (the Gauss-Newton
system ``H xi = -g`` of a left increment ``exp(xi) @ T``) and ``step`` (the increment itself).
Because all solvers share ``linearize``, a prior (Tikhonov) is one thing added to ``H`` and ``g``,
and covariance and degeneracy read the same ``H`` for every solver.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .. import lie


@dataclass(frozen=True)
class Pairs:
    """Fixed correspondences handed to a solver, all in the (centred) target frame.

    Attributes
    ----------
    src : (K, d) array
        Source points transformed by the current pose.
    tgt : (K, d) array
        Matched target points.
    tgt_normals : (K, d) array or None
        Unit normals at the matched target points.
    info : (K, d, d) array or None
        GICP: per-pair information matrices ``(C_q + R C_p R^T)^-1``.
    """

    src: np.ndarray
    tgt: np.ndarray
    tgt_normals: np.ndarray | None = None
    info: np.ndarray | None = None


class Solver(Protocol):
    """What the loop needs from a variant."""

    name: str
    needs_normals: bool
    needs_covariances: bool

    def residuals(self, pairs: Pairs) -> np.ndarray:
        """(K,) residuals of the minimised metric (metres; Mahalanobis norm for GICP)."""

    def linearize(self, pairs: Pairs, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gauss-Newton ``(H, g)`` with ``H = J^T W J`` ((k, k)) and ``g = J^T W r`` ((k,))."""

    def step(self, pairs: Pairs, w: np.ndarray, prior) -> np.ndarray:
        """The increment ``dT`` ((d+1, d+1)) to apply on the left: ``T <- dT @ T``."""


def rotation_jacobian(src: np.ndarray) -> np.ndarray:
    """Derivative of ``exp(xi) @ s`` with respect to the rotation part of ``xi``, at ``xi = 0``.

    Returns ``(K, d, r)``: 2D ``J s = (-s_y, s_x)`` (r = 1); 3D ``-[s]x`` (r = 3), so that
    ``delta s = v + (d s / d omega) omega`` (lesson, section 4).
    """
    if src.shape[1] == 2:
        return np.stack([-src[:, 1], src[:, 0]], axis=1)[:, :, None]
    x, y, z = src[:, 0], src[:, 1], src[:, 2]
    zero = np.zeros_like(x)
    # -[s]x = [[0, z, -y], [-z, 0, x], [y, -x, 0]]
    return np.stack(
        [np.stack([zero, z, -y], 1), np.stack([-z, zero, x], 1), np.stack([y, -x, zero], 1)], axis=1
    )


def point_jacobian(src: np.ndarray) -> np.ndarray:
    """Jacobian ``(K, d, k)`` of the transformed point with respect to the twist ``(v, omega)``."""
    k_pts, d = src.shape
    J = np.empty((k_pts, d, lie.dof(d)))
    J[:, :, :d] = np.eye(d)
    J[:, :, d:] = rotation_jacobian(src)
    return J


def solve_increment(H: np.ndarray, g: np.ndarray, prior) -> np.ndarray | None:
    """Solve ``(H + H_p) xi = -(g + g_p)`` and return ``exp(xi)``; None when the system is singular.

    ``prior`` is a callable ``(H, g) -> (H, g)`` adding the Tikhonov / prior-pose terms, or None.
    A rank-deficient system (a corridor without a prior) is solved in the least-squares sense with
    the minimum-norm increment, so weak directions receive no step instead of a random one.
    """
    if prior is not None:
        H, g = prior(H, g)
    if not (np.all(np.isfinite(H)) and np.all(np.isfinite(g))):
        return None
    ev = np.linalg.eigvalsh(H)
    if ev[-1] <= 0.0:
        return None
    if ev[0] > 1e-10 * ev[-1]:
        xi = -np.linalg.solve(H, g)
    else:
        xi = -np.linalg.lstsq(H, g, rcond=1e-10)[0]
    return lie.exp(xi)
