"""The solver protocol and the pieces every solver shares.

A solver turns fixed, weighted correspondences into a pose increment. It exposes
``residuals`` (for the kernel weights and trimming statistics), ``linearize`` (the Gauss-Newton
system ``H xi = -g`` of a left increment ``exp(xi) @ T``) and ``step`` (the increment itself).
Because all solvers share ``linearize``, a prior (Tikhonov) is one thing added to ``H`` and ``g``,
and covariance and degeneracy read the same ``H`` for every solver. ``make_pairs`` builds the
``Pairs`` a solver reads from one association, for our loop and the diagnostics alike.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from .. import lie

if TYPE_CHECKING:
    from ..types import Cloud

#: ``(H, g) -> (H, g)``: adds the Tikhonov / prior-pose terms to one Gauss-Newton system
StepPrior = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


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

    __slots__ = ("src", "tgt", "tgt_normals", "info")

    def __init__(self, src: np.ndarray, tgt: np.ndarray, tgt_normals: np.ndarray | None = None,
                 info: np.ndarray | None = None) -> None:
        self.src = src
        self.tgt = tgt
        self.tgt_normals = tgt_normals
        self.info = info


class Solver(Protocol):
    """What the loop needs from a variant."""

    name: str
    needs_normals: bool
    needs_covariances: bool
    #: what the scene constrains is read from ``geometry_hessian`` (target normals), not from the
    #: metric's own Hessian
    scene_from_normals: bool

    def translation_metric(self, pairs: Pairs) -> np.ndarray | None:
        """``(K, d, d)`` matrices ``A_j`` of the translation rows of the normal equations,
        ``sum_j w_j A_j (q_j - R p_j - t) = 0``, or None for the identity (point-to-point)."""

    def residuals(self, pairs: Pairs) -> np.ndarray:
        """(K,) residuals of the minimised metric (metres; Mahalanobis norm for GICP)."""

    def geometry_hessian(self, pairs: Pairs, w: np.ndarray) -> np.ndarray | None:
        """The Hessian that says what the scene constrains, when it is not the metric's own
        (point-to-point: the point-to-plane Hessian of the same pairs); None otherwise."""

    def linearize(self, pairs: Pairs, w: np.ndarray, r: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Gauss-Newton ``(H, g)`` with ``H = J^T W J`` ((k, k)) and ``g = J^T W r`` ((k,)).

        ``r``: the residuals from ``residuals(pairs)`` when the caller has them (saves a pass).
        """

    def step(self, pairs: Pairs, w: np.ndarray, prior: StepPrior | None,
             r: np.ndarray | None = None, degeneracy_threshold: float | None = None) -> np.ndarray | None:
        """The increment ``dT`` ((d+1, d+1)) to apply on the left, ``T <- dT @ T``; None when singular.

        ``degeneracy_threshold``: directions weaker than this (``Truncation``) get no step.
        """


def make_pairs(
    solver: Solver, src: Cloud, tgt: Cloud, src_t: np.ndarray, sel: np.ndarray, tidx: np.ndarray, T: np.ndarray,
    packed: np.ndarray | None = None,
) -> Pairs:
    """The solver's pairs from one association.

    Parameters
    ----------
    solver : Solver
        Whose needs (normals, covariances) decide what is gathered.
    src, tgt : Cloud
        The level's source and target clouds (centred frames).
    src_t : (N, d) array
        Source points transformed by the current pose.
    sel, tidx : (K,) int arrays
        Kept source indices and their matched target indices.
    T : (d+1, d+1) or (d, d) array
        The current pose, or its rotation: only the rotation is used (it rotates the source
        covariances for GICP).
    packed : (M, 2d) array, optional
        Target ``[points | normals]`` side by side: one gather for both (point-to-line/plane).

    Returns
    -------
    Pairs
    """
    d = src_t.shape[1]
    if packed is not None:
        g = packed[tidx]
        return Pairs(src_t[sel], g[:, :d], g[:, d:], None)
    info = None
    if solver.needs_covariances:
        assert tgt.covariances is not None and src.covariances is not None  # the pyramid prepared them
        R = T[:d, :d]
        C = tgt.covariances[tidx] + R @ src.covariances[sel] @ R.T
        # a tiny ridge keeps user-supplied singular covariances (exact planes) invertible;
        # our plane-regularised ones (eigenvalues eps, 1, 1) are far from it
        info = inv_sym(C + 1e-9 * np.eye(d))
    normals = tgt.normals[tidx] if (solver.needs_normals and tgt.normals is not None) else None
    return Pairs(src_t[sel], tgt.points[tidx], normals, info)


