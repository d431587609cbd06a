"""Point-to-point ICP: weighted Procrustes by SVD.

Arun, Huang & Blostein, *Least-squares fitting of two 3-D point sets*, PAMI 1987, with the
reflection fix of Umeyama, PAMI 1991. In 2D the rotation is the closed-form angle
``theta = atan2(h12 - h21, h11 + h22)`` for ``H = sum w p' q'^T``: that maximises
``tr(R H) = cos(theta) (h11 + h22) + sin(theta) (h12 - h21)`` (``atan2(h21 - h12, ...)``, which
some texts print, is the angle of ``R^T``).
"""

from __future__ import annotations

import numpy as np

from . import VARIANTS, Variant
from .base import Pairs, Truncation, has_weak_direction, rotation_scales, solve_increment
from .point_to_normal import normal_jacobian


def kabsch_rotation(H: np.ndarray) -> np.ndarray:
    """The rotation ``R`` maximising ``trace(R H)`` for a (3, 3) cross-covariance ``H = sum w p q^T``
    (so that ``q ~ R p``): SVD with the reflection fixed by the determinant (Arun et al., PAMI 1987;
    Umeyama, PAMI 1991)."""
    U, _, Vt = np.linalg.svd(H)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    return Vt.T @ D @ U.T


def procrustes(src: np.ndarray, tgt: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted rigid fit ``argmin sum w_i ||R src_i + t - tgt_i||^2``.

    Parameters
    ----------
    src, tgt : (K, d) arrays
        Paired points.
    w : (K,) array
        Non-negative weights, not all zero.

    Returns
    -------
    (d+1, d+1) array
        The optimal ``[R t]`` as a homogeneous matrix.
    """
    W = float(w.sum())
    ps = w @ src / W
    qs = w @ tgt / W
    P = src - ps
    Q = tgt - qs
    H = (P * w[:, None]).T @ Q  # sum w p' q'^T
    d = src.shape[1]
    if d == 2:
        th = np.arctan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1])
        c, s = np.cos(th), np.sin(th)
        R = np.array([[c, -s], [s, c]])
    else:
        R = kabsch_rotation(H)
    T = np.eye(d + 1)
    T[:d, :d] = R
    T[:d, d] = qs - R @ ps
    return T


class PointToPoint:
    """Euclidean point-to-point metric; closed-form step, Gauss-Newton when a prior is present."""

    name = "point_to_point"
    # not for the metric: for the degeneracy test (``geometry_hessian``)
    needs_normals = True
    scene_from_normals = True
    needs_covariances = False

    def translation_metric(self, pairs: Pairs) -> np.ndarray | None:
        return None

    def residuals(self, pairs: Pairs) -> np.ndarray:
        diff = pairs.src - pairs.tgt
        return np.sqrt(np.einsum("ij,ij->i", diff, diff))

    def linearize(self, pairs: Pairs, w: np.ndarray, r: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        s, e = pairs.src, pairs.src - pairs.tgt
        if s.shape[1] == 2:
            # closed form of sum w J^T J and sum w J^T e for J = [I, J s], J s = (-s_y, s_x)
            W = float(w.sum())
            ws = w @ s
            H = np.array([[W, 0.0, -ws[1]], [0.0, W, ws[0]], [-ws[1], ws[0], float(w @ np.einsum("ij,ij->i", s, s))]])
            we = w @ e
            g = np.array([we[0], we[1], float(w @ (s[:, 0] * e[:, 1] - s[:, 1] * e[:, 0]))])
            return H, g
        # 3D closed form of the same sums for J = [I, -[s]x]: sum w J^T J =
        # [[W I, -[ws]x], [[ws]x, (sum w |s|^2) I - sum w s s^T]], sum w J^T e = (sum w e, sum w s x e)
        W = float(w.sum())
        ws = w @ s
        S = (s * w[:, None]).T @ s
        H = np.zeros((6, 6))
        H[:3, :3] = W * np.eye(3)
        wx = np.array([[0.0, -ws[2], ws[1]], [ws[2], 0.0, -ws[0]], [-ws[1], ws[0], 0.0]])
        H[:3, 3:] = -wx
        H[3:, :3] = wx
        H[3:, 3:] = np.trace(S) * np.eye(3) - S
        g = np.concatenate([w @ e, w @ np.cross(s, e)])
        return H, g

    def geometry_hessian(self, pairs: Pairs, w: np.ndarray) -> np.ndarray | None:
        """The point-to-plane Hessian of the pairs with every weighted pair counted once.

        The point-to-point Hessian is never degenerate in translation (its translation block is
        ``sum(w) I``): nearest neighbours on a sampled wall pin the pose along the wall to the
        sampling pattern, so a corridor's degeneracy is invisible to this metric. The target's
        normals show it (Gelfand et al., 3DIM 2003). None without normals.
        """
        if pairs.tgt_normals is None:
            return None
        A = normal_jacobian(pairs)[w > 0.0]
        return A.T @ A

    def step(self, pairs: Pairs, w: np.ndarray, prior, r: np.ndarray | None = None,
             degeneracy_threshold: float | None = None) -> np.ndarray | None:
        if degeneracy_threshold is not None:
            Hg = self.geometry_hessian(pairs, w)
            L = rotation_scales(pairs.src)
            if Hg is not None and has_weak_direction(Hg, degeneracy_threshold, L):
                # a weak scene: the Gauss-Newton step of the same cost, restricted to what it constrains
                H, g = self.linearize(pairs, w)
                return solve_increment(H, g, prior, Truncation(degeneracy_threshold, L, lambda: Hg, True))
        if prior is None:
            return procrustes(pairs.src, pairs.tgt, w)
        # the closed form has no room for a prior: take the Gauss-Newton step of the same cost
        return solve_increment(*self.linearize(pairs, w), prior,
                               Truncation.for_pairs(degeneracy_threshold, pairs.src))


VARIANTS.register(Variant(
    name="point_to_point",
    description="Euclidean distance between paired points (2D and 3D)",
    solver=PointToPoint,
    dims=(2, 3),
    defaults={"kernel": "huber", "trim_ratio": 0.9},
    reference="Arun, Huang & Blostein, PAMI 1987; Umeyama, PAMI 1991; Besl & McKay, PAMI 1992",
    order=1,
))
