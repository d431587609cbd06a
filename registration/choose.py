"""Automatic variant choice from the data's local structure (the usual guidance: point-to-line or
point-to-plane where lines or planes dominate, Censi 2008 and Chen & Medioni 1992; robust
point-to-point elsewhere; Pomerleau et al., *A review of point cloud registration algorithms for
mobile robotics*, FnT Robotics 2015).

2D scans: if line-like structure dominates (most points have a well-defined line normal: the PCA
of their k neighbours is elongated), point-to-line with trimming; otherwise point-to-point with
robust weights. 3D clouds: if local planar structure is available (most neighbourhoods' covariance
eigenvalues are plane-like), point-to-plane; otherwise point-to-point after downsampling.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .preprocess import _neighbours, _pca
from .types import Cloud

# A neighbourhood is "structured" when its smallest covariance eigenvalue is below this share of
# the next one (2D: 1 - lambda_min/lambda_max >= 0.9, a clean line; 3D: lambda_min/lambda_mid
# <= 0.1, a clean plane). Structure "dominates" when at least half the sampled points have it.
_STRUCTURED = 0.1
_DOMINATES = 0.5
_SAMPLE = 5000


@dataclass(frozen=True)
class Choice:
    """A chosen variant and the evidence for it."""

    variant: str
    overrides: dict
    dim: int
    structured_share: float
    reason: str

    def as_dict(self) -> dict:
        return {"variant": self.variant, "overrides": self.overrides, "dim": self.dim,
                "structured_share": self.structured_share, "reason": self.reason}


def structured_share(points: np.ndarray, k: int = 10, seed: int = 0) -> float:
    """Share of (up to 5000 sampled) points whose k-neighbourhood is line-like (2D) / plane-like (3D)."""
    pts = np.asarray(points, dtype=float)
    pts = pts[np.isfinite(pts).all(axis=1) & pts.any(axis=1)]  # no NaN/inf, no (0, 0, 0) no-returns
    if pts.shape[0] < k + 1:
        return 0.0
    nbr = _neighbours(pts, k)
    if pts.shape[0] > _SAMPLE:
        nbr = nbr[np.random.default_rng(seed).choice(pts.shape[0], _SAMPLE, replace=False)]
    evals, _, _ = _pca(pts, nbr)
    ratio = evals[:, 0] / np.maximum(evals[:, 1], 1e-300)
    return float(np.mean(ratio <= _STRUCTURED))


def choose_variant(source: Cloud | np.ndarray, target: Cloud | np.ndarray, k: int = 10) -> Choice:
    """Pick the variant for a pair from the target's local structure (module docstring)."""
    pts = target.points if isinstance(target, Cloud) else np.asarray(target, dtype=float)
    dim = int(pts.shape[1])
    share = structured_share(pts, k)
    if dim == 2:
        if share >= _DOMINATES:
            return Choice("point_to_line", {"trim_ratio": 0.9}, 2, share,
                          f"2D; {share:.0%} of target points lie on lines (>= {_DOMINATES:.0%}): "
                          "point-to-line + trimming")
        return Choice("point_to_point", {"kernel": "cauchy"}, 2, share,
                      f"2D; only {share:.0%} of target points lie on lines: point-to-point + robust weights")
    if share >= _DOMINATES:
        return Choice("point_to_plane", {}, 3, share,
                      f"3D; {share:.0%} of target neighbourhoods are planar (>= {_DOMINATES:.0%}): point-to-plane")
    return Choice("point_to_point", {"kernel": "cauchy"}, 3, share,
                  f"3D; only {share:.0%} of target neighbourhoods are planar: point-to-point + robust weights "
                  "(downsample with voxel_size)")
