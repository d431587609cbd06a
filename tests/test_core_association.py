"""The compiled kd-tree and association (src/core/kdtree.hpp, src/core/association.cpp) against the references.

* ``_core.KdTree.match`` equals brute force (indices exactly, distances to the last bit: both sum the
  squared differences in axis order) on random 2D and 3D data without ties, with and without the
  distance gate, with a warm start from a perturbed previous match, on 1 and 2 threads;
* ``knn`` / ``neighbour_spacing`` equal cKDTree's k-query;
* exact ties go to the smallest target index (cKDTree and small_gicp leave them undefined, so the
  other comparisons use tie-free random data);
* ``_core.associate`` equals the numpy ``associate`` (``sel`` / ``tidx`` exactly, ``src_t`` to 1e-12)
  for every combination of normal gate, mutual check and trimming (a fixed ratio and the automatic one,
  ``weighting.trimming.auto_ratio``), on random and on real data.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from registration import compiled, lie
from registration.correspondences import KDTreeMatcher, associate
from registration.types import Cloud

core = compiled.core()
if core is None:
    pytest.skip("the compiled core is not built (or REGISTRATION_PURE_PYTHON=1)", allow_module_level=True)

DATA = Path(__file__).resolve().parents[1] / "registration/resources/data"


def _brute(q: np.ndarray, p: np.ndarray, bound: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Nearest neighbour by brute force: d2 summed in axis order, the first (smallest) index on ties."""
    d2 = (q[:, None, 0] - p[None, :, 0]) ** 2
    for a in range(1, q.shape[1]):
        d2 = d2 + (q[:, None, a] - p[None, :, a]) ** 2
    i = d2.argmin(1)
    d = np.sqrt(d2[np.arange(len(q)), i])
    if bound is not None:
        far = ~(d <= bound)
        d[far], i[far] = np.inf, -1
    return d, i


