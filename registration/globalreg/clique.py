"""TEASER++-style robust registration from putative 3D correspondences (numpy / scipy only).

Pipeline (H. Yang, J. Shi, L. Carlone, *TEASER: Fast and Certifiable Point Cloud Registration*,
T-RO 2020, with the scale known to be 1):

1. **Pairwise consistency graph.** A rigid motion keeps distances, so two inlier matches ``i, j``
   satisfy ``| ||a_i - a_j|| - ||b_i - b_j|| | <= 2 noise_bound`` (the translation- and
   rotation-invariant measurements, TIMs / TRIMs, of the paper). Matches are nodes, consistent
   pairs edges (``consistency_graph``).
2. **Maximum clique inlier selection.** The inliers are mutually consistent, so they lie in one
   clique; the largest clique is taken as the inlier set. k-core numbers bound the clique a node can
   belong to (``core_numbers``), a greedy heuristic from the highest cores gives a lower bound, and
   an exact branch and bound in the style of PMC (Rossi et al., *Parallel Maximum Clique
   Algorithms with Applications to Network Analysis*, SISC 2015) with greedy-colouring bounds
   (Tomita and Seki's MCQ, 2003; San Segundo et al.'s bitset BBMC, 2011) searches what the cores
   could not rule out (``max_clique``), within a node and time budget.
3. **Rotation** by GNC-TLS (H. Yang et al., *Graduated Non-Convexity for Robust Spatial
   Perception*, RA-L 2020) on the clique's translation-free measurements ``a_i - a_j -> b_i - b_j``
   (``gnc_tls_rotation``).
4. **Translation** by component-wise truncated least squares, solved exactly by adaptive voting
   (TEASER's 1D TLS: sweep the interval endpoints) on ``b_i - R a_i`` over the clique
   (``tls_translation``).
5. **Inliers** of the pose over all matches, and least-squares refits on them until they settle.
6. **Several hypotheses**: after a clique's inliers are taken out of the graph, the next largest
   clique of what is left gives the next hypothesis (a symmetric object has several good ones).

Frames: ``a`` are source points, ``b`` target points, ``T = T_target_source`` with
``b ~ R a + t``. Units: whatever the points are in (metres in this package); ``noise_bound`` in
the same unit.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist

from ..solvers.point_to_point import kabsch_rotation, procrustes
from ..types import RegistrationError

__all__ = [
    "CliqueHypothesis",
    "CliqueSolution",
    "consistency_graph",
    "core_numbers",
    "gnc_tls_rotation",
    "max_clique",
    "tls_register",
    "tls_translation",
]

#: rows of the pairwise-distance matrices computed at once (two float64 (chunk, n) arrays)
_GRAPH_CHUNK = 256
#: GNC's surrogate grows by this factor per iteration (TEASER++'s default ``rotation_gnc_factor``)
_GNC_FACTOR = 1.4
#: more than TEASER++'s 100: mu starts near noise^2 / (2 r_max^2), tiny for a small bound on a wide scene
_GNC_MAX_ITERATIONS = 200
#: clique pairs given to GNC-TLS; a larger clique gives a random sample of this many pairs
_MAX_ROTATION_PAIRS = 4000
#: least-squares refits of a hypothesis on its inliers at most
_POLISH_ITERATIONS = 10
#: seeds of the greedy clique heuristic in each round of ``tls_register``
_N_SEEDS = 8
#: the exact clique search of ``tls_register``: branch-and-bound nodes, wall-clock seconds, and the
#: most vertices left after the core pruning for it to be tried at all
_EXACT_MAX_NODES = 20_000
_EXACT_TIME_LIMIT = 0.2
_EXACT_MAX_VERTICES = 5000


@dataclass(frozen=True)
class CliqueHypothesis:
    """One pose hypothesis and the clique it came from.

    Attributes
    ----------
    T : (4, 4) array
        ``T_target_source``: target points ``b ~ R a + t`` for source points ``a``.
    n_inliers : int
        Matches whose residual ``||b_i - (R a_i + t)||`` is at most ``noise_bound`` at ``T``.
    clique_size : int
        Size of the consistency-graph clique the pose was estimated from.
    inliers : (n_inliers,) int array
        Those matches, as row indices into ``a`` / ``b`` (ascending).
    """

    T: np.ndarray
    n_inliers: int
    clique_size: int
    inliers: np.ndarray


@dataclass(frozen=True)
class CliqueSolution:
    """What ``tls_register`` found.

    Attributes
    ----------
    hypotheses : tuple of CliqueHypothesis
        Best first (most inliers, then largest clique); pairwise distinct (see ``tls_register``).
        Empty when there are fewer than 3 matches or no clique of 3.
    n_matches : int
        Matches that built the consistency graph (the first ``max_matches`` rows).
    n_edges : int
        Edges of the consistency graph.
    max_clique_proven : bool
        True when the largest clique found (the one the first hypothesis round used; it gives
        ``hypotheses[0]`` unless a later clique's pose has more inliers) is proven to be a maximum
        clique of the graph: the exact search finished within its budget, or the core numbers
        already ruled out a larger one. False when it is only the best the heuristic and the budget
        found (and when there were fewer than 3 matches: no search ran).
    """

    hypotheses: tuple[CliqueHypothesis, ...]
    n_matches: int
    n_edges: int
    max_clique_proven: bool


# ----------------------------------------------------------------------------- validation
def _points(x: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise RegistrationError(f"{name} must be an (n, 3) array of 3D points, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise RegistrationError(f"{name} holds non-finite coordinates")
    return arr


def _bound(noise_bound: float, name: str = "noise_bound") -> float:
    try:
        nb = float(noise_bound)
    except (TypeError, ValueError):
        raise RegistrationError(f"{name} must be a positive number, got {noise_bound!r}") from None
    if not (np.isfinite(nb) and nb > 0):
        raise RegistrationError(f"{name} must be positive and finite, got {noise_bound!r}")
    return nb


def _pairs(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = _points(a, "a"), _points(b, "b")
    if a.shape != b.shape:
        raise RegistrationError(f"a and b must have the same shape (row i of a matched to row i of b), "
                                f"got {a.shape} and {b.shape}")
    return a, b


# ----------------------------------------------------------------------------- graph
def consistency_graph(a: np.ndarray, b: np.ndarray, noise_bound: float) -> np.ndarray:
    """Pairwise-consistency graph of putative matches ``a_i <-> b_i``.

    Parameters
    ----------
    a, b : (n, 3) arrays
        Source and target keypoints; row ``i`` of ``a`` is matched to row ``i`` of ``b``.
    noise_bound : float
        Largest residual ``||b_i - (R a_i + t)||`` of an inlier (same unit as the points).

    Returns
    -------
    (n, n) bool array
        Symmetric adjacency, False on the diagonal: ``(i, j)`` is an edge iff
        ``| ||a_i - a_j|| - ||b_i - b_j|| | <= 2 noise_bound``.

    Raises
    ------
    RegistrationError
        For points that are not finite (n, 3) arrays of one shape, or a bound that is not positive.
    """
    a, b = _pairs(a, b)
    nb = _bound(noise_bound)
    return _consistency_graph(a, b, nb)


def _consistency_graph(a: np.ndarray, b: np.ndarray, noise_bound: float) -> np.ndarray:
    # For inliers b_i = R a_i + t + e_i with ||e_i|| <= beta:
    # | ||a_i - a_j|| - ||b_i - b_j|| | <= ||e_i - e_j|| <= 2 beta (TEASER, the TIM bound with s = 1).
    n = a.shape[0]
    adj = np.empty((n, n), dtype=bool)
    thr = 2.0 * noise_bound
    for s in range(0, n, _GRAPH_CHUNK):
        # a block of rows against the columns from its first row on, written with its mirror: half
        # the distances of the full matrix, memory bounded by two (chunk, n) float arrays, and the
        # transposed copy made a cache-sized block at a time
        e = min(s + _GRAPH_CHUNK, n)
        d = cdist(a[s:e], a[s:])
        d -= cdist(b[s:e], b[s:])
        np.abs(d, out=d)
        block = d <= thr
        adj[s:e, s:] = block
        adj[s:, s:e] = block.T
    np.fill_diagonal(adj, False)
    return adj


def _adjacency(adj: np.ndarray) -> np.ndarray:
    m = np.asarray(adj, dtype=bool)
    if m.ndim != 2 or m.shape[0] != m.shape[1]:
        raise RegistrationError(f"an adjacency matrix must be square, got shape {m.shape}")
    return m


def _peel(adj: np.ndarray, deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Core numbers and a degeneracy order by batch peeling.

    At level ``k`` every remaining node of degree <= k is removed at once, repeatedly, and gets
    core number ``k`` (Batagelj and Zaversnik's definition, peeled a batch at a time so the work is
    a few vectorised passes instead of one Python step per node). A node removed in a batch has at
    most ``k`` neighbours removed with or after it, so the removal order is a degeneracy order:
    each node has at most ``core(v)`` neighbours later in it (what the exact search relies on).
    """
    n = adj.shape[0]
    deg = deg.astype(np.int64)  # a copy: peeled in place
    core = np.zeros(n, dtype=np.int64)
    alive = np.ones(n, dtype=bool)
    order: list[np.ndarray] = []
    k = 0
    while True:
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            break
        k = max(k, int(deg[idx].min()))
        while idx.size:
            peel = idx[deg[idx] <= k]
            if peel.size == 0:
                break
            core[peel] = k
            alive[peel] = False
            order.append(peel)
            # the removed nodes' edges leave their neighbours' degrees (only alive nodes are read again)
            deg -= np.count_nonzero(adj[peel], axis=0)
            idx = idx[alive[idx]]
    return core, (np.concatenate(order) if order else np.zeros(0, dtype=np.int64))


def core_numbers(adj: np.ndarray) -> np.ndarray:
    """k-core number of every node of an undirected graph.

    Parameters
    ----------
    adj : (n, n) bool array
        Symmetric adjacency without self-loops.

    Returns
    -------
    (n,) int array
        ``core[v]`` = the largest ``k`` such that ``v`` belongs to a subgraph whose nodes all have
        degree >= ``k`` inside it. A clique containing ``v`` has at most ``core[v] + 1`` nodes.
    """
    m = _adjacency(adj)
    return _peel(m, np.count_nonzero(m, axis=1))[0]


# ----------------------------------------------------------------------------- maximum clique
def _greedy_clique(adj: np.ndarray, core: np.ndarray, seed: int, floor: int) -> np.ndarray | None:
    """Grow a clique from ``seed``, each step adding the candidate with the most candidate
    neighbours (ties: higher core). None when it cannot grow beyond ``floor`` nodes.

    Only nodes with ``core >= floor`` can be in a clique of more than ``floor`` nodes (PMC's core
    pruning), and with ``m`` members so far a candidate needs ``floor - m`` candidate neighbours
    to be in such a clique: candidates short of that are peeled away before each step (a k-core of
    the candidates), which ends hopeless seeds early. The candidates' neighbour counts are kept up
    to date by subtracting the dropped candidates' rows, so a whole growth costs O(d^2) for a seed
    of degree d.
    """
    S = np.flatnonzero(adj[seed] & (core >= floor))
    if S.size + 1 <= floor:
        return None
    sub = adj.take(S, axis=0).take(S, axis=1)
    cnt = np.count_nonzero(sub, axis=1).astype(np.int64)
    tie = core[S] / (core[S].max() + 1.0)  # in [0, 1): breaks ties only
    cand = np.ones(S.size, dtype=bool)
    members = [seed]
    n_cand = S.size
    while n_cand:
        short = cand & (cnt < floor - len(members))
        while short.any():
            cand &= ~short
            cnt -= np.count_nonzero(sub[short], axis=0)
            short = cand & (cnt < floor - len(members))
        n_cand = int(np.count_nonzero(cand))
        if len(members) + n_cand <= floor:
            return None
        idx = np.flatnonzero(cand)
        c = cnt[idx]
        universal = idx[c == n_cand - 1]
        if universal.size:
            # candidates adjacent to every other candidate have the largest possible count, so the
            # greedy would take them one by one before any other, each removing only itself: take
            # them all in one step (the rest of an inlier clique goes in at once this way)
            members.extend(S[universal].tolist())
            cand[universal] = False
            cnt -= universal.size
            n_cand -= universal.size
            continue
        pick = idx[np.argmax(c + tie[idx])]
        members.append(int(S[pick]))
        dropped = cand & ~sub[pick]
        cand &= sub[pick]
        cnt -= np.count_nonzero(sub[dropped], axis=0)
        n_cand = int(np.count_nonzero(cand))
    return np.asarray(members, dtype=np.int64) if len(members) > floor else None


def _heuristic(adj: np.ndarray, core: np.ndarray, deg: np.ndarray, n_seeds: int, floor: int = 1) -> np.ndarray | None:
    """Best greedy clique of more than ``floor`` nodes from up to ``n_seeds`` seeds, highest core
    numbers first, then highest degree (PMC's heuristic), skipping seeds already inside a clique
    found; None if none. ``core`` may be any upper bound of the core numbers (a node with
    ``core < 1`` is never used)."""
    best: np.ndarray | None = None
    size = floor
    covered = np.zeros(adj.shape[0], dtype=bool)
    tried = 0
    for seed in np.lexsort((-deg, -core)):
        if tried >= n_seeds or core[seed] + 1 <= size:
            break  # cores are non-increasing from here: no later seed can beat the best clique
        if covered[seed]:
            continue
        tried += 1
        found = _greedy_clique(adj, core, int(seed), size)
        if found is not None:
            best, size = found, found.size
            covered[found] = True
    return best


def _bitsets(adj: np.ndarray) -> list[int]:
    """Rows of a boolean matrix as Python ints (bit j of row i = adj[i, j]): arbitrary-length bitsets
    whose AND / popcount run in C, which is what makes the branch and bound affordable in Python."""
    packed = np.packbits(adj, axis=1, bitorder="little")
    return [int.from_bytes(row.tobytes(), "little") for row in packed]


def _colour_sort(P: int, nbr: list[int], kmin: int) -> tuple[list[int], list[int]]:
    """Greedy sequential colouring of the vertex set ``P`` (Tomita's MCQ in San Segundo's bitset
    form): colour classes are independent sets, so a clique in ``P`` has at most as many vertices
    as there are colours. Returns the vertices of colour >= ``kmin`` and their colours in
    non-decreasing colour order; the others can never extend the current clique past the best."""
    order: list[int] = []
    colours: list[int] = []
    k = 0
    # stop once the uncoloured vertices could not reach colour kmin even one colour each
    while P and k + P.bit_count() >= kmin:
        k += 1
        Q = P
        while Q:
            low = Q & -Q
            v = low.bit_length() - 1
            Q &= ~nbr[v]
            Q ^= low
            P ^= low
            if k >= kmin:
                order.append(v)
                colours.append(k)
    return order, colours


class _Budget:
    """Branch-and-bound node and wall-clock budget; ``spend`` is False once either is exhausted."""

    def __init__(self, max_nodes: int, time_limit: float) -> None:
        self.left = max_nodes
        self.deadline = time.perf_counter() + time_limit

    def spend(self) -> bool:
        self.left -= 1
        if self.left < 0:
            return False
        return (self.left & 63) != 0 or time.perf_counter() < self.deadline


def _members(P: int) -> list[int]:
    """The vertices of a bitset, ascending."""
    out = []
    while P:
        low = P & -P
        out.append(low.bit_length() - 1)
        P ^= low
    return out


def _universal(P: int, nbr: list[int]) -> int:
    """The vertices of ``P`` adjacent to every other vertex of ``P``, as a bitset."""
    U = 0
    Q = P
    while Q:
        low = Q & -Q
        Q ^= low
        if P & ~nbr[low.bit_length() - 1] == low:
            U |= low
    return U


class _Frame:
    """One node of the branch and bound: its candidate set, the vertices it added to the clique
    (the branching vertex and the candidates it absorbed), the candidates in colour order with
    their colours, and the next one to branch on (from the end: the highest colours first).

    A candidate adjacent to every other candidate extends every clique of the candidates, so some
    maximum clique holds it: it joins the clique without branching. Checked when the colouring
    says the candidates are dense (as many colours as half the candidates), which is where it
    pays: without it the search walks down a large inlier clique one vertex per level, recolouring
    nearly the whole clique at each.
    """

    __slots__ = ("P", "added", "order", "colours", "i")

    def __init__(self, P: int, added: list[int], nbr: list[int], kmin: int) -> None:
        order, colours = _colour_sort(P, nbr, kmin)
        if colours and 2 * colours[-1] >= P.bit_count():
            U = _universal(P, nbr)
            if U:
                absorbed = _members(U)
                added = added + absorbed
                P &= ~U
                order, colours = _colour_sort(P, nbr, kmin - len(absorbed))
        self.P, self.added, self.order, self.colours = P, added, order, colours
        self.i = len(order) - 1


def _expand(root: int, P: int, nbr: list[int], best: int, budget: _Budget) -> tuple[list[int] | None, bool]:
    """Largest clique containing ``root`` within ``{root} | P`` if it has more than ``best``
    vertices (else None), by depth-first branch and bound with colouring bounds; an explicit stack
    so that cliques of thousands of vertices do not hit Python's recursion limit. The flag is
    False when the budget ran out first."""
    R: list[int] = []
    found: list[int] | None = None
    stack: list[_Frame] = []
    enter: tuple[int, list[int]] | None = (P, [root])  # the next node: its candidates, its new vertices
    while True:
        if enter is not None:
            cand, new_vertices = enter
            enter = None
            # colours below best - |R| + 1 cannot lift the clique past the best
            f = _Frame(cand, new_vertices, nbr, best - len(R) - len(new_vertices) + 1)
            R.extend(f.added)
            if not f.P:  # nothing left to branch on: R is a maximal clique
                if len(R) > best:
                    best, found = len(R), R.copy()
                del R[len(R) - len(f.added):]
            else:
                stack.append(f)
        if not stack:
            return found, True
        f = stack[-1]
        if f.i < 0 or len(R) + f.colours[f.i] <= best:
            stack.pop()  # no vertex left here can lift the clique past the best: back up
            del R[len(R) - len(f.added):]
            continue
        v = f.order[f.i]
        f.i -= 1
        cand = f.P & nbr[v]
        f.P &= ~(1 << v)  # later siblings must not use v again (they would repeat this branch)
        if not budget.spend():
            return found, False
        enter = (cand, [v])


def _exact(adj: np.ndarray, core: np.ndarray, order: np.ndarray, best: np.ndarray,
           budget: _Budget) -> tuple[np.ndarray, bool]:
    """PMC's exact search: for each vertex v of the nodes the cores allow (core >= |best|), the
    largest clique whose earliest vertex in the degeneracy order is v lies in v's later neighbours,
    of which there are at most core(v); branch and bound each such small subproblem.

    First, one greedy colouring of all those nodes (in smallest-last order, which colours well):
    a clique has its vertices in distinct colour classes, so a clique larger than ``best`` needs a
    vertex of colour > |best|. With no such vertex the search is over at once (the usual case of
    one large inlier clique among random outliers); otherwise subproblems that hold none are
    skipped.
    """
    keep = order[core[order] >= best.size]  # degeneracy order restricted: still a degeneracy order
    m = keep.size
    if m <= best.size:
        return best, True
    # bit i = the vertex at position m-1-i of the order: later vertices (higher cores) take the low
    # bits, so v's later neighbours are nbr[v] below v's bit, and colouring meets high cores first
    verts = keep[::-1]
    nbr = _bitsets(adj.take(verts, axis=0).take(verts, axis=1))  # two takes: far cheaper than np.ix_
    high_vertices, _ = _colour_sort((1 << m) - 1, nbr, best.size + 1)
    if not high_vertices:
        return best, True
    high = sum(1 << v for v in high_vertices)
    size, found = best.size, None
    for i in range(m):
        P = nbr[i] & ((1 << i) - 1)
        if P.bit_count() + 1 <= size or not (P | (1 << i)) & high:
            continue
        clique, complete = _expand(i, P, nbr, size, budget)
        if clique is not None:
            size, found = len(clique), clique
        if not complete:
            return (best if found is None else np.sort(verts[found])), False
    return (best if found is None else np.sort(verts[found])), True


def max_clique(adj: np.ndarray, *, n_seeds: int = _N_SEEDS, max_nodes: int = _EXACT_MAX_NODES,
               time_limit: float = _EXACT_TIME_LIMIT,
               max_exact_vertices: int = _EXACT_MAX_VERTICES) -> tuple[np.ndarray, bool]:
    """A maximum clique of an undirected graph, and whether it is proven maximum.

    Parameters
    ----------
    adj : (n, n) bool array
        Symmetric adjacency without self-loops.
    n_seeds : int
        Seeds of the greedy heuristic (highest core numbers first); 0 skips it.
    max_nodes : int
        Branch-and-bound nodes the exact search may expand; 0 skips the exact search.
    time_limit : float
        Wall-clock seconds the exact search may take.
    max_exact_vertices : int
        The exact search runs only when at most this many nodes survive the core pruning.

    Returns
    -------
    indices : (k,) int array
        The clique's nodes, ascending (one node for a graph without edges, none for an empty one).
    proven : bool
        True when no larger clique exists: the exact search finished, or no node has a core
        number large enough to be in a larger clique.
    """
    m = _adjacency(adj)
    deg = np.count_nonzero(m, axis=1)
    core, order = _peel(m, deg)
    return _max_clique(m, deg, core, order, n_seeds, _Budget(max_nodes, time_limit), max_exact_vertices)


def _max_clique(adj: np.ndarray, deg: np.ndarray, core: np.ndarray, order: np.ndarray, n_seeds: int,
                budget: _Budget, max_exact_vertices: int) -> tuple[np.ndarray, bool]:
    n = adj.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64), True
    found = _heuristic(adj, core, deg, n_seeds)
    best = np.zeros(1, dtype=np.int64) if found is None else np.sort(found)  # one node is a clique
    # a node can be in a clique larger than `best` only if core >= |best| (clique of k => core >= k-1)
    n_open = int(np.count_nonzero(core >= best.size))
    if n_open <= best.size:
        return best, True
    if n_open > max_exact_vertices or budget.left <= 0:
        return best, False
    return _exact(adj, core, order, best, budget)


