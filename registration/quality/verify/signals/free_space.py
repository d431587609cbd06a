"""Free-space consistency: aligned source points must not lie where the target's beams passed through.

The target's returns, seen from its sensor origin, bound the space the sensor saw empty: along the
beam of a return at range ``r``, everything nearer than ``r`` is free. A right alignment of two
real scans puts (static) source points on or behind the target's surfaces; a wrong local minimum
puts many of them in front of a target return, through a wall. (Testing both ways, target points in
the aligned source's free space too, was measured on the verification study and gained nothing.)
The target is binned into a polar
(2D) or spherical (3D) image of its nearest return per cell; a source point is tested where its
cell has a return, against the nearest return of that cell and its neighbours (the minimum over a
3-cell / 3x3-cell window: a grazing surface or a cell boundary never makes a violation), with a
margin of ``verify.free_space_margin`` resolutions (each point's own: it grows with range for a
single-viewpoint target, ``VerifyContext.local_resolution``).
"""

from __future__ import annotations

import math

import numpy as np

from ....types import Check
from ..base import SIGNALS, Signal, VerifyContext, skipped

NAME = "free_space"


def _angular_step(target, rng: np.ndarray, resolution: float) -> float:
    """The image's cell size (rad): the target's beam spacing when known, else one resolution at the median range."""
    if target.dim == 2 and target.angle_increment:
        step = abs(float(target.angle_increment))
    else:
        step = resolution / max(float(np.median(rng)), 1e-9)
    return min(max(step, math.radians(0.1)), math.radians(3.0))


def _polar(points: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    v = points - origin
    rng = np.sqrt(np.einsum("ij,ij->i", v, v))
    az = np.arctan2(v[:, 1], v[:, 0])
    el = None if points.shape[1] == 2 else np.arcsin(np.clip(v[:, 2] / np.maximum(rng, 1e-12), -1.0, 1.0))
    return rng, az, el


def _cells(az: np.ndarray, el: np.ndarray | None, step: float, n_az: int,
           el0: float) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth column and elevation row of each direction (row 0 in 2D; rows count up from ``el0``)."""
    ia = np.floor((az + math.pi) / step).astype(np.int64) % n_az
    ie = np.zeros_like(ia) if el is None else np.floor((el - el0) / step).astype(np.int64)
    return ia, ie


def _nearest_around(zbuf: np.ndarray, ia: np.ndarray, ie: np.ndarray, n_az: int, n_el: int) -> np.ndarray:
    """Nearest return over each query's cell and its neighbours (azimuth wraps; elevation does not).

    Gathered per query (9 lookups each in 3D, 3 in 2D) rather than filtered over the whole image.
    """
    best = np.full(ia.shape, np.inf)
    for dz in ((0,) if n_el == 1 else (-1, 0, 1)):
        row = ie + dz
        ok = (row >= 0) & (row < n_el)
        base = np.clip(row, 0, n_el - 1) * n_az
        for da in (-1, 0, 1):
            best = np.minimum(best, np.where(ok, zbuf[base + (ia + da) % n_az], np.inf))
    return best


class FreeSpaceImage:
    """The target's nearest return per polar (2D) / spherical (3D) cell, seen from its sensor origin:
    built once, queried for any number of poses (``count``).

    Parameters
    ----------
    target : Cloud
        The scan whose free space is tested (its beam spacing, when it has one, sets the cells).
    origin : (d,) array
        Its sensor origin, in its frame.
    resolution : float
        The scene's resolution (m).
    """

    def __init__(self, target, origin: np.ndarray, resolution: float) -> None:
        self.origin = origin
        tr, taz, tel = _polar(target.points, origin)
        keep = tr > 1e-9
        tr, taz = tr[keep], taz[keep]
        tel = None if tel is None else tel[keep]
        self.why = f"the target has {tr.size} points away from its sensor origin" if tr.size < 10 else None
        if self.why is not None:
            return
        self.step = _angular_step(target, tr, resolution)
        self.n_az = max(int(math.ceil(2 * math.pi / self.step)), 3)
        # rows only over the elevations the target covers (a spinning LiDAR sees ~30 deg of them)
        self.el0 = 0.0 if tel is None else float(tel.min())
        self.n_el = 1 if tel is None else int(math.floor((float(tel.max()) - self.el0) / self.step)) + 1
        self.zbuf = np.full(self.n_az * self.n_el, np.inf)
        ia, ie = _cells(taz, tel, self.step, self.n_az, self.el0)
        np.minimum.at(self.zbuf, ie * self.n_az + ia, tr)

    def count(self, query: np.ndarray, margin: float | np.ndarray) -> tuple[int, int] | str:
        """How many ``query`` points (in the target's frame) lie more than ``margin`` (m; one per
        point, or one for all) in front of a return: ``(n_in_free_space, n_tested)``, or why the
        test cannot run."""
        if self.why is not None:
            return self.why
        n_az, n_el = self.n_az, self.n_el
        sr, saz, sel_ = _polar(query, self.origin)
        qa, qe = _cells(saz, sel_, self.step, n_az, self.el0)
        inside = (qe >= 0) & (qe < n_el)
        own = np.where(inside, self.zbuf[np.clip(qe, 0, n_el - 1) * n_az + qa], np.inf)
        seen = np.isfinite(own)  # the point's own cell has a return
        n_seen = int(seen.sum())
        if n_seen < max(10, int(0.05 * len(sr))):
            return f"only {n_seen} aligned source points fall where the target has returns"
        near = _nearest_around(self.zbuf, qa[seen], qe[seen], n_az, n_el)
        m = margin[seen] if np.ndim(margin) else margin
        return int((sr[seen] < near - m).sum()), n_seen


def in_free_space(target, origin: np.ndarray, query: np.ndarray, resolution: float,
                  margin: float | np.ndarray) -> tuple[int, int] | str:
    """How many ``query`` points (the aligned source, (N, d), target frame) lie more than ``margin``
    (m) in the free space the target observed: ``FreeSpaceImage(target, origin, resolution)`` built
    for this one query, then its ``count``."""
    return FreeSpaceImage(target, origin, resolution).count(query, margin)


def measure(ctx: VerifyContext) -> Check:
    opts = ctx.cfg.verify
    if ctx.sensor_origin is None:
        why = ctx.sensor_why or "verify.sensor_origin: none"
        return skipped(NAME, f"the target's sensor origin is unknown ({why})")
    margin = opts.free_space_margin * ctx.local_resolution()
    out = in_free_space(ctx.target, ctx.sensor_origin, ctx.aligned_sample(), ctx.resolution, margin)
    if isinstance(out, str):
        return skipped(NAME, out)
    share = out[0] / out[1]
    ok = share <= opts.max_free_space
    detail = "" if ok else (f"{100 * share:.0f} % of the aligned source points lie in the target's free space "
                            f"(in front of its returns; at most {100 * opts.max_free_space:.0f} % accepted): "
                            "the alignment puts points through walls")
    return Check(NAME, share, opts.max_free_space, ok, detail)


SIGNALS.register(Signal(
    name=NAME,
    description="share of aligned source points in the target's observed free space (needs its sensor origin)",
    order=1,
    thorough=False,
    measure=measure,
    higher_passes=False,
))
