"""Projective correspondences for ordered 2D scans (lesson, section 7).

Each transformed source point is projected into the target scan's beam geometry: its bearing in
the target sensor frame gives a beam number, and the nearest target point among the beams within
``window`` either side is taken. O(N * (2 window + 1)) per iteration, with no tree.
"""

from __future__ import annotations

import numpy as np

from ..types import Cloud, RegistrationError


class ProjectiveMatcher:
    """Match by beam projection into an ordered 2D target scan.

    Parameters
    ----------
    target : Cloud
        An ordered 2D scan with ``beam_index``, ``angle_min`` and ``angle_increment`` set, its
        points in its own sensor frame (the target frame).
    window : int
        Beams searched either side of the projected beam.
    sensor_origin : (2,) array
        Where the target sensor sits in the coordinates of ``target.points`` (the origin, unless
        the points were shifted, e.g. centred, before matching).
    """

    def __init__(self, target: Cloud, window: int = 4, sensor_origin=(0.0, 0.0)) -> None:
        if (
            target.dim != 2
            or target.beam_index is None
            or target.angle_min is None
            or not target.angle_increment
        ):
            raise RegistrationError(
                "projective correspondences need an ordered 2D target scan with beam angles "
                "(beam_index, angle_min, angle_increment); use correspondence='kdtree'"
            )
        self.points = np.asarray(target.points)
        self.origin = np.asarray(sensor_origin, dtype=float)
        self.angle_min = float(target.angle_min)
        self.inc = float(target.angle_increment)
        n_beams = int(target.beam_index.max()) + 1
        # lookup table beam -> point index, padded by `window` on both sides so no clipping is needed
        self.window = int(window)
        table = np.full(n_beams + 2 * self.window, -1, dtype=np.int64)
        table[target.beam_index + self.window] = np.arange(len(target))
        self.table = table
        self.n_beams = n_beams
        self.offsets = np.arange(-self.window, self.window + 1)

    def match(self, query: np.ndarray, max_distance: float | None) -> tuple[np.ndarray, np.ndarray]:
        """Projective match of each query point; same return convention as ``KDTreeMatcher.match``."""
        rel = query - self.origin
        bearing = np.arctan2(rel[:, 1], rel[:, 0])
        beam = np.rint((bearing - self.angle_min) / self.inc).astype(np.int64)
        n = query.shape[0]
        dist = np.full(n, np.inf)
        idx = np.full(n, -1, dtype=np.int64)
        inside = (beam >= 0) & (beam < self.n_beams)
        if not inside.any():
            return dist, idx
        qi = np.flatnonzero(inside)
        cand = self.table[beam[qi, None] + self.window + self.offsets[None, :]]  # (n_in, 2w+1)
        has = cand >= 0
        diff = self.points[np.where(has, cand, 0)] - query[qi, None, :]
        d2 = np.einsum("ijk,ijk->ij", diff, diff)
        d2[~has] = np.inf
        best = np.argmin(d2, axis=1)
        bd = np.sqrt(d2[np.arange(qi.size), best])
        bound = np.inf if max_distance is None else float(max_distance)
        ok = bd <= bound
        dist[qi[ok]] = bd[ok]
        idx[qi[ok]] = cand[np.arange(qi.size), best][ok]
        return dist, idx
