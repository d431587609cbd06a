"""2D correlative scan matching: the best pose of a whole (x, y, heading) lattice, by branch and bound.

Olson (*Real-time correlative scan matching*, ICRA 2009) scores a candidate pose by looking every
transformed source point up in a rasterised likelihood of the target, and searches a lattice of
poses exhaustively; Hess et al. (*Real-time loop closure in 2D LIDAR SLAM*, ICRA 2016; Cartographer's
``FastCorrelativeScanMatcher2D``) made that exact search fast by branch and bound over precomputed
max-grids. Here the branching is over translation and heading together. All in the target frame,
metres and radians:

Lattice
    ``T = [[R(theta_c + phi), t_c + delta], [0, 0, 1]]`` about the window centre ``(t_c, theta_c)``.
    ``delta = (i, j) * resolution`` with ``|i|, |j| <= W = floor(max_translation / resolution)``.
    ``phi = (k - k0) * angular_step``, the step that moves the farthest source point (range
    ``rho_max`` about the source origin) by just under one cell: chord ``2 rho_max sin(step / 2) <
    resolution`` (Hess et al., eq. 7, ``arccos(1 - r^2 / (2 rho^2))``). A full circle
    (``max_rotation >= pi``) has ``n = ceil(2 pi / step)`` headings ``2 pi / n`` apart and
    ``k0 = n // 2``, so ``phi = 0`` is on it and ``+-pi`` is not there twice; otherwise
    ``k0 = floor(max_rotation / step)`` and ``k = 0 .. 2 k0``.
Likelihood and score
    Cell ``c = floor(x / resolution)`` holds ``L = exp(-d^2 / (2 sigma^2))``, ``d`` the distance from
    the cell centre ``(c + 1/2) resolution`` to the nearest target point, set to 0 for
    ``d > 4 sigma`` (``L < 3.4e-4``): the grid then has finite support and "cells outside it score
    0" is exact. A pose scores the mean ``L`` over the source points' cells (Olson's correlation).
    A point's cell at lattice pose ``(k, i, j)`` is its cell at heading ``k`` plus ``(i, j)``, so
    the rotated scan is rasterised once per heading (Hess et al., Sec. IV-B).
Bounds
    A node of a level is a block of ``2^a`` headings and ``2^t x 2^t`` translations. It is scored
    with the scan rotated to one heading of the block, on a grid that holds, per cell, the maximum
    of ``L`` over every cell any pose of the block can put the point in: the translation block
    (Hess et al., Sec. V-B), widened by the point's own displacement under the block's other
    headings (chord ``2 rho_p sin(h / 2)``, ``h`` the half-width, in whole cells). Widening each
    point by its own range rather than ``rho_max`` keeps the bound tight for the many near points.
    The grids are built by separable ``scipy.ndimage.maximum_filter1d`` and, for coarse levels,
    pooled ``2^s x 2^s`` (looser but still valid, and far cheaper). Every bound is an upper bound
    of every lattice pose below it, so the search returns what brute force would.
Search
    Breadth first, one level at a time, all nodes of a level scored in vectorised, chunked gathers.
    A node survives when its bound reaches ``keep`` times the best lattice score known so far, found
    early by a greedy beam descent from each level's best nodes. Points are scored in interleaved
    groups, the parent's bound standing in for the groups not yet scored, so most nodes are
    dropped after a fraction of the points. The surviving leaves are rescored in double precision.
Hypotheses
    Every lattice pose scoring at least ``keep`` times the best, thinned by greedy non-maximum
    suppression to poses pairwise ``separation`` apart: a symmetric room or a corridor shows its
    several near-equal answers rather than one of them picked by rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter1d

from .. import lie
from ..types import RegistrationError

__all__ = ["CorrelativeMatch", "CorrelativeSearch", "correlative_search"]

# The likelihood is cut where it falls below exp(-8): the grid then has finite support.
_CUTOFF_SIGMAS = 4.0
# Largest likelihood grid (cells) a search may allocate.
_MAX_GRID_CELLS = 50_000_000
# The per-heading cache of the rotated scan's cells is kept below this many entries.
_MAX_CACHED_CELLS = 1 << 23
# Gathered values per vectorised chunk: bounds the temporaries and keeps them cache-sized.
_GATHER_CHUNK = 1 << 17
# Nodes followed by the greedy descent that finds an early lower bound.
_BEAM = 8
# Float32 grids and sums: a float32 sum of N terms in [0, 1] is within (N - 1) u N of the exact one
# (u = 2^-24, recursive summation), so pruning leaves a margin of this plus N u on the mean.
_FLOAT_SLACK = 1e-4
# Default number of levels: the fewest whose coarsest level has at most this many nodes.
_TOP_NODES = 256
# The heading step keeps the farthest point's chord a hair under one cell, so that the first
# angular level widens its window by one cell, not two.
_STEP_MARGIN = 1e-6
# A level of translation blocks of 2^t is pooled 2^(t - _POOL_LAG) cells.
_POOL_LAG = 1
# Heading blocks are this many levels coarser than translation blocks above level 0: most points
# of a scan are near the sensor and barely move over a few heading steps, so splitting headings
# is cheaper than splitting translations.
_ANGLE_LEAD = 1
# Points are scored in this many interleaved groups (see _BranchAndBound.prune).
_GROUPS = 4
# Widenings (cells) are rounded up to this ladder: few grids per level, each at most ~40 % wider.
_LADDER = np.array([0, 1, 2, 3, 4, 6, 8, 11, 16, 23, 32, 45, 64, 91, 128, 181, 256, 362, 512, 724, 1024, 1448,
                    2048, 2896, 4096, 5793, 8192, 11585, 16384, 23170, 32768, 46341, 65536, 92682, 131072,
                    185364, 262144, 370728, 524288, 741455, 1048576])


@dataclass(frozen=True)
class CorrelativeMatch:
    """One hypothesis of a correlative search.

    Attributes
    ----------
    T : (3, 3) array
        The lattice pose ``T_target_source``: maps source-frame points into the target frame.
    score : float
        Mean likelihood of the source points at ``T``, in ``[0, 1]`` (1: every point on a target
        point's cell centre).
    """

    T: np.ndarray
    score: float


@dataclass(frozen=True)
class CorrelativeSearch:
    """What a correlative search found and how much work it took.

    Attributes
    ----------
    matches : tuple of CorrelativeMatch
        Best first: the maximum over the whole lattice, then the best other poses scoring at least
        ``keep`` times it, pairwise at least ``separation`` apart; at most ``max_hypotheses``.
    resolution : float
        Cell size of the likelihood grid and translation step of the lattice (m).
    angular_step : float
        Heading step of the lattice (rad).
    n_poses : int
        Poses in the lattice: what a brute-force search would evaluate.
    n_evaluated : int
        Node and pose evaluations over all levels (bounds, greedy descents, leaves), each counted
        once however many of its points were looked up.
    levels : int
        Resolution levels of the branch and bound (1: brute force over the lattice).
    """

    matches: tuple[CorrelativeMatch, ...]
    resolution: float
    angular_step: float
    n_poses: int
    n_evaluated: int
    levels: int


# ----------------------------------------------------------------------------- input checks
def _points(a: np.ndarray, name: str) -> np.ndarray:
    try:
        p = np.asarray(a, dtype=float)
    except (TypeError, ValueError):
        raise RegistrationError(f"{name} must be an (N, 2) array of numbers") from None
    if p.ndim != 2 or p.shape[1] != 2:
        raise RegistrationError(f"{name} must be an (N, 2) array of 2D points, got shape {p.shape}")
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < 3:
        raise RegistrationError(f"{name} has {len(p)} finite points; the correlative search needs at least 3")
    return p


def _positive(value: object, name: str) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise RegistrationError(f"{name} must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise RegistrationError(f"{name} must be positive and finite, got {value!r}")
    return v


def _count(value: object, name: str, least: int) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < least:
        raise RegistrationError(f"{name} must be an integer >= {least}, got {value!r}")
    return int(value)


def _subsample(points: np.ndarray, resolution: float, max_points: int) -> np.ndarray:
    """At most ``max_points`` of ``points``: one per grid cell first (two points in one cell look up
    the same cells at every pose, so the second adds cost and no information), then an even sample."""
    key = np.floor(points / resolution).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    points = points[np.sort(first)]
    if len(points) > max_points:
        points = points[np.unique(np.linspace(0, len(points) - 1, max_points).round().astype(np.int64))]
    return points


# ----------------------------------------------------------------------------- the lattice
def _n_groups(n_points: int) -> int:
    return max(1, min(_GROUPS, n_points // 8))


@dataclass(frozen=True)
class _Lattice:
    src: np.ndarray  # (N, 2) source points (source frame), interleaved into groups
    rho: np.ndarray  # (N,) their ranges about the source origin (m)
    resolution: float
    W: int  # translations i, j in [-W, W] cells
    n_angles: int
    k0: int  # index of phi = 0
    step: float  # rad
    theta_c: float
    tc: np.ndarray  # (2,) window centre's translation (m)

    @staticmethod
    def make(src: np.ndarray, center: np.ndarray, max_translation: float, max_rotation: float,
             resolution: float) -> _Lattice:
        # every G-th beam in one group: each group is an even sample of the scan
        G = _n_groups(len(src))
        src = src[np.argsort(np.arange(len(src)) % G, kind="stable")]
        rho = np.sqrt(np.einsum("ij,ij->i", src, src))
        rho_max = float(rho.max())
        # Hess et al. eq. 7: the farthest point moves by (just under) one cell per heading step
        ratio = (1.0 - _STEP_MARGIN) * resolution / (2.0 * rho_max) if rho_max > 0 else 1.0
        step = 2.0 * math.asin(min(1.0, ratio))
        if max_rotation >= math.pi:
            n = math.ceil(2.0 * math.pi / step - 1e-9)
            step, k0 = 2.0 * math.pi / n, n // 2
        else:
            k0 = math.floor(max_rotation / step + 1e-9)
            n = 2 * k0 + 1
        W = math.floor(max_translation / resolution + 1e-9)
        return _Lattice(src, rho, resolution, W, n, k0, step, math.atan2(center[1, 0], center[0, 0]),
                        np.array(center[:2, 2], dtype=float))

    @property
    def n_translations(self) -> int:
        """Lattice translations per axis, ``2 W + 1``."""
        return 2 * self.W + 1

    def cells(self, ks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cells ``floor(x / resolution)`` (target frame) of the source points at headings ``ks`` and
        the window centre's translation: x and y, each ``(len(ks), N)`` int64."""
        th = self.theta_c + (np.asarray(ks, dtype=np.float64) - self.k0) * self.step
        c, s = np.cos(th)[:, None], np.sin(th)[:, None]
        px, py = self.src[:, 0], self.src[:, 1]
        x = c * px - s * py + self.tc[0]
        y = s * px + c * py + self.tc[1]
        r = self.resolution
        return np.floor(x / r).astype(np.int64), np.floor(y / r).astype(np.int64)

    def pose(self, k: int, i: int, j: int) -> np.ndarray:
        """(3, 3) lattice pose of heading index ``k`` and translation ``(i, j)`` cells."""
        th = self.theta_c + (k - self.k0) * self.step
        c, s = math.cos(th), math.sin(th)
        r = self.resolution
        return np.array([[c, -s, self.tc[0] + i * r], [s, c, self.tc[1] + j * r], [0.0, 0.0, 1.0]])

    def widening(self, a: int) -> np.ndarray:
        """(N,) cells each point can move, per axis, between a block of ``2^a`` headings'
        representative one and any other (at most ``2^(a-1)`` steps away)."""
        if a == 0:
            return np.zeros(len(self.rho), dtype=np.int64)
        h = min((1 << (a - 1)) * self.step, math.pi)
        # moving by at most delta changes a cell index floor(x / r) by at most ceil(delta / r),
        # since floor(b + delta) <= floor(b) + ceil(delta); the 1e-9 absorbs rounding of the chord
        return np.ceil(2.0 * self.rho * math.sin(h / 2.0) / self.resolution + 1e-9).astype(np.int64)


# ----------------------------------------------------------------------------- the grids
@dataclass(frozen=True)
class _Level:
    """One level's bound grid: ``grid[cls_off[p] + (Uy - lo_y) * stride + (Ux - lo_x)]`` bounds the
    likelihood of point ``p`` over every pose of a node whose representative pooled cell is ``U``."""

    t: int  # translation blocks of 2^t cells
    a: int  # heading blocks of 2^a steps
    s: int  # pooled 2^s x 2^s cells
    grid: np.ndarray  # flat float32, one (ny, nx) grid per widening class
    stride: int  # nx
    lo: tuple[int, int]  # pooled (x, y) cell of the grids' first element
    cls_off: np.ndarray  # (N,) int32: start of each point's class grid in ``grid``


class _Kernel:
    """The truncated likelihood as a sparse list: reach-relative fine cells and their ``L``."""

    def __init__(self, target: np.ndarray, origin: np.ndarray, resolution: float, sigma: float,
                 extent: np.ndarray, margin: int) -> None:
        cut = _CUTOFF_SIGMAS * sigma
        k = math.ceil(cut / resolution) + 1
        c = np.floor(target / resolution).astype(np.int64) - origin
        near = np.all((c >= -k - margin) & (c <= extent + k + margin), axis=1)
        q, c = target[near], c[near]
        off = np.arange(-k, k + 1)
        ox, oy = (o.ravel() for o in np.meshgrid(off, off))
        ex = (c[:, :1] + ox).ravel()
        ey = (c[:, 1:] + oy).ravel()
        dx = (ex + origin[0] + 0.5) * resolution - np.repeat(q[:, 0], len(ox))
        dy = (ey + origin[1] + 0.5) * resolution - np.repeat(q[:, 1], len(ox))
        d2 = dx * dx + dy * dy
        inside = d2 <= cut * cut
        self.ex, self.ey = ex[inside], ey[inside]
        self.value = np.exp(-d2[inside] / (2.0 * sigma * sigma))
        self.value32 = self.value.astype(np.float32)

    def splat(self, s: int, lo: np.ndarray, shape: tuple[int, int], dtype: type = np.float32
              ) -> tuple[np.ndarray, tuple[int, int, int, int] | None]:
        """The likelihood pooled (max) over 2^s x 2^s cells on pooled cells ``lo + [0, shape)``, and
        the bounding box ``(r0, r1, c0, c1)`` of its nonzero cells (None when all are zero)."""
        vx, vy = (self.ex >> s) - lo[0], (self.ey >> s) - lo[1]
        inside = (vx >= 0) & (vx < shape[1]) & (vy >= 0) & (vy < shape[0])
        vx, vy = vx[inside], vy[inside]
        out: np.ndarray = np.zeros(shape, dtype=dtype)
        value = (self.value32 if dtype == np.float32 else self.value)[inside]
        # the maximum, not the last write, where kernels overlap; flat indices take numpy's fast path
        np.maximum.at(out.reshape(-1), vy * shape[1] + vx, value)
        if len(vx) == 0:
            return out, None
        return out, (int(vy.min()), int(vy.max()) + 1, int(vx.min()), int(vx.max()) + 1)


def _window_max(P: np.ndarray, box: tuple[int, int, int, int] | None, lo: int, hi: int, r0: int, c0: int,
                out: np.ndarray) -> None:
    """``out[i, j] = max P[r0 + i - lo : r0 + i + hi + 1, c0 + j - lo : c0 + j + hi + 1]``.

    Separable ``maximum_filter1d``, run only near ``box`` (P's nonzero cells); ``out`` arrives zero
    and the caller guarantees the windows lie inside P.
    """
    if box is None:
        return
    n_r, n_c = out.shape
    i0, i1 = max(0, box[0] - hi - r0), min(n_r, box[1] + lo - r0)
    j0, j1 = max(0, box[2] - hi - c0), min(n_c, box[3] + lo - c0)
    if i0 >= i1 or j0 >= j1:
        return
    n = lo + hi + 1
    # scipy's window for output q is [q - n // 2 - origin, q - n // 2 - origin + n - 1]
    origin = lo - n // 2
    sub = P[r0 + i0 - lo: r0 + i1 + hi, c0 + j0 - lo: c0 + j1 + hi]
    sub = maximum_filter1d(sub, n, axis=0, mode="constant", cval=0.0, origin=origin)[lo: lo + i1 - i0]
    sub = maximum_filter1d(sub, n, axis=1, mode="constant", cval=0.0, origin=origin)
    out[i0:i1, j0:j1] = sub[:, lo: lo + j1 - j0]


# ----------------------------------------------------------------------------- the search
class _BranchAndBound:
    """The level grids of one search and the search over them.

    Nodes are ``(ka, mx, my)``: heading block ``ka`` (headings ``[ka 2^a, (ka + 1) 2^a)``) and
    translation block ``(mx, my)`` (cells ``i, j`` from ``m 2^t - W``); at level 0 they are
    lattice poses ``(k, i + W, j + W)``. Scores are sums over the source points until the end.
    """

    def __init__(self, lat: _Lattice, target: np.ndarray, sigma: float, levels: int | None) -> None:
        self.lat = lat
        N = lat.src.shape[0]
        T, A = math.ceil(math.log2(lat.n_translations)), math.ceil(math.log2(lat.n_angles))
        most = max(T, A - _ANGLE_LEAD, 0) + 1  # beyond this the coarsest level is a single node
        if levels is None:
            levels = 1
            while levels < most and self._top_nodes(levels - 1, T, A) > _TOP_NODES:
                levels += 1
        self.sched = [self._level_shape(l, T, A) for l in range(min(levels, most))]
        a_top = self.sched[-1][1]
        # headings past the lattice fill the last block; they are dropped at level 0
        self.n_angles_pad = -(-lat.n_angles // (1 << a_top)) << a_top
        # reach: every cell the rotated source can occupy at the window centre's translation
        rho_max, r = float(lat.rho.max()), lat.resolution
        self.origin = np.floor((lat.tc - rho_max) / r).astype(np.int64) - 1
        self.extent = np.floor((lat.tc + rho_max) / r).astype(np.int64) + 1 - self.origin
        cells = int(np.prod(self.extent + 2 * lat.W + 1))
        if cells > _MAX_GRID_CELLS:
            raise RegistrationError(
                f"the search window needs a likelihood grid of {cells:,} cells (limit {_MAX_GRID_CELLS:,}); "
                "use a coarser resolution or a smaller window")
        G = _n_groups(N)
        edges = [round(g * N / G) for g in range(G + 1)]
        self.groups = list(zip(edges[:-1], edges[1:], strict=True))
        # cells of the rotated source per heading, computed once when first needed, shared by levels
        self._cached = self.n_angles_pad * N <= _MAX_CACHED_CELLS
        if self._cached:
            self._cx = np.empty((self.n_angles_pad, N), dtype=np.int32)
            self._cy = np.empty((self.n_angles_pad, N), dtype=np.int32)
            self._have = np.zeros(self.n_angles_pad, dtype=bool)
        self.n_eval = 0
        self._build(target, sigma)

    @staticmethod
    def _level_shape(l: int, T: int, A: int) -> tuple[int, int]:
        """``(t, a)`` of level ``l``: blocks of ``2^t x 2^t`` translations and ``2^a`` headings."""
        return min(l, T), (min(l + _ANGLE_LEAD, A) if l else 0)

    def _top_nodes(self, l: int, T: int, A: int) -> int:
        t, a = self._level_shape(l, T, A)
        return -(-self.lat.n_angles // (1 << a)) * (-(-self.lat.n_translations // (1 << t))) ** 2

    def _build(self, target: np.ndarray, sigma: float) -> None:
        lat, W = self.lat, self.lat.W
        t_top, a_top = self.sched[-1]
        # target points farther from the reach than any level's window cannot matter
        margin = W + (1 << t_top) + 2 * int(lat.widening(a_top).max()) + (2 << max(0, t_top - _POOL_LAG)) + 2
        kernel = _Kernel(target, self.origin, lat.resolution, sigma, self.extent, margin)
        self.levels: list[_Level] = []
        for t, a in self.sched:
            s = max(0, t - _POOL_LAG)
            # pooled cells looked up: ((e - W) >> s) + m 2^(t-s), e in [0, extent], m 2^t in [0, 2W]
            q_lo = (-W) >> s
            q_hi = (self.extent + W) >> s
            shape = (int(q_hi[1]) - q_lo + 1, int(q_hi[0]) - q_lo + 1)
            if t == 0 and a == 0:
                grid, _ = kernel.splat(0, np.array([q_lo, q_lo]), shape)
                self.grid64 = kernel.splat(0, np.array([q_lo, q_lo]), shape, np.float64)[0].reshape(-1)
                self.levels.append(_Level(0, 0, 0, grid.reshape(-1), shape[1], (q_lo, q_lo),
                                          np.zeros(lat.src.shape[0], dtype=np.int32)))
                continue
            widen = _LADDER[np.searchsorted(_LADDER, lat.widening(a))]
            classes, cls = np.unique(widen, return_inverse=True)
            # a node reaches fine cells [-D, 2^t - 1 + D] about its representative cell; pooled,
            # [U - ceil(D / 2^s), U + floor((2^s - 1 + 2^t - 1 + D) / 2^s)]
            los = [-(-int(d) >> s) for d in classes]
            his = [((1 << s) + (1 << t) - 2 + int(d)) >> s for d in classes]
            m_lo, m_hi = max(los), max(his)
            P, box = kernel.splat(s, np.array([q_lo - m_lo, q_lo - m_lo]),
                                  (shape[0] + m_lo + m_hi, shape[1] + m_lo + m_hi))
            if len(classes) * shape[0] * shape[1] >= 2**31:
                raise RegistrationError(f"the search window needs a bound grid of "
                                        f"{len(classes) * shape[0] * shape[1]:,} cells; "
                                        "use a coarser resolution or a smaller window")
            grid = np.zeros((len(classes), *shape), dtype=np.float32)
            for c, (lo, hi) in enumerate(zip(los, his, strict=True)):
                _window_max(P, box, lo, hi, m_lo, m_lo, grid[c])
            self.levels.append(_Level(t, a, s, grid.reshape(-1), shape[1], (q_lo, q_lo),
                                      (cls * (shape[0] * shape[1])).astype(np.int32)))

    # ------------------------------------------------------------------ evaluation
    def _rows(self, l: int, ka: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid indices of the source points at each node's representative heading: ``(u, N)``
        int32 rows for the ``u`` distinct headings, and the row of each node."""
        lvl, lat = self.levels[l], self.lat
        # the representative heading of a block of 2^a is at most 2^(a-1) steps from any other
        kr = (ka << lvl.a) + ((1 << (lvl.a - 1)) if lvl.a else 0)
        present = np.zeros(self.n_angles_pad, dtype=bool)
        present[kr] = True
        uniq = np.flatnonzero(present)
        row = np.empty(self.n_angles_pad, dtype=np.intp)
        row[uniq] = np.arange(len(uniq))
        shift = (int(self.origin[0]) + lat.W, int(self.origin[1]) + lat.W)
        if self._cached:
            new = uniq[~self._have[uniq]]
            if len(new):
                cx, cy = lat.cells(new)
                self._cx[new], self._cy[new] = cx - shift[0], cy - shift[1]
                self._have[new] = True
            cx, cy = self._cx[uniq], self._cy[uniq]
        else:
            cx, cy = lat.cells(uniq)
            cx, cy = (cx - shift[0]).astype(np.int32), (cy - shift[1]).astype(np.int32)
        s = lvl.s
        base = ((cy >> s) - lvl.lo[1]) * lvl.stride + ((cx >> s) - lvl.lo[0])
        base += lvl.cls_off
        return base, row[kr]

    def _offsets(self, l: int, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
        lvl = self.levels[l]
        return (my.astype(np.int32) * lvl.stride + mx.astype(np.int32)) << (lvl.t - lvl.s)

    @staticmethod
    def _gather_sum(grid: np.ndarray, base: np.ndarray, inv: np.ndarray, off: np.ndarray) -> np.ndarray:
        """``sum_p grid[base[inv[n], p] + off[n]]`` for every node ``n``, in bounded chunks."""
        n, m = len(inv), base.shape[1]
        out = np.empty(n, dtype=np.float64)
        ones = np.ones(m, dtype=grid.dtype)  # a matrix-vector product sums short rows fastest
        step = max(1, _GATHER_CHUNK // max(m, 1))
        for i in range(0, n, step):
            idx = base[inv[i:i + step]]
            idx += off[i:i + step, None]
            out[i:i + step] = np.take(grid, idx) @ ones
        return out

    def evaluate(self, l: int, ka: np.ndarray, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
        """Bounds (level > 0) or scores (level 0) of nodes of level ``l``, as sums over the points."""
        self.n_eval += len(ka)
        if len(ka) == 0:
            return np.empty(0)
        base, inv = self._rows(l, ka)
        return self._gather_sum(self.levels[l].grid, base, inv, self._offsets(l, mx, my))

    def exact(self, k: np.ndarray, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
        """Mean likelihood at lattice poses (level-0 nodes), in double precision."""
        if len(k) == 0:
            return np.empty(0)
        base, inv = self._rows(0, k)
        return self._gather_sum(self.grid64, base, inv, self._offsets(0, mx, my)) / self.lat.src.shape[0]

    def prune(self, l: int, ka: np.ndarray, mx: np.ndarray, my: np.ndarray, sums: np.ndarray, thr: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Bound the nodes of level ``l`` one group of points at a time, dropping a node as soon as
        its bound falls below ``thr`` (a sum over the points).

        ``sums`` ``(n, G)`` bounds each group's sum over every pose of the node (the parent's
        bound). Before group ``g`` is scored the groups not yet scored keep the parent's bound,
        which holds for the child's poses too; a scored group keeps the smaller of the two, both
        being valid. Most children fail after a group or two, so only survivors pay for all points.
        Returns the surviving nodes, their group bounds and total bounds.
        """
        self.n_eval += len(ka)
        base, inv = self._rows(l, ka)
        off = self._offsets(l, mx, my)
        grid = self.levels[l].grid
        total = sums.sum(axis=1)
        alive = np.arange(len(ka))
        for g, (c0, c1) in enumerate(self.groups):
            alive = alive[total[alive] >= thr]
            if len(alive) == 0:
                break
            old = sums[alive, g]
            new = np.minimum(self._gather_sum(grid, base[:, c0:c1], inv[alive], off[alive]), old)
            total[alive] += new - old
            sums[alive, g] = new
        alive = alive[total[alive] >= thr]
        return ka[alive], mx[alive], my[alive], sums[alive], total[alive]

    def children(self, l: int, ka: np.ndarray, mx: np.ndarray, my: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The nodes of level ``l - 1`` inside the nodes of level ``l`` and on the lattice, with
        the index of each one's parent."""
        (t1, a1), (t0, a0) = self.sched[l], self.sched[l - 1]
        da, dt = a1 - a0, t1 - t0
        sub = np.arange(1 << dt)
        sx, sy = (v.ravel() for v in np.meshgrid(sub, sub))
        cka = ((ka[:, None] << da) + np.repeat(np.arange(1 << da), len(sx))).ravel()
        cmx = ((mx[:, None] << dt) + np.tile(sx, 1 << da)).ravel()
        cmy = ((my[:, None] << dt) + np.tile(sy, 1 << da)).ravel()
        par = np.repeat(np.arange(len(ka)), (1 << da) * len(sx))
        lat = self.lat
        ok = ((cka << a0) < lat.n_angles) & ((cmx << t0) <= 2 * lat.W) & ((cmy << t0) <= 2 * lat.W)
        return cka[ok], cmx[ok], cmy[ok], par[ok]

    def descend(self, l: int, ka: np.ndarray, mx: np.ndarray, my: np.ndarray, bounds: np.ndarray) -> float:
        """The best leaf score (a sum) reached by a greedy beam from the ``_BEAM`` best nodes of
        level ``l``: a lower bound of the lattice maximum, found early so that pruning bites from
        the top (the role of Hess et al.'s depth-first order, vectorised)."""
        while True:
            if len(bounds) > _BEAM:
                sel = np.argpartition(-bounds, _BEAM)[:_BEAM]
                ka, mx, my = ka[sel], mx[sel], my[sel]
            if l == 0 or len(ka) == 0:
                return float(bounds.max()) if l == 0 and len(bounds) else -math.inf
            ka, mx, my, _ = self.children(l, ka, mx, my)
            l -= 1
            bounds = self.evaluate(l, ka, mx, my)

    def run(self, keep: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every lattice pose that may score ``keep`` times the lattice maximum or more, as
        ``(k, i + W, j + W, exact mean score)``."""
        lat = self.lat
        t, a = self.sched[-1]
        nb = -(-lat.n_translations // (1 << t))
        ka, my, mx = (v.ravel() for v in np.meshgrid(np.arange(-(-lat.n_angles // (1 << a))), np.arange(nb),
                                                      np.arange(nb), indexing="ij"))
        N = lat.src.shape[0]
        slack = N * (_FLOAT_SLACK + N * 2.0**-24)  # in sums over the points
        # the coarsest level has no parent: a group's sum is at most its point count (L <= 1)
        sums = np.tile(np.array([c1 - c0 for c0, c1 in self.groups], dtype=np.float64), (len(ka), 1))
        lb = -math.inf
        for l in range(len(self.sched) - 1, -1, -1):
            ka, mx, my, sums, total = self.prune(l, ka, mx, my, sums, keep * lb - slack)
            if len(ka):
                lb = max(lb, self.descend(l, ka, mx, my, total))
                alive = total >= keep * lb - slack
                ka, mx, my, sums = ka[alive], mx[alive], my[alive], sums[alive]
            if l > 0:
                ka, mx, my, parent = self.children(l, ka, mx, my)
                sums = sums[parent]
        return ka, mx, my, self.exact(ka, mx, my)


def _suppress(lat: _Lattice, k: np.ndarray, i: np.ndarray, j: np.ndarray, score: np.ndarray, n_max: int,
              separation: tuple[float, float]) -> list[int]:
    """Greedy non-maximum suppression: indices of the best poses, best first, each differing from
    every better one kept by at least ``separation[0]`` metres or ``separation[1]`` radians."""
    order = np.lexsort((j, i, k, -score))  # ties go to the lowest (k, i, j): a deterministic answer
    k, i, j = k[order], i[order], j[order]
    heading = (k - lat.k0) * lat.step
    alive = np.ones(len(order), dtype=bool)
    kept: list[int] = []
    while len(kept) < n_max and alive.any():
        q = int(np.argmax(alive))
        kept.append(int(order[q]))
        alive[q] = False
        dt = np.hypot(i - i[q], j - j[q]) * lat.resolution
        dth = np.abs((heading - heading[q] + math.pi) % (2.0 * math.pi) - math.pi)
        alive &= (dt >= separation[0]) | (dth >= separation[1])
    return kept


def correlative_search(source: np.ndarray, target: np.ndarray, center: np.ndarray | None = None, *,
                       max_translation: float, max_rotation: float, resolution: float,
                       sigma: float | None = None, keep: float = 0.9, max_hypotheses: int = 5,
                       separation: tuple[float, float] | None = None, levels: int | None = None,
                       max_points: int | None = None) -> CorrelativeSearch:
    """The best poses of a lattice of 2D poses about ``center``, found exhaustively.

    Parameters
    ----------
    source : (N, 2) array
        Points in the source frame (m); rows with a non-finite coordinate are ignored.
    target : (M, 2) array
        Points in the target frame (m); rows with a non-finite coordinate are ignored.
    center : (3, 3) array, optional
        The window centre, a rigid ``T_target_source``; identity when None.
    max_translation : float
        Half-width (m) of the square translation window, along the target frame's x and y.
    max_rotation : float
        Largest heading change (rad) from the centre's: ``>= pi`` is the full circle, 0 searches
        translations only.
    resolution : float
        Cell size of the likelihood grid and translation step of the lattice (m).
    sigma : float, optional
        Standard deviation (m) of the Gaussian likelihood about each target point; ``resolution``
        by default.
    keep : float
        Hypotheses are the lattice poses scoring at least ``keep`` times the best, in ``(0, 1]``.
    max_hypotheses : int
        Most poses returned.
    separation : (float, float), optional
        ``(metres, radians)``: every two poses returned differ by at least this much in
        translation or in heading. Default ``(max(0.5, 10 resolution), radians(10))``.
    levels : int, optional
        Resolution levels of the branch and bound (1: brute force). Default: the fewest whose
        coarsest level has a few hundred nodes; levels past a single coarsest node are dropped.
    max_points : int, optional
        Subsample the source to at most this many points, one per grid cell first. The search's
        cost grows with the number of source points.

    Returns
    -------
    CorrelativeSearch
        ``matches[0]`` is the maximum of the score over the whole lattice, the pose brute force
        over every lattice pose would return (ties to the lowest lattice index); the others are
        the next best poses scoring at least ``keep`` times it, far enough apart.

    Raises
    ------
    RegistrationError
        Fewer than 3 finite points in either cloud; a non-positive or non-finite
        ``max_translation``, ``resolution`` or ``sigma``; a negative or NaN ``max_rotation``;
        ``keep`` outside ``(0, 1]``; an invalid ``max_hypotheses``, ``levels``, ``max_points`` or
        ``separation``; a ``center`` that is not a rigid 3x3 transform; a window whose likelihood
        grid would exceed 50 million cells.
    """
    src, tgt = _points(source, "source"), _points(target, "target")
    max_translation = _positive(max_translation, "max_translation")
    resolution = _positive(resolution, "resolution")
    sigma = resolution if sigma is None else _positive(sigma, "sigma")
    try:
        max_rotation = float(max_rotation)
    except (TypeError, ValueError):
        raise RegistrationError(f"max_rotation must be a number of radians, got {max_rotation!r}") from None
    if math.isnan(max_rotation) or max_rotation < 0:
        raise RegistrationError(f"max_rotation must be >= 0 radians, got {max_rotation!r}")
    if isinstance(keep, bool) or not isinstance(keep, int | float | np.floating) or not 0 < keep <= 1:
        raise RegistrationError(f"keep must be a number in (0, 1], got {keep!r}")
    n_max = _count(max_hypotheses, "max_hypotheses", 1)
    if n_max is None:
        raise RegistrationError("max_hypotheses must be an integer >= 1, got None")
    levels = _count(levels, "levels", 1)
    max_points = _count(max_points, "max_points", 3)
    if separation is None:
        separation = (max(0.5, 10.0 * resolution), math.radians(10.0))
    try:
        sep_m, sep_rad = (float(v) for v in separation)
    except (TypeError, ValueError):
        raise RegistrationError(f"separation must be (metres, radians), got {separation!r}") from None
    if not (math.isfinite(sep_m) and math.isfinite(sep_rad) and sep_m >= 0 and sep_rad >= 0):
        raise RegistrationError(f"separation must be two non-negative numbers (metres, radians), got {separation!r}")
    try:
        C = np.eye(3) if center is None else np.asarray(center, dtype=float)
    except (TypeError, ValueError):
        raise RegistrationError("center must be a rigid 3x3 transform T_target_source") from None
    if C.shape != (3, 3) or not lie.is_rigid(C):
        raise RegistrationError("center must be a rigid 3x3 transform T_target_source")
    if max_points is not None:
        src = _subsample(src, resolution, max_points)
        if len(src) < 3:
            raise RegistrationError(f"source covers {len(src)} grid cells; the correlative search needs at least 3")

    lat = _Lattice.make(src, C, max_translation, max_rotation, resolution)
    bnb = _BranchAndBound(lat, tgt, sigma, levels)
    k, mx, my, score = bnb.run(float(keep))
    near = score >= keep * float(score.max())
    k, i, j, score = k[near], mx[near] - lat.W, my[near] - lat.W, score[near]
    kept = _suppress(lat, k, i, j, score, n_max, (sep_m, sep_rad))
    matches = tuple(CorrelativeMatch(lat.pose(int(k[q]), int(i[q]), int(j[q])), float(score[q])) for q in kept)
    return CorrelativeSearch(matches, resolution, lat.step, lat.n_angles * lat.n_translations**2, bnb.n_eval,
                             len(bnb.sched))
