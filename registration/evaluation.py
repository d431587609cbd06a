"""Scan-matcher accuracy against reference relations (Kümmerle et al. 2009).

For each relation ``(t1, t2)``, the scan at ``t2`` (source) is registered onto the scan at ``t1``
(target), initialised from odometry; the error is the relative pose
``E = T_ref^-1 @ T_est``, reported as its translation norm (m) and rotation angle (deg).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import lie
from .config import resolve_config
from .icp.loop import ICP
from .io import read_carmen, read_relations, scan_to_cloud
from .lie import pose_error


@dataclass(frozen=True)
class RelationErrors:
    """Per-relation errors and outcome of a relations benchmark."""

    t1: np.ndarray
    t2: np.ndarray
    translation_error: np.ndarray  # (R,) m
    rotation_error_deg: np.ndarray  # (R,) degrees
    odometry_translation_error: np.ndarray
    odometry_rotation_error_deg: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    quality_passed: np.ndarray
    seconds: np.ndarray

    def summary(self) -> dict:
        """Mean, std, median and max of both errors, plus counts (JSON-ready)."""
        te, re = self.translation_error, self.rotation_error_deg
        return {
            "relations": int(te.size),
            "trans_mean_m": float(te.mean()),
            "trans_std_m": float(te.std()),
            "trans_median_m": float(np.median(te)),
            "trans_max_m": float(te.max()),
            "rot_mean_deg": float(re.mean()),
            "rot_std_deg": float(re.std()),
            "rot_median_deg": float(np.median(re)),
            "rot_max_deg": float(re.max()),
            "odom_trans_mean_m": float(self.odometry_translation_error.mean()),
            "odom_rot_mean_deg": float(self.odometry_rotation_error_deg.mean()),
            "converged": int(self.converged.sum()),
            "quality_passed": int(self.quality_passed.sum()),
            "median_iterations": float(np.median(self.iterations)),
            "median_ms": float(np.median(self.seconds) * 1e3),
        }


def evaluate_relations(
    log: str | Path,
    relations: str | Path,
    *,
    config=None,
    variant: str | None = None,
    max_dt: float = 5.0,
    max_range: float = 50.0,
    limit: int | None = None,
    **overrides,
) -> RelationErrors:
    """Register the scan pairs named by ``relations`` in ``log`` and measure the errors.

    Parameters
    ----------
    log, relations : paths
        A CARMEN log and its relations file (timestamps must match FLASER ``ipc_timestamp``).
    config, variant, **overrides
        As for ``registration.align``.
    max_dt : float
        Only relations with ``t2 - t1 <= max_dt`` seconds.
    max_range : float
        Ranges at or beyond this are no-returns (50 m for ACES, 80 m for Intel).
    limit : int, optional
        Evaluate only the first ``limit`` relations (for quick runs).
    """
    cfg = resolve_config(variant=variant, config=config, **overrides)
    icp = ICP(cfg)
    scans = read_carmen(log)
    by_ts = {round(s.timestamp, 6): s for s in scans}
    rels = [r for r in read_relations(relations) if r.t2 - r.t1 <= max_dt]
    if limit is not None:
        rels = rels[:limit]
    clouds: dict[float, object] = {}

    def cloud(ts):
        key = round(ts, 6)
        if key not in clouds:
            clouds[key] = scan_to_cloud(by_ts[key], max_range=max_range)
        return clouds[key]

    rows = []
    for rel in rels:
        s1, s2 = by_ts.get(round(rel.t1, 6)), by_ts.get(round(rel.t2, 6))
        if s1 is None or s2 is None:
            continue
        T_odo = lie.inverse(s1.T_world_laser) @ s2.T_world_laser
        t0 = time.perf_counter()
        res = icp.register(cloud(rel.t2), cloud(rel.t1), init=T_odo)
        dt = time.perf_counter() - t0
        te, re = pose_error(res.T_target_source, rel.T_t1_t2)
        oe, orr = pose_error(T_odo, rel.T_t1_t2)
        rows.append((rel.t1, rel.t2, te, re, oe, orr, res.iterations, res.converged, res.quality.passed, dt))
    a = np.array(rows, dtype=float).reshape(-1, 10)
    return RelationErrors(
        t1=a[:, 0],
        t2=a[:, 1],
        translation_error=a[:, 2],
        rotation_error_deg=a[:, 3],
        odometry_translation_error=a[:, 4],
        odometry_rotation_error_deg=a[:, 5],
        iterations=a[:, 6].astype(int),
        converged=a[:, 7].astype(bool),
        quality_passed=a[:, 8].astype(bool),
        seconds=a[:, 9],
    )
