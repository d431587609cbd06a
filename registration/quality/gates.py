"""Quality gates: pass or fail, and one reason per failed gate (the figures are ``Diagnostics``')."""

from __future__ import annotations

import numpy as np

from .. import lie
from ..config.schema import QualityGates
from ..types import QualityVerdict


def evaluate_gates(
    gates: QualityGates,
    *,
    n_inliers: int,
    fitness: float,
    rmse: float,
    condition_number: float,
    n_degenerate: int,
    T_init: np.ndarray,
    T_final: np.ndarray,
) -> QualityVerdict:
    """Check a result against the configured gates; every failing gate adds one reason."""
    reasons: list[str] = []
    if gates.min_inliers is not None and n_inliers < gates.min_inliers:
        reasons.append(f"too few inliers: {n_inliers} < {gates.min_inliers}")
    if gates.min_fitness is not None and fitness < gates.min_fitness:
        reasons.append(f"fitness {fitness:.3f} < {gates.min_fitness}")
    if gates.max_rmse is not None and not rmse <= gates.max_rmse:
        reasons.append(f"inlier RMSE {rmse:.4g} > {gates.max_rmse}")
    if gates.max_condition_number is not None and not condition_number <= gates.max_condition_number:
        reasons.append(f"condition number {condition_number:.3g} > {gates.max_condition_number:.3g}")
    if gates.fail_on_degenerate and n_degenerate > 0:
        reasons.append(f"degenerate: {n_degenerate} weakly constrained direction(s)")
    jump = lie.inverse(T_init) @ T_final
    d = jump.shape[0] - 1
    if gates.max_translation is not None:
        dt = float(np.linalg.norm(jump[:d, d]))
        if dt > gates.max_translation:
            reasons.append(f"jump from the initial guess {dt:.3g} m > {gates.max_translation} m")
    if gates.max_rotation_deg is not None:
        dr = float(np.degrees(lie.rotation_angle(jump)))
        if dr > gates.max_rotation_deg:
            reasons.append(f"rotation from the initial guess {dr:.3g} deg > {gates.max_rotation_deg} deg")
    return QualityVerdict(passed=not reasons, reasons=tuple(reasons))
