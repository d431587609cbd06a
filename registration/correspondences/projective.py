"""Projective correspondences for ordered 2D scans and spinning 3D LiDARs (Blais & Levine, PAMI 1995;
Rusinkiewicz & Levoy, *Efficient variants of the ICP algorithm*, 3DIM 2001, "projection").

Each transformed source point is projected into the target scan's beam geometry: its bearing in
the target sensor frame gives a beam number, and the nearest target point among the beams within
``window`` either side is taken. O(N * (2 window + 1)) per iteration, with no tree.

The matchers build their geometry (beam table, range image) here; with the compiled core
(``registration.compiled``) their ``core`` attribute is its matcher over the same arrays
(``_core.BeamMatcher`` / ``_core.RangeImageMatcher``), which ``match`` calls and the compiled
loop takes; on the numpy path ``core`` is None and ``match`` is the numpy code below.
"""

from __future__ import annotations

import numpy as np

from .. import compiled
from ..types import Cloud, RegistrationError


def nearest_candidate(points: np.ndarray, query: np.ndarray, cand: np.ndarray, max_distance: float | None):
    """For each query point, the nearest of its candidate target points, gated.

    Parameters
    ----------
    points : (M, d) array
        Target points.
    query : (N, d) array
        Query points.
    cand : (N, C) int array
        Candidate target indices per query (-1: no candidate in that slot).
    max_distance : float or None
        Distance gate.

    Returns
    -------
    dist, idx : (N,) arrays
        As ``KDTreeMatcher.match``: ``inf`` / ``-1`` where no candidate is within the gate.
    """
    has = cand >= 0
    diff = points[np.where(has, cand, 0)] - query[:, None, :]
    d2 = np.einsum("ijk,ijk->ij", diff, diff)
    d2[~has] = np.inf
    best = np.argmin(d2, axis=1)
    rows = np.arange(query.shape[0])
    dist = np.sqrt(d2[rows, best])
    idx = cand[rows, best]
    bound = np.inf if max_distance is None else float(max_distance)
    miss = ~(dist <= bound)
    dist[miss] = np.inf
    idx[miss] = -1
    return dist, idx


def _core_match(core, query: np.ndarray, max_distance: float | None) -> tuple[np.ndarray, np.ndarray]:
    """``core.match`` on a C-contiguous float64 copy of ``query`` (the numpy code promotes the same way)."""
    q = compiled.c_array(query)
    return core.match(q, None if max_distance is None else float(max_distance))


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

    Attributes
    ----------
    core : _core.BeamMatcher or None
        The compiled matcher over this object's arrays (``points``, ``table``, ``offsets``, ...),
        which ``match`` calls and the compiled loop searches; None on the numpy path
        (``registration.compiled.core()`` None when the matcher was built).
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
        # a table over the whole circle, beam -> point index (-1: no return / outside the fov), so
        # that bearings and the search window wrap around at +-pi for 360-degree scans
        # beams may sweep clockwise (a negative increment): count angles in the sweep's direction
        self.sign = 1.0 if self.inc > 0 else -1.0
        self.inc = abs(self.inc)
        self.n_circle = int(np.ceil(2.0 * np.pi / self.inc - 1e-9))
        if target.beam_index.max() >= self.n_circle:
            raise RegistrationError("beam_index exceeds one full turn of angle_increment")
        self.window = int(window)
        table = np.full(self.n_circle, -1, dtype=np.int64)
        table[target.beam_index] = np.arange(len(target))
        self.table = table
        self.offsets = np.arange(-self.window, self.window + 1)
        core = compiled.core()
        #: the compiled matcher over these arrays (``_core.BeamMatcher``), None on the numpy path
        self.core = None
        if core is not None and hasattr(core, "BeamMatcher") and self.window >= 0:
            self.core = core.BeamMatcher(compiled.c_array(self.points), self.origin,
                                         self.angle_min, self.sign, self.inc, self.table, self.offsets)

    def match(self, query: np.ndarray, max_distance: float | None) -> tuple[np.ndarray, np.ndarray]:
        """Projective match of each query point; same return convention as ``KDTreeMatcher.match``."""
        if self.core is not None:
            return _core_match(self.core, query, max_distance)
        rel = query - self.origin
        bearing = np.mod(self.sign * (np.arctan2(rel[:, 1], rel[:, 0]) - self.angle_min), 2.0 * np.pi)
        beam = np.rint(bearing / self.inc).astype(np.int64)
        cand = self.table[(beam[:, None] + self.offsets[None, :]) % self.n_circle]  # (N, 2w+1)
        return nearest_candidate(self.points, query, cand, max_distance)


