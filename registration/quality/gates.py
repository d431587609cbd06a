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
    degenerate_directions: np.ndarray,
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
    if gates.fail_on_degenerate and len(degenerate_directions) > 0:
        what = "; ".join(describe_direction(v) for v in degenerate_directions)
        reasons.append(f"degenerate: the data do not constrain {what}")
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


def describe_direction(v: np.ndarray) -> str:
    """A weak twist direction in words: ``translation along (1.00, 0.00)`` or ``rotation about (0, 0, 1)``.

    ``v`` is a unit twist ``(translation, rotation)`` of ``Diagnostics.degenerate_directions``;
    the larger part names it (a mixed one names both).
    """
    k = v.shape[0]
    d = 2 if k == 3 else 3
    t, r = v[:d], v[d:]
    nt, nr = float(np.linalg.norm(t)), float(np.linalg.norm(r))
    parts = []
    if nt >= 0.1:
        parts.append("translation along (" + ", ".join(f"{round(x / nt, 2) + 0.0:.2f}" for x in t) + ")")
    if nr >= 0.1:
        axis = ", ".join(f"{round(x / nr, 2) + 0.0:.2f}" for x in r)
        parts.append("the rotation" if d == 2 else f"rotation about ({axis})")
    return " with ".join(parts)
