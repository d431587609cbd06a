"""Check: the stopping criteria of the loop (lesson, flowchart step H)."""

from __future__ import annotations

import numpy as np

from .. import lie

STEP_SIZE = "step_size"
COST_CHANGE = "cost_change"
MAX_ITERATIONS = "max_iterations"
TOO_FEW = "too_few_correspondences"
SINGULAR = "singular_system"
CONVERGED_REASONS = (STEP_SIZE, COST_CHANGE)


def step_sizes(dT: np.ndarray) -> tuple[float, float]:
    """Translation norm (m) and rotation angle (rad) of an increment."""
    d = dT.shape[0] - 1
    return float(np.linalg.norm(dT[:d, d])), lie.rotation_angle(dT)


def check(step_t: float, step_r: float, cost: float, prev_cost: float, cfg) -> str | None:
    """The reason to stop after this iteration, or None to go on.

    Step size: both the translation and the rotation of the increment are below their
    tolerances. Cost change: ``|prev - cost| <= cost_tolerance * prev`` (relative).
    """
    if step_t <= cfg.translation_tolerance and step_r <= cfg.rotation_tolerance:
        return STEP_SIZE
    if np.isfinite(prev_cost) and abs(prev_cost - cost) <= cfg.cost_tolerance * max(prev_cost, 1e-300):
        return COST_CHANGE
    return None