def _random(dim: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    p = rng.uniform(-5, 5, (3000, dim))
    q = rng.uniform(-6, 6, (1500, dim))  # some outside the target's box
    return p, q


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("bound", [None, 0.3])
def test_match_equals_brute_force(dim, threads, bound):
    p, q = _random(dim, 10 + dim)
    tree = core.KdTree(p, threads)
    bd, bi = _brute(q, p, bound)
    d, i = tree.match(q, bound, threads=threads)
    assert d.shape == (len(q),) and i.dtype == np.int64
    np.testing.assert_array_equal(i, bi)
    np.testing.assert_array_equal(d, bd)
    if bound is not None:
        assert 0 < np.sum(i < 0) < len(q)  # the gate does cut here
    # warm start: the matches of slightly moved queries, some of them wrong or missing
    rng = np.random.default_rng(dim)
    _, prev = _brute(q + rng.normal(0, 0.05, q.shape), p, bound)
    prev[::7] = rng.integers(0, len(p), prev[::7].shape)
    prev[::11] = -1
    d2, i2 = tree.match(q, bound, prev=prev, threads=threads)
    np.testing.assert_array_equal(i2, bi)
    np.testing.assert_array_equal(d2, bd)


@pytest.mark.parametrize("dim", [2, 3])
def test_knn_and_spacing_equal_ckdtree(dim):
    p, q = _random(dim, 20 + dim)
    tree = core.KdTree(p)
    for k in (1, 5, 16):
        idx, d2 = tree.knn(q, k, threads=2)
        rd, ri = cKDTree(p).query(q, k=k)
        np.testing.assert_array_equal(idx, ri.reshape(len(q), k))
        np.testing.assert_allclose(np.sqrt(d2), rd.reshape(len(q), k), rtol=1e-12)
    rd, _ = cKDTree(p).query(p, k=2)
    np.testing.assert_allclose(tree.neighbour_spacing(p), rd[:, 1], rtol=1e-12)
    assert tree.knn(q[:3], 10**6)[0].shape == (3, len(p))  # k clamped to the target size


@pytest.mark.parametrize("dim", [2, 3])
def test_ties_go_to_the_smallest_index(dim):
    # an integer grid, each point twice: every query at a grid point or a cell centre has ties
    g = np.stack(np.meshgrid(*[np.arange(6.0)] * dim, indexing="ij"), -1).reshape(-1, dim)
    p = np.concatenate([g, g[::-1]])
    q = np.concatenate([g, g[:-1] + 0.5])
    tree = core.KdTree(p)
    bd, bi = _brute(q, p, None)
    d, i = tree.match(q, None)
    np.testing.assert_array_equal(i, bi)
    np.testing.assert_array_equal(d, bd)
    d, i = tree.match(q, None, prev=np.full(len(q), len(p) - 1, dtype=np.int64))  # a hint does not change it
    np.testing.assert_array_equal(i, bi)
    idx, _ = tree.knn(q, 4)
    np.testing.assert_array_equal(idx[:, 0], bi)


def test_parallel_build_equals_serial():
    # from 200k points the build runs as OpenMP tasks; the tree (and every answer) must not change
    rng = np.random.default_rng(4)
    p = rng.uniform(-1, 1, (210_000, 2))
    q = rng.uniform(-1, 1, (3000, 2))
    d1, i1 = core.KdTree(p, 1).match(q, 0.01)
    d2, i2 = core.KdTree(p, 2).match(q, 0.01)
    np.testing.assert_array_equal(i1, i2)
    np.testing.assert_array_equal(d1, d2)
    rd, ri = cKDTree(p).query(q, k=1, distance_upper_bound=0.01)
    np.testing.assert_array_equal(i1, np.where(ri >= len(p), -1, ri))


def test_empty_and_tiny_trees():
    empty = core.KdTree(np.zeros((0, 3)))
    d, i = empty.match(np.zeros((2, 3)), None)
    assert np.all(np.isinf(d)) and np.all(i == -1) and empty.knn(np.zeros((2, 3)), 3)[0].shape == (2, 0)
    one = core.KdTree(np.ones((1, 2)))
    np.testing.assert_array_equal(one.match(np.zeros((2, 2)), None)[1], [0, 0])
    assert np.all(np.isinf(one.neighbour_spacing(np.zeros((2, 2)))))


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="points"):
        core.KdTree(np.zeros((5, 4)))
    tree = core.KdTree(np.random.default_rng(0).random((10, 3)))
    assert tree.dim == 3 and len(tree) == 10 and isinstance(tree, core.Matcher)
    with pytest.raises(ValueError, match="query"):
        tree.match(np.zeros((4, 2)), None)
    with pytest.raises(ValueError, match="prev"):
        tree.match(np.zeros((4, 3)), None, prev=np.zeros(3, dtype=np.int64))


def test_kdtree_matcher_uses_the_core_tree():
    p, q = _random(3, 5)
    m = KDTreeMatcher(p)
    assert isinstance(m.core, core.KdTree)
    d, i = m.match(q, 0.4)
    np.testing.assert_array_equal(i, _brute(q, p, 0.4)[1])
    np.testing.assert_allclose(m.neighbour_spacing(p), cKDTree(p).query(p, k=2)[0][:, 1], rtol=1e-12)


# ------------------------------------------------------------------------------------ associate
def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _random_pair(dim: int, seed: int):
    rng = np.random.default_rng(seed)
    tgt = rng.uniform(-3, 3, (1200, dim))
    src = tgt[rng.permutation(1200)[:900]] + rng.normal(0, 0.05, (900, dim))
    return (Cloud(src, normals=_unit(rng.normal(size=(900, dim)))),
            Cloud(tgt, normals=_unit(rng.normal(size=(1200, dim)))))


def _pca_normals(points: np.ndarray, k: int) -> np.ndarray:
    """(N, d) unit normals from the k nearest neighbours (kept here: the preparation may be compiled too)."""
    _, nbr = cKDTree(points).query(points, k=k)
    x = points[nbr] - points[nbr].mean(1, keepdims=True)
    return np.linalg.eigh(np.einsum("nki,nkj->nij", x, x))[1][:, :, 0]


