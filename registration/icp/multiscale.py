"""Coarse-to-fine: the list of levels the loop runs, coarsest first.

For 2D scans the pyramid subsamples both scans by a stride; each level may have its own
correspondence distance and iteration cap. The last level is always the full-resolution run with
the configuration's own values.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..config.schema import ICPConfig


@dataclass(frozen=True)
class Level:
    """One level of the pyramid.

    Attributes
    ----------
    stride : int
        Keep every ``stride``-th point of both clouds (2D scans); 1 keeps all.
    voxel_size : float or None
        Voxel downsampling of both clouds (m); None: none.
    max_correspondence_distance : float or None
        Distance gate (m); None: no gate.
    max_iterations : int
        Iteration cap of the level.
    """

    stride: int
    voxel_size: float | None
    max_correspondence_distance: float | None
    max_iterations: int


def build_levels(cfg: ICPConfig) -> list[Level]:
    """Levels from ``cfg.pyramid`` (or a ``voxel_size`` list), the full-resolution level last.

    With ``voxel_size = [v_0, ..., v_n]`` (coarse to fine), level i uses voxels ``v_i`` and the
    correspondence distance ``max_correspondence_distance * v_i / v_n``: the gate grows with the
    voxel size, so a coarse level can pull in a large initial error.
    """
    d_fine, vox = cfg.max_correspondence_distance, cfg.voxel_size
    if d_fine == "auto" or vox == "auto":
        raise ValueError("build_levels: voxel_size / max_correspondence_distance 'auto' are resolved first "
                         "(scene.distances.resolve)")
    if isinstance(vox, list):
        v_fine = vox[-1]
        return [Level(1, v, None if d_fine is None else d_fine * v / v_fine, cfg.max_iterations) for v in vox]
    levels = []
    for lv in cfg.pyramid or []:
        levels.append(
            Level(
                stride=lv.stride,
                voxel_size=lv.voxel_size if lv.voxel_size is not None else vox,
                max_correspondence_distance=(
                    lv.max_correspondence_distance if lv.max_correspondence_distance is not None else d_fine
                ),
                max_iterations=lv.max_iterations or cfg.max_iterations,
            )
        )
    levels.append(Level(1, vox, d_fine, cfg.max_iterations))
    return levels
