"""Coarse-to-fine: the list of levels the loop runs, coarsest first (lesson, section 7).

For 2D scans the pyramid subsamples both scans by a stride; each level may have its own
correspondence distance and iteration cap. The last level is always the full-resolution run with
the configuration's own values.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Level:
    stride: int
    max_correspondence_distance: float | None
    max_iterations: int


def build_levels(cfg) -> list[Level]:
    """Levels from ``cfg.pyramid`` followed by the full-resolution level."""
    levels = []
    for lv in cfg.pyramid or []:
        levels.append(
            Level(
                stride=lv.stride,
                max_correspondence_distance=(
                    lv.max_correspondence_distance
                    if lv.max_correspondence_distance is not None
                    else cfg.max_correspondence_distance
                ),
                max_iterations=lv.max_iterations or cfg.max_iterations,
            )
        )
    levels.append(Level(1, cfg.max_correspondence_distance, cfg.max_iterations))
    return levels