def _real_pair(dim: int):
    """Source, target (with normals) and reference pose: the LiDAR pair (every 25th valid point) or two ACES scans."""
    if dim == 3:
        from registration.io import load_cloud

        clouds = []
        for name in ("source", "target"):
            c = load_cloud(DATA / f"lidar-pair/{name}.ply")
            pts = c.points[np.isfinite(c.points).all(1) & ((c.points ** 2).sum(1) > 0)][::25]
            clouds.append(Cloud(pts, normals=_pca_normals(pts, 10)))
        return clouds[0], clouds[1], np.loadtxt(DATA / "lidar-pair/T_target_source.txt")
    from registration.io.scans2d import read_carmen, scan_to_cloud
    from registration.preprocess import scan_normals

    scans = read_carmen(DATA / "carmen-2d/aces.clf.bz2")[100:104:3]
    clouds = [scan_to_cloud(s, max_range=50.0) for s in scans]
    clouds = [Cloud(c.points, normals=scan_normals(c)[0]) for c in clouds]
    T = lie.inverse(scans[1].T_world_laser) @ scans[0].T_world_laser
    return clouds[0], clouds[1], T


def _check_associate(src: Cloud, tgt: Cloud, T: np.ndarray, dmax: float, monkeypatch) -> list[float]:
    with monkeypatch.context() as mp:  # the numpy reference: cKDTree / small_gicp
        mp.setenv(compiled.PURE_ENV, "1")
        ref_matcher = KDTreeMatcher(tgt.points)
    assert ref_matcher.core is None
    tree = core.KdTree(tgt.points)
    kept: list[float] = []  # the automatic trimming's shares
    for gate, mutual, trim in itertools.product([None, 30.0], [False, True], [1.0, 0.7, "auto"]):
        cfg = SimpleNamespace(normal_gate_deg=gate, mutual=mutual, trim_ratio=trim)
        src_t, sel, tidx = associate(ref_matcher, src, tgt, T, dmax, cfg)
        if trim != 1.0:  # numpy's argpartition breaks ties at the cut arbitrarily: the data must have none
            d, _ = ref_matcher.match(src_t, dmax)
            gated = associate(ref_matcher, src, tgt, T, dmax, SimpleNamespace(**{**vars(cfg), "trim_ratio": 1.0}))[1]
            cut = np.sort(d[gated])[len(sel) - 1: len(sel) + 1]
            assert len(cut) < 2 or cut[0] < cut[1], "a tie at the trimming cut: choose other data or another ratio"
            if trim == "auto":
                kept.append(len(sel) / max(gated.size, 1))
        gmin = None if gate is None else float(np.cos(np.deg2rad(gate)) - 1e-12)
        for threads in (1, 2):
            c_t, c_sel, c_tidx = core.associate(tree, src.points, src.normals, tgt.points, tgt.normals, T, dmax,
                                                gmin, mutual, -1.0 if trim == "auto" else trim, threads)
            np.testing.assert_allclose(c_t, src_t, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(c_sel, sel, err_msg=f"gate={gate} mutual={mutual} trim={trim}")
            np.testing.assert_array_equal(c_tidx, tidx)
        assert len(sel) > 3
    return kept


@pytest.mark.parametrize("dim", [2, 3])
def test_associate_equals_numpy_on_random_data(dim, monkeypatch):
    src, tgt = _random_pair(dim, 30 + dim)
    T = lie.from_xytheta(0.02, -0.01, 0.01) if dim == 2 else lie.exp(np.r_[0.02, -0.01, 0.01, 0.01, 0.0, -0.01])
    _check_associate(src, tgt, T, 0.1, monkeypatch)


@pytest.mark.parametrize("dim", [2, 3])
def test_associate_equals_numpy_on_real_data(dim, monkeypatch):
    src, tgt, T = _real_pair(dim)
    kept = _check_associate(src, tgt, T, 1.0 if dim == 3 else 0.5, monkeypatch)
    assert min(kept) < 1.0  # the automatic ratio does cut on real data: the comparison covers its cut