# ----------------------------------------------------------------------------- rotation
def _kabsch(u: np.ndarray, v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Rotation minimising sum_k w_k ||v_k - R u_k||^2 (no centring: the measurements are already
    translation-free)."""
    return kabsch_rotation((u * w[:, None]).T @ v)


def _gnc_tls(u: np.ndarray, v: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray]:
    """GNC-TLS rotation and its final weights (1 = inlier, 0 = outlier)."""
    m = u.shape[0]
    w = np.ones(m)
    R = _kabsch(u, v, w)
    if m < 2:
        return R, w
    c2 = bound * bound
    r2 = np.sum((v - u @ R.T) ** 2, axis=1)
    # GNC (Yang et al. 2020): start from the convex surrogate of TLS, mu small enough that every
    # residual lies in its quadratic region, mu = c^2 / (2 r_max^2 - c^2); mu <= 0 means every
    # residual is already well inside the bound (least squares is the answer)
    denom = 2.0 * float(r2.max()) / c2 - 1.0
    if denom <= 0:
        return R, w
    mu = 1.0 / denom
    prev_cost = np.inf
    for _ in range(_GNC_MAX_ITERATIONS):
        # closed-form weights of the TLS surrogate at this mu (GNC paper, TLS weight update):
        # 1 inside mu/(mu+1) c^2, 0 beyond (mu+1)/mu c^2, c sqrt(mu (mu+1)) / r - mu between
        lo, hi = mu / (mu + 1.0) * c2, (mu + 1.0) / mu * c2
        w_new = np.where(r2 <= lo, 1.0, np.where(r2 >= hi, 0.0,
                                                   np.sqrt(c2 * mu * (mu + 1.0) / np.maximum(r2, 1e-300)) - mu))
        if not w_new.any():
            break  # nothing left to fit: keep the previous rotation
        binary_unchanged = np.array_equal(w_new, w) and np.all((w_new == 0.0) | (w_new == 1.0))
        w = w_new
        R = _kabsch(u, v, w)
        r2 = np.sum((v - u @ R.T) ** 2, axis=1)
        # converge on the weighted surrogate (as TEASER++ does), not on the TLS cost: that one is flat
        # while most residuals are beyond the bound, which would stop GNC before it has started
        cost = float(w @ r2)
        if binary_unchanged or abs(prev_cost - cost) <= 1e-12 * m * c2:
            break
        prev_cost = cost
        mu *= _GNC_FACTOR
    return R, w


def gnc_tls_rotation(u: np.ndarray, v: np.ndarray, bound: float) -> np.ndarray:
    """Robust rotation from vector pairs by GNC-TLS.

    Parameters
    ----------
    u, v : (m, 3) arrays
        Translation-free measurements with ``v_k ~ R u_k`` for the inliers (e.g. ``a_i - a_j`` and
        ``b_i - b_j``); at least 2 pairs, and not all parallel, for a unique rotation.
    bound : float
        Largest residual ``||v_k - R u_k||`` of an inlier (for differences of two points each within
        ``noise_bound`` of the truth: ``2 noise_bound``).

    Returns
    -------
    (3, 3) array
        The rotation minimising ``sum_k min(||v_k - R u_k||^2, bound^2)``, found by graduated
        non-convexity (a local method: it is reliable up to a large outlier share, not certified).

    Raises
    ------
    RegistrationError
        For non-finite or mis-shaped input, or a bound that is not positive.
    """
    u, v = _pairs(u, v)
    if u.shape[0] < 2:
        raise RegistrationError(f"a rotation needs at least 2 vector pairs, got {u.shape[0]}")
    return _gnc_tls(u, v, _bound(bound, "bound"))[0]


# ----------------------------------------------------------------------------- translation
def _tls_1d(x: np.ndarray, c: float) -> np.ndarray:
    """Exact minimiser of sum_i min((x_i - t)^2, c^2) per column of x (m, k) by adaptive voting.

    Between consecutive interval endpoints x_i -/+ c the set of measurements within c of t is
    constant, and for a fixed set A the TLS cost is minimised by mean(A) with value
    sum_A (x - mean)^2 + c^2 (m - |A|). Sweeping the sorted endpoints with running sums gives every
    such set's cost at once (TEASER, adaptive voting); the smallest one is the global optimum.
    """
    m, k = x.shape
    shift = np.median(x, axis=0)  # centring keeps the running sums of squares well-conditioned
    y = x - shift
    ends = np.concatenate([y - c, y + c])
    # +1 where an interval opens, -1 where it closes; a stable sort keeps the openings (listed first)
    # ahead of closings at a tie, as the intervals are closed
    o = np.argsort(ends, axis=0, kind="stable")
    s = np.where(o < m, 1.0, -1.0)
    ys = np.take_along_axis(np.concatenate([y, y]), o, axis=0)
    cnt = np.cumsum(s, axis=0)
    s1 = np.cumsum(s * ys, axis=0)
    s2 = np.cumsum(s * ys * ys, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        cost = np.where(cnt > 0.5, s2 - s1 * s1 / cnt + c * c * (m - cnt), np.inf)
    best = np.argmin(cost, axis=0)
    cols = np.arange(k)
    return s1[best, cols] / cnt[best, cols] + shift


def tls_translation(residuals: np.ndarray, bound: float) -> np.ndarray:
    """Translation from vectors ``t_i ~ t`` (e.g. ``b_i - R a_i``) by component-wise TLS.

    Parameters
    ----------
    residuals : (m, 3) array
        Per-match translation votes, at least one.
    bound : float
        Largest per-component deviation ``|t_i,x - t_x|`` of an inlier (``noise_bound``: a residual
        within it in norm is within it in every component).

    Returns
    -------
    (3,) array
        Per component, the exact minimiser of ``sum_i min((t_i - t)^2, bound^2)``.

    Raises
    ------
    RegistrationError
        For non-finite or mis-shaped input, or a bound that is not positive.
    """
    x = _points(residuals, "residuals")
    if x.shape[0] == 0:
        raise RegistrationError("a translation needs at least one vote, got none")
    return _tls_1d(x, _bound(bound, "bound"))


# ----------------------------------------------------------------------------- registration
def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _pose_from_clique(a: np.ndarray, b: np.ndarray, clique: np.ndarray, noise_bound: float,
                      rng: np.random.Generator) -> np.ndarray:
    """TEASER's decoupled solve on one clique: GNC-TLS rotation on the clique's pairwise
    differences, then adaptive-voting translation on its members."""
    k = clique.size
    if k * (k - 1) // 2 <= _MAX_ROTATION_PAIRS:
        i, j = np.triu_indices(k, 1)
    else:
        # a bounded random sample of the pairs: the rotation is overdetermined long before all of
        # k (k - 1) / 2 pairs are used, and GNC's cost per iteration is linear in them
        i = rng.integers(0, k, _MAX_ROTATION_PAIRS)
        j = (i + rng.integers(1, k, _MAX_ROTATION_PAIRS)) % k
    ai, bi = a[clique], b[clique]
    # difference of two points each within noise_bound of the truth: within 2 noise_bound
    R, _ = _gnc_tls(ai[j] - ai[i], bi[j] - bi[i], 2.0 * noise_bound)
    t = _tls_1d(bi - ai @ R.T, noise_bound)
    return _pose(R, t)


def _tls_cost(a: np.ndarray, b: np.ndarray, T: np.ndarray, noise_bound: float) -> tuple[float, np.ndarray]:
    """Truncated least-squares cost sum_i min(r_i^2, noise_bound^2) of a pose over all matches, and
    its inliers (r_i <= noise_bound)."""
    r2 = np.sum((b - (a @ T[:3, :3].T + T[:3, 3])) ** 2, axis=1)
    c2 = noise_bound * noise_bound
    return float(np.minimum(r2, c2).sum()), np.flatnonzero(r2 <= c2)


def _polish(a: np.ndarray, b: np.ndarray, T: np.ndarray, noise_bound: float) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares refits on the inliers while they lower the TLS cost over all matches (the
    objective TEASER minimises; the inlier count alone is too coarse: a better pose can trade one
    borderline inlier for a tighter fit of the others). The clique's pose carries the error of a
    few pairs; refitting moves it, and its inlier set, towards the pose the inliers agree on.
    Returns the pose and its inliers."""
    cost, inl = _tls_cost(a, b, T, noise_bound)
    for _ in range(_POLISH_ITERATIONS):
        if inl.size < 3:
            break
        T2 = procrustes(a[inl], b[inl], np.ones(inl.size))
        cost2, inl2 = _tls_cost(a, b, T2, noise_bound)
        if cost2 >= cost:
            break
        T, cost, inl = T2, cost2, inl2
    return T, inl


def _separated(T1: np.ndarray, T2: np.ndarray, centre: np.ndarray, separation: tuple[float, float]) -> bool:
    """True when two poses differ by more than ``separation = (rotation deg, translation)``: the
    rotation angle of R1^T R2, and the distance between the images of ``centre`` (the matches'
    centroid, so the translation test does not depend on where the source frame's origin is)."""
    cosang = (np.trace(T1[:3, :3].T @ T2[:3, :3]) - 1.0) / 2.0
    angle = float(np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))))
    shift = float(np.linalg.norm((T1[:3, :3] - T2[:3, :3]) @ centre + T1[:3, 3] - T2[:3, 3]))
    return angle > separation[0] or shift > separation[1]


