"""Scan-matcher accuracy against reference relations (Kümmerle et al. 2009).

For each relation ``(t1, t2)``, the scan at ``t2`` (source) is registered onto the scan at ``t1``
(target), initialised from odometry; the error is the relative pose
``E = T_ref^-1 @ T_est``, reported as its translation norm (m) and rotation angle (deg).

Selecting nothing (``max_dt`` below every gap, ``limit=0``, or timestamps that name no scan of the
log) is a one-line ``RegistrationError``, and summaries of empty or NaN columns never print numpy
warnings (an empty column's statistics are None).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .config import resolve_config
from .icp.loop import ICP
from .io import read_carmen, read_relations, scan_to_cloud
from .io.scans2d import odometry_T_target_source
from .lie import pose_error
from .types import Cloud, RegistrationError


def _stat(fn: Callable[[np.ndarray], object], x: np.ndarray) -> float | None:
    """``fn(x)`` as a float; None for an empty column, NaN (silently) when the column holds NaN."""
    if x.size == 0:
        return None
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(fn(x))  # type: ignore[arg-type]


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
        """Mean, std, median and max of both errors, plus counts (JSON-ready).

        Statistics of an empty column are None; a NaN error makes its statistics NaN (no warning).
        """
        te, re = self.translation_error, self.rotation_error_deg
        ms = _stat(np.median, self.seconds)
        return {
            "relations": int(te.size),
            "trans_mean_m": _stat(np.mean, te),
            "trans_std_m": _stat(np.std, te),
            "trans_median_m": _stat(np.median, te),
            "trans_max_m": _stat(np.max, te),
            "rot_mean_deg": _stat(np.mean, re),
            "rot_std_deg": _stat(np.std, re),
            "rot_median_deg": _stat(np.median, re),
            "rot_max_deg": _stat(np.max, re),
            "odom_trans_mean_m": _stat(np.mean, self.odometry_translation_error),
            "odom_rot_mean_deg": _stat(np.mean, self.odometry_rotation_error_deg),
            "converged": int(self.converged.sum()),
            "quality_passed": int(self.quality_passed.sum()),
            "median_iterations": _stat(np.median, self.iterations),
            "median_ms": None if ms is None else ms * 1e3,
        }


def evaluate_relations(
    log: str | Path,
    relations: str | Path,
    *,
    config: Any = None,
    variant: str | None = None,
    max_dt: float = 5.0,
    max_range: float = 50.0,
    limit: int | None = None,
    **overrides: Any,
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

    Raises
    ------
    RegistrationError
        For an unreadable log or relations file, or when no relation is left to evaluate (none
        within ``max_dt``, or none whose two timestamps are scans of the log).
    """
    cfg = resolve_config(variant=variant, config=config, **overrides)
    icp = ICP(cfg)
    scans = read_carmen(log)
    by_ts = {round(s.timestamp, 6): s for s in scans}
    every = read_relations(relations)
    rels = [r for r in every if r.t2 - r.t1 <= max_dt]
    if not rels:
        gap = min(r.t2 - r.t1 for r in every)
        raise RegistrationError(f"{relations}: no relation has t2 - t1 <= {max_dt:g} s (the file has "
                                f"{len(every)} relations, the smallest gap is {gap:g} s)")
    if limit is not None:
        rels = rels[:limit]
        if not rels:
            raise RegistrationError(f"{relations}: limit={limit} leaves no relation to evaluate")
    clouds: dict[float, Cloud] = {}

    def cloud(ts: float) -> Cloud:
        key = round(ts, 6)
        if key not in clouds:
            clouds[key] = scan_to_cloud(by_ts[key], max_range=max_range)
        return clouds[key]

    rows = []
    for rel in rels:
        s1, s2 = by_ts.get(round(rel.t1, 6)), by_ts.get(round(rel.t2, 6))
        if s1 is None or s2 is None:
            continue
        T_odo = odometry_T_target_source(s2, s1)  # the later scan (source) onto the earlier
        t0 = time.perf_counter()
        res = icp.register(cloud(rel.t2), cloud(rel.t1), init=T_odo)
        dt = time.perf_counter() - t0
        te, re = pose_error(res.T_target_source, rel.T_t1_t2)
        oe, orr = pose_error(T_odo, rel.T_t1_t2)
        rows.append((rel.t1, rel.t2, te, re, oe, orr, res.iterations, res.converged, res.quality.passed, dt))
    if not rows:
        raise RegistrationError(
            f"{relations}: none of the {len(rels)} selected relations names two scans of {log} (relation "
            f"timestamps must equal FLASER ipc_timestamps to 1e-6 s; the log spans "
            f"{scans[0].timestamp:.6f} .. {scans[-1].timestamp:.6f} s)")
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