def inv_sym(C: np.ndarray) -> np.ndarray:
    """Inverses of a stack of symmetric 2x2 or 3x3 matrices ``(K, d, d)`` by the adjugate formula:
    the same result as ``np.linalg.inv`` for well-conditioned matrices, several times faster."""
    if C.shape[1] == 2:
        a, b, c = C[:, 0, 0], C[:, 0, 1], C[:, 1, 1]
        det = a * c - b * b
        out = np.empty_like(C)
        out[:, 0, 0], out[:, 1, 1] = c / det, a / det
        out[:, 0, 1] = out[:, 1, 0] = -b / det
        return out
    a, b, c = C[:, 0, 0], C[:, 0, 1], C[:, 0, 2]
    e, f, i = C[:, 1, 1], C[:, 1, 2], C[:, 2, 2]
    A = e * i - f * f
    B = c * f - b * i
    Cc = b * f - c * e
    det = a * A + b * B + c * Cc
    out = np.empty_like(C)
    out[:, 0, 0] = A / det
    out[:, 1, 1] = (a * i - c * c) / det
    out[:, 2, 2] = (a * e - b * b) / det
    out[:, 0, 1] = out[:, 1, 0] = B / det
    out[:, 0, 2] = out[:, 2, 0] = Cc / det
    out[:, 1, 2] = out[:, 2, 1] = (b * c - a * f) / det
    return out


def rotation_jacobian(src: np.ndarray) -> np.ndarray:
    """Derivative of ``exp(xi) @ s`` with respect to the rotation part of ``xi``, at ``xi = 0``.

    Returns ``(K, d, r)``: 2D ``J s = (-s_y, s_x)`` (r = 1); 3D ``-[s]x`` (r = 3), so that
    ``delta s = v + (d s / d omega) omega`` (the first-order term of ``exp(xi) s``).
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


def rotation_scales(points: np.ndarray) -> np.ndarray:
    """Lever arm of each rotation axis: RMS distance (m) of ``points`` from the axis through the origin.

    Parameters
    ----------
    points : (K, d) array
        Points in the (centred) frame whose origin the rotations are taken about.

    Returns
    -------
    (r,) array
        2D (r = 1): the RMS radius. 3D (r = 3): the RMS distances from the x, y and z axes. A
        rotation by ``theta`` about axis ``a`` moves the points by ``L_a theta`` metres (RMS), so
        dividing the rotation rows of a Hessian by ``L_a`` makes every direction a length. One
        scale for all three axes would call the roll of a long, narrow tunnel weak.
    """
    k_pts = max(points.shape[0], 1)
    sq = np.einsum("ij,ij->j", points, points) / k_pts  # mean squared coordinate per axis
    if points.shape[1] == 2:
        return np.array([math.sqrt(float(sq.sum()))])
    return np.sqrt(sq.sum() - sq)


@dataclass(frozen=True, slots=True)
class Truncation:
    """Where a solve takes no step: the degeneracy test of ``quality.degeneracy``, applied to the step.

    The system is compared in scaled coordinates ``S^-1 H S^-1`` with ``S = diag(1, .., L_a, ..)``
    (rotation as arc length at the lever arm ``L_a`` of each axis, m), exactly as the diagnostics
    compare it. Directions whose scaled eigenvalue is below ``threshold`` times the largest get no
    step: the step is the least-squares solution restricted to the well-constrained eigenvectors
    (solution remapping, Zhang, Kaess & Singh, *On degeneracy of optimization-based state
    estimation problems*, ICRA 2016), so along a corridor the pose keeps its initial guess instead
    of following noise.

    Which directions are weak is decided on the *geometry* of the pairs (every pair with a nonzero
    weight counted once), not on the kernel's weights: far from the optimum a redescending kernel
    leaves few pairs with weight, and the weighted system can look weak in a direction the scene
    constrains well. The geometry is only computed when the weighted system looks weak.

    Attributes
    ----------
    threshold : float
        Relative scaled eigenvalue under which a direction gets no step (``degeneracy_threshold``).
    rotation_scale : (r,) array
        ``L_a`` (m) per rotation axis (``rotation_scales`` of the paired source points).
    geometry : callable or None
        ``() -> (k, k)`` Hessian of the same pairs with unit weights (where the weight is nonzero).
        None: the weighted system decides.
    """

    threshold: float
    rotation_scale: np.ndarray
    geometry: Callable[[], np.ndarray] | None = None
    #: decide on ``geometry`` even when the weighted system looks well constrained (point-to-point,
    #: whose own Hessian never looks weak)
    always_geometry: bool = False

    @staticmethod
    def for_pairs(threshold: float | None, src: np.ndarray,
                  geometry: Callable[[], np.ndarray] | None = None) -> Truncation | None:
        """The truncation for pairs whose transformed source points are ``src`` ((K, d), centred)."""
        if threshold is None or src.shape[0] == 0:
            return None
        return Truncation(threshold, rotation_scales(src), geometry)


MIN_LEVER_ARM = 1e-150
"""Floor of the lever arms (m): far below any scene, above float64's underflow once squared."""


