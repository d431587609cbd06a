"""Check: the stopping criteria of the loop, shared by our loop and the library backends.

The reasons are ``registration.types.StopReason``; the names below are kept as short aliases.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from .. import lie
from ..types import StopReason

STEP_SIZE = StopReason.STEP_SIZE
COST_CHANGE = StopReason.COST_CHANGE
CYCLE = StopReason.CYCLE
MAX_ITERATIONS = StopReason.MAX_ITERATIONS
TOO_FEW = StopReason.TOO_FEW
SINGULAR = StopReason.SINGULAR
BACKEND = StopReason.BACKEND
BACKEND_NAN = StopReason.BACKEND_NAN
CONVERGED_REASONS = (STEP_SIZE, COST_CHANGE, CYCLE)


class Tolerances(Protocol):
    """The options the criteria read (``ICPConfig`` has them)."""

    translation_tolerance: float | None  # None: not resolved yet (``scene.distances.resolve`` sets it)
    rotation_tolerance: float
    cost_tolerance: float


def translation_tolerance(cfg: Tolerances) -> float:
    """The step tolerance (m); a configuration reaching the loop has it resolved from the scene."""
    t = cfg.translation_tolerance
    if t is None:
        raise ValueError("translation_tolerance: not resolved (scene.distances.resolve sets it from the spacing)")
    return float(t)


def step_sizes(dT: np.ndarray) -> tuple[float, float]:
    """Translation norm (m) and rotation angle (rad) of an increment ``(d+1, d+1)``."""
    if dT.shape[0] == 3:
        return math.hypot(dT[0, 2], dT[1, 2]), abs(math.atan2(dT[1, 0], dT[0, 0]))
    return math.sqrt(dT[0, 3] ** 2 + dT[1, 3] ** 2 + dT[2, 3] ** 2), lie.rotation_angle(dT)


def check(
    dT: np.ndarray, prev_dT: np.ndarray | None, cost: float, prev_cost: float, cfg: Tolerances
) -> tuple[StopReason | None, float, float]:
    """The reason to stop after this iteration (or None to go on), and the step's sizes.

    Step size: both the translation and the rotation of the increment are below their
    tolerances. Cycle: the last two increments cancel (their composition is below the
    tolerances): nearest-neighbour ICP has reached a 2-cycle of the alternation, flipping between
    two correspondence sets, and further iterations would only repeat it. Cost change:
    ``|prev - cost| <= cost_tolerance * prev`` (relative).
    """
    step_t, step_r = step_sizes(dT)
    tol_t = translation_tolerance(cfg)
    if step_t <= tol_t and step_r <= cfg.rotation_tolerance:
        return STEP_SIZE, step_t, step_r
    if prev_dT is not None:
        ct, cr = step_sizes(dT @ prev_dT)
        if ct <= tol_t and cr <= cfg.rotation_tolerance:
            return CYCLE, step_t, step_r
    if np.isfinite(prev_cost) and abs(prev_cost - cost) <= cfg.cost_tolerance * max(prev_cost, 1e-300):
        return COST_CHANGE, step_t, step_r
    return None, step_t, step_r


def fixed_point(dT: np.ndarray | None, cfg: Tolerances) -> StopReason:
    """``STEP_SIZE`` when the increment ``dT`` one more iteration would apply is below the
    tolerances (the pose is a fixed point of the iteration), else ``BACKEND`` (not converged).

    Used for backends that report neither an iteration count nor why they stopped (Open3D).
    """
    if dT is None or not np.all(np.isfinite(dT)):
        return BACKEND
    st, sr = step_sizes(dT)
    return STEP_SIZE if (st <= translation_tolerance(cfg) and sr <= cfg.rotation_tolerance) else BACKEND
