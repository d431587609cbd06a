"""Geometric gates beyond the distance gate (which the matchers apply while searching)."""

from __future__ import annotations

import numpy as np


def normal_gate(
    source_normals_t: np.ndarray, target_normals: np.ndarray, max_angle_deg: float
) -> np.ndarray:
    """Normal-compatibility gate ``|n_s . n_t| >= cos(theta_max)`` (Pulli, *Multiview registration for
    large data sets*, 3DIM 1999; Rusinkiewicz & Levoy 2001).

    Parameters
    ----------
    source_normals_t : (K, d) array
        Source normals rotated into the target frame.
    target_normals : (K, d) array
        Normals of the matched target points.
    max_angle_deg : float
        Largest accepted angle between the (unoriented) normals, degrees.

    Returns
    -------
    (K,) bool array
    """
    cos = np.abs(np.einsum("ij,ij->i", source_normals_t, target_normals))
    return cos >= np.cos(np.deg2rad(max_angle_deg)) - 1e-12  # cos(90 deg) is 6e-17, not 0