def _hypothesis(ag: np.ndarray, bg: np.ndarray, a: np.ndarray, b: np.ndarray, clique: np.ndarray, nb: float,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Pose of one clique (of the graph's matches ``ag, bg``) and its inliers among all matches."""
    return _polish(a, b, _pose_from_clique(ag, bg, clique, nb, rng), nb)


def _chance_clique(n: int, n_edges: int) -> int:
    """Size of clique a random graph with ``n`` nodes and ``n_edges`` edges typically has, at
    least 2: a later hypothesis must come from a larger clique, else it is likely a chance
    coincidence of outliers. The clique number of G(n, p) concentrates near
    2 log_b n - 2 log_b log_b n + 2 log_b(e / 2) + 1 with b = 1 / p (Matula 1976; Bollobas,
    *Random Graphs*, ch. 11); rounded up, plus one because consistency graphs are geometric, not
    independent, and have somewhat larger chance cliques."""
    p = 2.0 * n_edges / max(n * (n - 1), 1)
    if n < 3 or p <= 0.0:
        return 2
    if p >= 1.0:
        return n
    lb = np.log(1.0 / p)
    logn = np.log(n) / lb
    est = 2.0 * logn - 2.0 * np.log(max(logn, 1.0)) / lb + 2.0 * np.log(np.e / 2.0) / lb + 1.0
    return max(2, int(np.ceil(est)) + 1)


def _separation(separation: tuple[float, float]) -> tuple[float, float]:
    try:
        rot, trans = (float(v) for v in separation)
    except (TypeError, ValueError):
        raise RegistrationError(f"separation must be (rotation deg, translation), got {separation!r}") from None
    if not (np.isfinite(rot) and np.isfinite(trans) and rot >= 0 and trans >= 0):
        raise RegistrationError(f"separation must be two finite non-negative numbers, got {separation!r}")
    return rot, trans


def _distinct(T: np.ndarray, inl: np.ndarray, kept: CliqueHypothesis, centre: np.ndarray,
              separation: tuple[float, float]) -> bool:
    """A new hypothesis is distinct from a kept one when the poses are separated and at most half
    of its inliers are the kept one's: a clique of near-inliers (matches just beyond the bound,
    often bunched in one region) gives a pose a few degrees off the kept one that mostly re-counts
    its inliers, whereas a genuinely different pose (a symmetry) explains other matches."""
    shared = np.count_nonzero(np.isin(inl, kept.inliers, assume_unique=True))
    return bool(2 * shared <= inl.size) and _separated(T, kept.T, centre, separation)


def tls_register(a: np.ndarray, b: np.ndarray, noise_bound: float, *, max_hypotheses: int = 3,
                 max_matches: int = 5000, separation: tuple[float, float] | None = None,
                 rng: np.random.Generator | int | None = 0) -> CliqueSolution:
    """Robust rigid registration from putative correspondences, TEASER++ style.

    Parameters
    ----------
    a, b : (n, 3) arrays
        Source and target keypoints (e.g. FPFH matches); row ``i`` of ``a`` matched to row ``i``
        of ``b``. Most may be outliers.
    noise_bound : float
        Largest residual ``||b_i - (R a_i + t)||`` of an inlier, in the points' unit.
    max_hypotheses : int
        Hypotheses returned at most.
    max_matches : int
        Only the first ``max_matches`` rows build the graph (its memory and time grow as n^2);
        sort the matches best first. The inliers are still counted over all rows.
    separation : (float, float) or None
        ``(rotation deg, translation)``: a later hypothesis is kept only if it differs from every
        kept one by more than this in rotation angle or in where it moves the matches' source
        centroid. None: ``(5 deg, 5 noise_bound)``.
    rng : Generator, int or None
        Randomness of the pair sample given to the rotation when a clique is large.

    Returns
    -------
    CliqueSolution
        Up to ``max_hypotheses`` hypotheses, most inliers first; none when there are fewer than 3
        matches or no clique of 3.

    Notes
    -----
    The first hypothesis comes from the largest clique (greedy heuristic, then the exact search
    with a node and wall-clock budget: on a hard graph the result can depend on the machine's
    speed, and ``max_clique_proven`` says whether it finished). Each later one comes from the
    largest clique the heuristic finds among the matches no kept hypothesis explains (neither its
    clique nor its inliers), and only if that clique is larger than a random graph of the same
    density typically holds; it is kept if its pose is separated from every kept one
    (``separation``) and at most half of its inliers are a kept one's. So fewer than
    ``max_hypotheses`` come back when the scene has no other plausible pose.

    Raises
    ------
    RegistrationError
        For non-finite or mis-shaped points, ``noise_bound`` that is not positive, or options out of
        range.
    """
    a, b = _pairs(a, b)
    nb = _bound(noise_bound)
    if max_hypotheses < 1 or max_matches < 1:
        raise RegistrationError(f"max_hypotheses and max_matches must be >= 1, got {max_hypotheses}, {max_matches}")
    sep = (5.0, 5.0 * nb) if separation is None else _separation(separation)
    gen = np.random.default_rng(rng)
    n = min(a.shape[0], int(max_matches))
    if n < 3:
        return CliqueSolution((), n, 0, False)
    ag, bg = a[:n], b[:n]
    adj = _consistency_graph(ag, bg, nb)
    deg = np.count_nonzero(adj, axis=1)
    n_edges = int(deg.sum()) // 2
    core, order = _peel(adj, deg)
    # the first clique is the one whose maximality is reported: heuristic, then the exact search
    clique, proven = _max_clique(adj, deg, core, order, _N_SEEDS, _Budget(_EXACT_MAX_NODES, _EXACT_TIME_LIMIT),
                                 _EXACT_MAX_VERTICES)
    if clique.size < 3:
        return CliqueSolution((), n, n_edges, proven)
    centre = a.mean(axis=0)
    kept: list[CliqueHypothesis] = []
    alive = np.ones(n, dtype=bool)
    # Each later round takes the largest clique (heuristic only) of the matches no earlier round
    # explains, if it is larger than chance; a round that repeats a kept pose (near-inliers just
    # beyond the bound) is skipped, so a few extra rounds are allowed.
    for _ in range(max_hypotheses + 2):
        T, inl = _hypothesis(ag, bg, a, b, clique, nb, gen)
        if inl.size >= 3 and all(_distinct(T, inl, h, centre, sep) for h in kept):
            kept.append(CliqueHypothesis(T, int(inl.size), int(clique.size), inl))
            if len(kept) >= max_hypotheses:
                break
        alive[clique] = False
        alive[inl[inl < n]] = False
        removed = np.flatnonzero(~alive)
        if n - removed.size < 3:
            break
        # edges left among the alive matches: all, minus those touching a removed one
        n_left = n_edges - int(deg[removed].sum()) + int(np.count_nonzero(adj[np.ix_(removed, removed)])) // 2
        # the whole graph's cores bound the cores of what is left: removed matches get -1, never used
        found = _heuristic(adj, np.where(alive, core, -1), deg, _N_SEEDS, _chance_clique(n - removed.size, n_left))
        if found is None:
            break
        clique = found
    kept.sort(key=lambda h: (-h.n_inliers, -h.clique_size))
    return CliqueSolution(tuple(kept), n, n_edges, proven)
