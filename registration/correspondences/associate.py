"""One association at a pose: nearest neighbours within the distance gate, then the 0/1 gates and trimming.

Shared by our loop (every iteration) and the diagnostics (at the final pose), so both see the same
pairs for the same pose.
"""

from __future__ import annotations

from typing import Literal, Protocol

import numpy as np

from ..weighting import normal_gate, trim
from ..weighting.trimming import auto_ratio
from .kdtree import KDTreeMatcher
from .mutual import mutual_mask
from .projective import ProjectiveMatcher, SphericalProjectiveMatcher

__all__ = ["AssociationOptions", "Matcher", "associate", "make_matcher"]


class Matcher(Protocol):
    """A nearest-neighbour index of one target cloud (``KDTreeMatcher``, the projective matchers)."""

    def match(self, query: np.ndarray, max_distance: float | None) -> tuple[np.ndarray, np.ndarray]:
        """``(dist (N,), idx (N,))``: the match of each query point, ``inf`` / ``-1`` where none."""
        ...


class AssociationOptions(Protocol):
    """The options association reads (``ICPConfig`` has them)."""

    correspondence: Literal["kdtree", "projective"]
    projective_window: int
    projective_rows: int
    projective_cols: int
    projective_row_window: int
    threads: int | None
    normal_gate_deg: float | None
    mutual: bool
    trim_ratio: float | Literal["auto"]


def make_matcher(kind: str, target, window: int = 4, sensor_origin=None, cfg=None) -> Matcher:
    """Build the matcher named ``kind`` ("kdtree" or "projective") for a target ``Cloud``, once.

    ``projective`` is beam projection for ordered 2D scans and spherical (range-image) projection
    for 3D clouds, whose image size comes from ``cfg.projective_rows`` / ``cfg.projective_cols``.
    """
    origin = np.zeros(target.dim) if sensor_origin is None else sensor_origin
    if kind == "kdtree":
        return KDTreeMatcher(target.points, threads=None if cfg is None else cfg.threads)
    if kind == "projective":
        if target.dim == 2:
            return ProjectiveMatcher(target, window=window, sensor_origin=origin)
        rows = 64 if cfg is None else cfg.projective_rows
        cols = 1024 if cfg is None else cfg.projective_cols
        row_window = 1 if cfg is None else cfg.projective_row_window
        return SphericalProjectiveMatcher(target, rows, cols, window, row_window, sensor_origin=origin)
    raise ValueError(f"unknown correspondence kind {kind!r}")


def associate(
    matcher: Matcher, src, tgt, T: np.ndarray, dmax: float | None, cfg: AssociationOptions
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Associate and gate at pose ``T``.

    Parameters
    ----------
    matcher : Matcher
        Index of ``tgt``.
    src, tgt : Cloud
        The level's source and target (centred frames; normals when the normal gate is on).
    T : (d+1, d+1) array
        The pose mapping ``src`` into ``tgt``'s frame.
    dmax : float or None
        Distance gate (m).
    cfg : AssociationOptions
        Normal gate, mutual check and trimming settings.

    Returns
    -------
    src_t : (N, d) array
        All source points at ``T``.
    sel : (K,) int array
        Kept source indices (increasing).
    tidx : (K,) int array
        Their target indices.
    """
    d = src.dim
    src_t = src.points @ T[:d, :d].T + T[:d, d]
    dist, idx = matcher.match(src_t, dmax)
    valid = idx >= 0
    if cfg.normal_gate_deg is not None:
        ok = np.zeros_like(valid)
        sel = np.flatnonzero(valid)
        ok[sel] = normal_gate(src.normals[sel] @ T[:d, :d].T, tgt.normals[idx[sel]], cfg.normal_gate_deg)
        valid &= ok
    if cfg.mutual:
        valid &= mutual_mask(src_t, tgt.points, idx)
    sel = np.flatnonzero(valid)
    ratio = auto_ratio(dist[sel]) if cfg.trim_ratio == "auto" else cfg.trim_ratio
    if ratio < 1.0:
        sel = trim(sel, dist[sel], ratio)
    return src_t, sel, idx[sel]