class SphericalProjectiveMatcher:
    """Projective correspondences for a spinning 3D LiDAR's scan by spherical projection.

    The target points are binned into a range image (``rows`` elevation bins spanning the
    target's elevation range, ``cols`` azimuth bins over 360 deg); each pixel keeps its nearest
    return. A query point is projected the same way and matched to the nearest target point in a
    ``(2 row_window + 1) x (2 window + 1)`` pixel neighbourhood (azimuth wraps around): O(N) per
    iteration, no tree (as in range-image odometry, e.g. Behley & Stachniss,
    *Efficient surfel-based SLAM using 3D laser range data in urban environments*, RSS 2018).

    Parameters
    ----------
    target : Cloud
        3D points in the target frame.
    rows, cols : int
        Range-image size (e.g. the number of beams, and 1024 or 2048 azimuth bins).
    window, row_window : int
        Pixels searched either side in azimuth and in elevation.
    sensor_origin : (3,) array
        Where the target sensor sits in the coordinates of ``target.points``.

    Attributes
    ----------
    core : _core.RangeImageMatcher or None
        The compiled matcher over this object's range image (``points``, ``table``, ``el_min``,
        ``el_scale``, ``dr``, ``dc``), which ``match`` calls and the compiled loop searches; None on
        the numpy path.
    """

    def __init__(self, target: Cloud, rows: int = 64, cols: int = 1024, window: int = 2, row_window: int = 1,
                 sensor_origin=(0.0, 0.0, 0.0)) -> None:
        if target.dim != 3:
            raise RegistrationError("spherical projective matching needs a 3D target")
        self.points = np.asarray(target.points)
        self.origin = np.asarray(sensor_origin, dtype=float)
        self.rows, self.cols = int(rows), int(cols)
        rel = self.points - self.origin
        rng = np.linalg.norm(rel, axis=1)
        el = np.arcsin(np.clip(rel[:, 2] / np.maximum(rng, 1e-12), -1.0, 1.0))
        self.el_min = float(el.min())
        span = float(el.max()) - self.el_min
        # rows at the beams: evenly spaced beams from the lowest to the highest fall on row centres
        self.el_scale = (self.rows - 1) / (span if span > 0 else 1.0)
        r, c = self._pixels(rel, rng)
        # nearest return per pixel: sort by (pixel, range) and keep the first of each pixel
        pix = r * self.cols + c
        order = np.lexsort((rng, pix))
        first = np.r_[True, pix[order][1:] != pix[order][:-1]]
        table = np.full(self.rows * self.cols, -1, dtype=np.int64)
        table[pix[order][first]] = order[first]
        self.table = table.reshape(self.rows, self.cols)
        dr, dc = np.meshgrid(np.arange(-row_window, row_window + 1), np.arange(-window, window + 1), indexing="ij")
        self.dr, self.dc = dr.ravel(), dc.ravel()
        core = compiled.core()
        #: the compiled matcher over these arrays (``_core.RangeImageMatcher``), None on the numpy path
        self.core = None
        if core is not None and hasattr(core, "RangeImageMatcher") and self.dr.size > 0:
            self.core = core.RangeImageMatcher(compiled.c_array(self.points), self.origin,
                                               self.table, self.el_min, self.el_scale, self.dr, self.dc)

    def _pixels(self, rel: np.ndarray, rng: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        el = np.arcsin(np.clip(rel[:, 2] / np.maximum(rng, 1e-12), -1.0, 1.0))
        az = np.arctan2(rel[:, 1], rel[:, 0])
        r = np.rint((el - self.el_min) * self.el_scale).astype(np.int64)
        c = np.rint((az + np.pi) / (2.0 * np.pi) * self.cols).astype(np.int64) % self.cols
        return r, c

    def match(self, query: np.ndarray, max_distance: float | None) -> tuple[np.ndarray, np.ndarray]:
        """Projective match of each query point; same return convention as ``KDTreeMatcher.match``."""
        if self.core is not None:
            return _core_match(self.core, query, max_distance)
        rel = query - self.origin
        r, c = self._pixels(rel, np.linalg.norm(rel, axis=1))
        rr = r[:, None] + self.dr[None, :]
        inside = (rr >= 0) & (rr < self.rows)
        cand = self.table[np.clip(rr, 0, self.rows - 1), (c[:, None] + self.dc[None, :]) % self.cols]
        return nearest_candidate(self.points, query, np.where(inside, cand, -1), max_distance)