def twist_scales(k: int, rotation_scale: np.ndarray | float) -> np.ndarray:
    """``diag(S)`` for a twist of ``k`` coordinates: 1 for translation, the lever arms (m) for rotation.

    ``S^-1 H S^-1`` compares every direction as a length (``rotation_scales``); the lever arms are
    floored at :data:`MIN_LEVER_ARM` only so that a cloud on its rotation centre does not divide
    by zero: a fixed floor in metres (it was 1e-9 m) made every rotation of a nanometre-scale scene
    look degenerate.
    """
    s = np.ones(k)
    s[2 if k == 3 else 3:] = np.maximum(np.asarray(rotation_scale, dtype=float), MIN_LEVER_ARM)
    return s


def has_weak_direction(H: np.ndarray, threshold: float, L: np.ndarray) -> bool:
    """Whether the scaled ``H`` (``Truncation``'s scaling) has an eigenvalue below ``threshold`` of its largest."""
    s = twist_scales(H.shape[0], L)
    Hs = H / np.outer(s, s)
    k = H.shape[0]
    if k == 3:  # the eigenvalue-free bound of ``_solve3``: l1 / l3 >= 4 det / tr^3
        tr = float(np.trace(Hs))
        if tr > 0.0 and 4.0 * float(np.linalg.det(Hs)) >= threshold * tr**3:
            return False
    lam = np.linalg.eigvalsh(Hs)
    return not lam[-1] > 0.0 or bool(lam[0] < threshold * lam[-1])


def _solve3(H: np.ndarray, g: np.ndarray, threshold: float, L: float) -> tuple[float, float, float] | None:
    """``-H^-1 g`` for a well-conditioned symmetric 3x3 by Cramer's rule on Python floats (the 2D
    hot path: a numpy call costs more than the arithmetic). None unless the scaled system is
    certainly better conditioned than ``threshold``, so the caller takes the eigen path.

    The test needs no eigenvalues: for the scaled matrix (``S = diag(1, 1, L)``), with eigenvalues
    ``l1 <= l2 <= l3``, ``l2 l3 <= tr^2 / 4`` and ``l3 <= tr``, so ``l1 / l3 >= 4 det / tr^3``.
    """
    (a, b, c), (_, e, f), (_, _, i) = H.tolist()
    g0, g1, g2 = g.tolist()
    if not (a > 0.0 and e > 0.0 and i > 0.0):
        return None
    A = e * i - f * f
    B = c * f - b * i
    C = b * f - c * e
    det = a * A + b * B + c * C
    # the scaled matrix has det / L^2 and trace a + e + i / L^2
    tr = a + e + i / (L * L)
    if not det > threshold * 0.25 * tr**3 * L * L or not math.isfinite(det):
        return None
    D = a * i - c * c
    E = b * c - a * f
    F = a * e - b * b
    return (
        -(A * g0 + B * g1 + C * g2) / det,
        -(B * g0 + D * g1 + E * g2) / det,
        -(C * g0 + E * g1 + F * g2) / det,
    )


