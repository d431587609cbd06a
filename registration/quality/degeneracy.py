"""Degeneracy detection from the Gauss-Newton Hessian.

The raw ``H`` mixes units (translation in m, rotation in rad), so its condition number depends on
the scene's size. We compare eigenvalues of the *scaled* Hessian ``S^-1 H S^-1`` with
``S = diag(1, ..., L_a, ...)``, where ``L_a`` is the lever arm of rotation axis ``a``: the RMS
distance of the aligned source points from that axis through the rotation centre
(``solvers.base.rotation_scales``). A rotation of ``theta`` about ``a`` then counts as an arc
length ``L_a theta`` in metres. A direction whose scaled
eigenvalue is below ``threshold * lambda_max`` is weakly constrained (Gelfand et al., *Geometrically
stable sampling for the ICP algorithm*, 3DIM 2003; Zhang et al., *On degeneracy of
optimization-based state estimation problems*, ICRA 2016).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..solvers.base import twist_scales


@dataclass(frozen=True)
class Degeneracy:
    """Eigen-analysis of a Hessian; see ``Result`` for the meaning of each field."""

    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    condition_number: float
    degenerate_directions: np.ndarray
    #: eigenvalues (ascending) and unit eigenvectors (columns) of the scaled Hessian ``S^-1 H S^-1``
    scaled_eigenvalues: np.ndarray
    scaled_eigenvectors: np.ndarray
    #: (k,) bool: which scaled eigenvectors are weak (below ``threshold`` of the largest)
    weak: np.ndarray
    #: (k,) the diagonal of ``S``: 1 for translation, the lever arms ``L_a`` for rotation
    scale: np.ndarray

    @property
    def rotation_scale(self) -> np.ndarray:
        """(r,) the lever arms ``L_a`` (m): the rotation part of ``scale``."""
        return self.scale[2 if self.scale.shape[0] == 3 else 3:]


def analyse_degeneracy(H: np.ndarray, rotation_scale: np.ndarray | float, threshold: float) -> Degeneracy:
    """Eigenvalues, condition number and weak directions of a ``(k, k)`` Hessian.

    Parameters
    ----------
    H : (k, k) array
        ``J^T W J`` in twist coordinates ``(translation, rotation)``.
    rotation_scale : (r,) array or float
        ``L_a`` (m) per rotation axis (r = 1 in 2D, 3 in 3D; a float for all axes): the lengths that
        convert radians to metres for the comparison.
    threshold : float
        Relative eigenvalue below which a direction is degenerate.
    """
    k = H.shape[0]
    evals, evecs = np.linalg.eigh(H)
    s = twist_scales(k, rotation_scale)
    Hs = H / np.outer(s, s)
    sev, svec = np.linalg.eigh(Hs)
    top = float(sev[-1])
    if top <= 0.0:
        cond = float("inf")
        weak = np.ones(k, dtype=bool)
    else:
        low = float(sev[0])
        cond = float("inf") if low <= top * 1e-15 else top / low
        weak = sev < threshold * top
    # back to twist coordinates: a unit scaled direction a has twist xi = S^-1 a
    dirs = (svec[:, weak] / s[:, None]).T
    if dirs.size:
        dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    return Degeneracy(
        eigenvalues=evals,
        eigenvectors=evecs,
        condition_number=cond,
        degenerate_directions=dirs.reshape(-1, k),
        scaled_eigenvalues=sev,
        scaled_eigenvectors=svec,
        weak=weak,
        scale=s,
    )
