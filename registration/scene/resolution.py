"""The verification's resolution: the length unit its signals count in, from the target's scene profile.

Shared by the diagnostics (``quality.diagnostics``) and the coarse-to-fine guard of the level
backends (``backends.base``), which score poses as the verification does.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..types import RegistrationError

if TYPE_CHECKING:
    from ..config.schema import ICPConfig
    from ..icp.multiscale import Level
    from .profile import SceneProfile

__all__ = ["NOISE_RESOLUTION", "Resolution", "resolution_model", "sensor_origin"]

#: the verification's resolution is never below this many noise sigmas of the target
NOISE_RESOLUTION = 2.0


@dataclass(frozen=True)
class Resolution:
    """The verification's length unit: ``base`` (m), and per point ``at(points)`` when it varies.

    ``at`` maps (n, d) points in the centred target frame to their resolution (m), or is None
    when the resolution is ``base`` everywhere.
    """

    base: float
    at: Callable[[np.ndarray], np.ndarray] | None = None

    def of(self, points: np.ndarray) -> np.ndarray:
        """(n,) the resolution at each of ``points`` (centred target frame)."""
        if self.at is None:
            return np.full(len(points), self.base)
        return self.at(points)


def resolution_model(cfg: ICPConfig, level: Level, target: SceneProfile, sensor: np.ndarray | None) -> Resolution:
    """The verification's resolution at the finest level, from the target's profile.

    ``verify.resolution`` when given; else ``max(voxel, gap(rho), NOISE_RESOLUTION sigma)``: the
    level's voxel size, the target's sampling length at the point's range rho from its sensor
    (``SceneProfile.gap_at``: its median spacing, grown with range for a single-viewpoint target
    whose sensor origin is known, and widened by the gaps between scan rings), and the target's
    measured noise. ``base`` is the resolution at the target's median range.

    Why the ring gaps: two samplings of one surface meet at the sampling's *gaps*, not at its
    densest spacing -- along a LiDAR ring points are 0.17 deg apart, across rings 0.4 deg -- and a
    right alignment of the LiDAR pair at full resolution had 4 % of its points within the median
    spacing against 45 % within the 90th percentile. An even sampling (a voxelised cloud, an object
    scan, a 2D laser) keeps its median spacing at range, as the verification was calibrated.
    """
    given = cfg.verify.resolution
    if given is not None:
        return Resolution(float(given))
    floor = max(float(level.voxel_size or 0.0), NOISE_RESOLUTION * target.noise)
    base = max(floor, float(target.gap_at(target.range_median)))
    if sensor is None or target.growth <= 0.0:
        return Resolution(base if base > 0 else 1.0)
    origin = np.asarray(sensor, dtype=float)

    def at(points: np.ndarray) -> np.ndarray:
        v = points - origin
        return np.maximum(floor, target.gap_at(np.sqrt(np.einsum("ij,ij->i", v, v))))

    return Resolution(base if base > 0 else 1.0, at)


def sensor_origin(cfg: ICPConfig, d: int) -> np.ndarray | None:
    """The target sensor's origin in the target's own frame (``verify.sensor_origin``), or None when unknown."""
    origin = cfg.verify.sensor_origin
    if origin in ("none", "auto"):  # auto: a registration's configuration says frame or none (scene.distances)
        return None
    o = np.zeros(d) if origin == "frame" else np.asarray(origin, dtype=float)
    if o.shape != (d,):
        raise RegistrationError(f"verify.sensor_origin must have {d} coordinates, got {len(o)}")
    return o