def solve_increment(H: np.ndarray, g: np.ndarray, prior: StepPrior | None,
                    truncation: Truncation | None = None) -> np.ndarray | None:
    """Solve ``(H + H_p) xi = -(g + g_p)`` and return ``exp(xi)``; None when the system is unusable.

    Parameters
    ----------
    H, g : (k, k), (k,) arrays
        The Gauss-Newton system of a left increment (``Solver.linearize``).
    prior : callable or None
        ``(H, g) -> (H, g)`` adding the Tikhonov / prior-pose terms.
    truncation : Truncation, optional
        Directions that the data and the prior together do not constrain (scaled eigenvalue
        below ``truncation.threshold`` of the largest) get no step. Without it only numerically
        singular directions (below ``1e-10``) are left out: the minimum-norm least-squares
        solution instead of a random one.
    """
    H_data = H
    if prior is not None:
        H, g = prior(H, g)
    k = H.shape[0]
    if truncation is None:
        thr, L, geometry, always = 1e-10, np.ones(1 if k == 3 else 3), None, False
    else:
        thr, L = truncation.threshold, np.maximum(truncation.rotation_scale, MIN_LEVER_ARM)
        geometry, always = truncation.geometry, truncation.always_geometry
    if k == 3 and not always:
        xi3 = _solve3(H, g, thr, float(L[0]))
        if xi3 is not None:
            return lie.exp_se2(xi3)
    if not np.all(np.isfinite(H)) or not np.all(np.isfinite(g)):
        return None
    # scaled system (S^-1 H S^-1) y = -S^-1 g with xi = S^-1 y
    s = twist_scales(k, L)
    ss = np.outer(s, s)
    Hs, gs = H / ss, g / s
    if not always:
        try:
            lam, V = np.linalg.eigh(Hs)
        except np.linalg.LinAlgError:
            return None
        top = lam[-1]
        if not top > 0.0 or not np.isfinite(top):
            return None
        weak = lam <= thr * top
        if not (weak.any() and geometry is not None):
            # no step along the weak eigenvectors
            inv = np.where(weak, 0.0, 1.0 / np.where(lam > 0.0, lam, 1.0))
            return lie.exp(-(V @ (inv * (V.T @ gs))) / s)
    assert geometry is not None
    # weak by the weights (or point-to-point's own Hessian, which never is): decide on the
    # geometry, plus the prior's own terms
    return lie.exp(_restricted_solve(Hs, gs, (geometry() + (H - H_data)) / ss, thr) / s)


def _restricted_solve(Hs: np.ndarray, gs: np.ndarray, Hg: np.ndarray, threshold: float) -> np.ndarray:
    """``y`` minimising the scaled system ``Hs y = -gs`` on the span ``U`` of ``Hg``'s strong eigenvectors.

    ``(U^T Hs U) a = -U^T gs``, ``y = U a``; a direction of ``Hg`` is strong when its eigenvalue is
    above ``threshold`` times the largest.
    """
    lam_g, V = np.linalg.eigh(Hg)
    U = V[:, lam_g > threshold * lam_g[-1]]
    lr, Vr = np.linalg.eigh(U.T @ Hs @ U)
    inv = np.where(lr > 1e-10 * lr[-1], 1.0 / np.where(lr > 0.0, lr, 1.0), 0.0) if lr.size else lr
    return -(U @ (Vr @ (inv * (Vr.T @ (U.T @ gs)))))
