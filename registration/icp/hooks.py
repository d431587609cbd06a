"""The hooks the loop calls while it runs (the inspector protocol), and a null inspector that does nothing."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from ..types import Cloud, Result


@dataclass(frozen=True)
class IterationState:
    """What an inspector sees after each iteration (all in the target frame, not centred).

    Attributes
    ----------
    level, iteration : int
        Pyramid level and the iteration's index within the whole run.
    T_target_source : (d+1, d+1) array
        Pose after this iteration's update.
    source_indices, target_indices : (K,) int arrays
        The pairs used in this iteration (into the level's source and target clouds).
    weights : (K,) array
        Their final weights (kernel x gates).
    residuals : (K,) array
        Their residuals in the minimised metric before the update.
    cost, kernel_scale, step_translation, step_rotation : float
        As in ``IterationRecord``.
    """

    level: int
    iteration: int
    T_target_source: np.ndarray
    source_indices: np.ndarray
    target_indices: np.ndarray
    weights: np.ndarray
    residuals: np.ndarray
    cost: float
    kernel_scale: float | None
    step_translation: float
    step_rotation: float


class Inspector(Protocol):
    """Receives the loop's progress. Implementations must not modify what they are given."""

    def on_level(self, level: int, source: Cloud, target: Cloud, *, source_centroid: np.ndarray | None = None,
                 target_centroid: np.ndarray | None = None) -> None:
        """A pyramid level starts. ``source`` / ``target`` are the level's clouds, *centred*: add
        ``source_centroid`` / ``target_centroid`` to get them back in their own frames."""

    def on_iteration(self, state: IterationState) -> None: ...

    def on_result(self, result: Result) -> None: ...


class NullInspector:
    """The default inspector: does nothing (``ICP`` drops it, so the loop builds no states for it)."""

    def on_level(self, level: int, source: Cloud, target: Cloud, *, source_centroid: np.ndarray | None = None,
                 target_centroid: np.ndarray | None = None) -> None:
        pass

    def on_iteration(self, state: IterationState) -> None:
        pass

    def on_result(self, result: Result) -> None:
        pass
