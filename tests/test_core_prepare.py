"""The compiled preparation (src/core/prepare.cpp) against the references it replaces.

* voxel centroids bit-identical to Open3D's ``voxel_down_sample``, in the same order as
  ``spatial_order`` of Open3D's centroids (2D lifted to z = 0, 3D; random and real data; 1, 2 and
  5 threads), through ``_core.voxel_downsample`` and ``preprocess.voxel_downsample``;
* ``spatial_order``: the same permutation from numpy and the core, ties (one Morton cell) in
  (x, y, z, index) order, also on data made of ties (a grid, duplicated points);
* normals as Open3D's ``estimate_normals(KNN(k))``: the same bits on voxelised clouds; on raw
  clouds within 1e-9 rad wherever the k-th neighbour is not tied in distance with the (k+1)-th
  (on ties the two trees may keep different neighbours) and the neighbourhood is not degenerate;
* ``pca_normals`` (up to sign), linearity and ``gicp_covariances`` within 1e-9 of numpy's
  ``eigh`` under the same conditions, 2D and 3D;
* edge cases: Open3D's errors, empty and tiny clouds, coincident points, ``_core.prepare``.

The reference path is the same public function with ``REGISTRATION_PURE_PYTHON=1``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial import cKDTree

from registration import compiled
from registration import preprocess as pp
from registration.types import Cloud

core = compiled.core()
if core is None:
    pytest.skip("the compiled core is not built (or REGISTRATION_PURE_PYTHON=1)", allow_module_level=True)

DATA = Path(__file__).resolve().parents[1] / "registration/resources/data"


def pure(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` on the numpy / Open3D path (compiled.core() reads the variable at every call)."""
    saved = os.environ.get(compiled.PURE_ENV)
    os.environ[compiled.PURE_ENV] = "1"
    try:
        return fn(*args)
    finally:
        if saved is None:
            del os.environ[compiled.PURE_ENV]
        else:
            os.environ[compiled.PURE_ENV] = saved


def _load(name: str) -> np.ndarray:
    from registration.io import load_cloud

    p = load_cloud(DATA / name).points
    return np.ascontiguousarray(p[np.einsum("ij,ij->i", p, p) > 0])


@pytest.fixture(scope="module")
def lidar() -> np.ndarray:
    """The bundled LiDAR source scan without its (0, 0, 0) returns, centred as ICP.prepare does."""
    p = _load("lidar-pair/source.ply")
    return p - pp.centroid(p)


@pytest.fixture(scope="module")
def bunny() -> np.ndarray:
    return _load("bunny-scans/bun000.ply.xz")


def _aces_scan() -> np.ndarray:
    from registration.io.scans2d import read_carmen, scan_to_cloud

    return np.ascontiguousarray(scan_to_cloud(read_carmen(DATA / "carmen-2d/aces.clf.bz2")[10]).points)


def _untied(p: np.ndarray, k: int) -> np.ndarray:
    """Points whose k-th nearest neighbour is strictly closer than the (k+1)-th: one neighbourhood."""
    d, _ = cKDTree(p).query(p, k + 1)
    return d[:, k - 1] < d[:, k]


def _eigengap(p: np.ndarray, k: int) -> np.ndarray:
    """(lambda_1 - lambda_0) / lambda_max of each k-neighbourhood's covariance."""
    _, nbr = cKDTree(p).query(p, k)
    P = p[nbr] - p[nbr].mean(axis=1, keepdims=True)
    ev = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", P, P) / k)
    return (ev[:, 1] - ev[:, 0]) / np.maximum(ev[:, -1], 1e-300)


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between unoriented unit vectors (rad), accurate near 0 (unlike arccos of the dot)."""
    s = np.where(np.einsum("ij,ij->i", a, b) < 0, -1.0, 1.0)
    return 2.0 * np.arcsin(np.clip(np.linalg.norm(a - s[:, None] * b, axis=1) / 2.0, 0.0, 1.0))


# ---------------------------------------------------------------------------------------------
# voxels and order


def _voxel_cases(lidar: np.ndarray, bunny: np.ndarray) -> list[tuple[str, np.ndarray, float]]:
    rng = np.random.default_rng(0)
    return [
        ("random 3D", rng.uniform(-5, 5, (20000, 3)), 0.3),
        ("random 2D", rng.uniform(-5, 5, (20000, 2)), 0.1),
        ("grid 3D (points on voxel faces)", np.round(rng.uniform(0, 4, (5000, 3)), 1), 0.1),
        ("lidar 0.25", lidar, 0.25),
        ("lidar 1.0", lidar, 1.0),
        ("lidar uncentred 0.25", lidar + [350.25, -81.5, 12.0], 0.25),
        ("lidar as 2D 0.1", np.ascontiguousarray(lidar[:, :2]), 0.1),
        ("bunny 3 mm", bunny, 0.003),
    ]


def test_voxels_are_open3d_centroids_in_spatial_order(lidar, bunny):
    for name, p, v in _voxel_cases(lidar, bunny):
        ref = pure(pp.voxel_downsample, Cloud(p), v).points
        for threads in (1, 2, 5):  # 5: more voxel partitions than cores
            ours = core.voxel_downsample(p, v, threads)
            assert ours.shape == ref.shape and np.array_equal(ours, ref), (name, threads)
        assert np.array_equal(pp.voxel_downsample(Cloud(p), v).points, ref), name


def test_voxel_grid_beyond_63_bits_falls_back_to_open3d():
    p = np.random.default_rng(1).uniform(0, 1e4, (200, 3))  # 1e9 voxels per axis: 90 bits, < INT_MAX
    assert core.voxel_downsample(p, 1e-5, 0) is None
    assert np.array_equal(pp.voxel_downsample(Cloud(p), 1e-5).points, pure(pp.voxel_downsample, Cloud(p), 1e-5).points)
    with pytest.raises(OverflowError):
        core.prepare(p, 1e-5, 7, True, 0)


def test_voxel_errors_are_open3d_errors():
    p = np.random.default_rng(2).uniform(0, 10, (50, 3))
    for v in (0.0, -1.0, 1e-10):  # <= 0; a grid of more than INT_MAX voxels along an axis
        with pytest.raises(RuntimeError) as theirs:
            pure(pp.voxel_downsample, Cloud(p), v)
        with pytest.raises(RuntimeError) as ours:
            pp.voxel_downsample(Cloud(p), v)
        assert str(ours.value) in str(theirs.value)


def test_spatial_order_is_the_same_total_order():
    rng = np.random.default_rng(3)
    cases = [
        (rng.uniform(0, 10, (20000, 3)), 0.3),
        (rng.uniform(0, 10, (20000, 2)), 0.05),
        (np.round(rng.uniform(0, 10, (5000, 3)), 1), 0.5),  # every cell holds many points
        (np.round(rng.uniform(0, 10, (5000, 2)), 1), 0.5),
        (np.repeat(rng.uniform(0, 1, (300, 3)), 3, axis=0), 0.1),  # exact duplicates: by index
        (np.zeros((4, 3)), 1.0),
        (np.zeros((1, 2)), 1.0),
        (np.zeros((0, 3)), 1.0),
    ]
    for p, cell in cases:
        ref = pp.spatial_order(p, cell)  # numpy
        ours = core.spatial_order(np.ascontiguousarray(p), cell)
        assert ours.dtype == np.int64 and np.array_equal(ours, ref), (p.shape, cell)
        assert np.array_equal(np.sort(ref), np.arange(len(p)))
    # the tie order: within one Morton cell, (x, y, z) lexicographic, then index
    p, cell = cases[2]
    o = pp.spatial_order(p, cell)
    cellid = np.floor((p[o] - p.min(axis=0)) / cell).astype(np.int64)
    same = np.all(cellid[1:] == cellid[:-1], axis=1)
    assert same.sum() > 1000
    a, b = p[o][:-1][same], p[o][1:][same]
    first = np.argmax(a != b, axis=1)  # first differing axis (0 for duplicates)
    rows = np.arange(len(a))
    assert np.all((a[rows, first] < b[rows, first]) | np.all(a == b, axis=1))
    dup = np.all(a == b, axis=1)
    assert np.all(o[:-1][same][dup] < o[1:][same][dup])


# ---------------------------------------------------------------------------------------------
# normals


def test_normals_of_voxelised_lidar_are_open3d_bits(lidar):
    for v in (0.25, 1.0):
        d = core.voxel_downsample(lidar, v, 0)
        ref = pure(pp.o3d_normals, d, 7)
        assert np.array_equal(pp.o3d_normals(d, 7), ref), v  # the same values and signs
        assert np.array_equal(core.normals(d, 7, 1), ref)


@pytest.mark.parametrize("name", ["lidar", "bunny"])
def test_raw_normals_match_open3d_where_the_neighbourhood_is_defined(name, lidar, bunny):
    p = lidar[:20000] if name == "lidar" else bunny
    k = 15
    ref = pure(pp.o3d_normals, p, k)
    ours = core.normals(p, k, 2)
    ang = _angle(ours, ref)
    ok = _untied(p, k) & (_eigengap(p, k) > 1e-6)
    assert ok.mean() > 0.99
    assert ang[ok].max() < 1e-9
    assert np.all(np.einsum("ij,ij->i", ours, ref)[ok] > 0)  # Open3D's sign
    assert np.mean(ang == 0.0) > 0.9  # mostly the same bits


def test_normals_edge_cases_as_open3d():
    rng = np.random.default_rng(4)
    cases = [
        np.zeros((0, 3)),
        rng.uniform(0, 1, (2, 3)),  # fewer than 3 neighbours: Open3D's identity covariance
        np.tile([1.0, 2.0, 3.0], (10, 1)),  # one point repeated: a zero covariance
        np.column_stack([rng.uniform(0, 1, (50, 2)), np.zeros(50)]),  # a plane z = 0
        rng.uniform(0, 1, (30, 3)),
    ]
    for p in cases:
        for k in (2, 7, 100):
            np.testing.assert_allclose(core.normals(np.ascontiguousarray(p), k, 0), pure(pp.o3d_normals, p, k),
                                       rtol=0, atol=1e-12, err_msg=f"{p.shape} k={k}")
    p2 = rng.uniform(0, 1, (40, 2))  # 2D: lifted to z = 0 as _to_o3d does
    np.testing.assert_allclose(pp.o3d_normals(p2, 7), pure(pp.o3d_normals, p2, 7), rtol=0, atol=1e-12)


def _pca_cases(lidar: np.ndarray, bunny: np.ndarray) -> list[tuple[str, np.ndarray, int]]:
    rng = np.random.default_rng(5)
    return [
        ("random 3D", rng.uniform(0, 1, (3000, 3)), 7),
        ("random 2D", rng.uniform(0, 1, (3000, 2)), 7),
        ("ACES scan", _aces_scan(), 7),
        ("ACES scan k=5", _aces_scan(), 5),
        ("lidar 0.25", core.voxel_downsample(lidar, 0.25, 0), 7),
        ("lidar raw, uncentred", lidar[:5000] + [350.25, -81.5, 12.0], 15),
        ("bunny", bunny[:5000], 7),
    ]


def test_pca_normals_linearity_and_covariances_match_numpy(lidar, bunny):
    for name, p, k in _pca_cases(lidar, bunny):
        n_ref, l_ref = pure(pp.pca_normals, p, k)
        n_c, l_c = pp.pca_normals(p, k)
        ok = _untied(p, k) & (_eigengap(p, k) > 1e-6)
        assert ok.mean() > 0.97, name
        assert _angle(n_c, n_ref)[ok].max() < 1e-9, name
        assert np.abs(l_c - l_ref)[ok].max() < 1e-9, name
        assert np.allclose(np.linalg.norm(n_c, axis=1), 1.0, rtol=0, atol=1e-12)
        c_ref, c = pure(pp.gicp_covariances, p, k), pp.gicp_covariances(p, k)
        assert np.abs(c - c_ref)[ok].max() < 1e-9, name
        # threads do not change anything
        n1, l1 = core.pca_normals(p, k, 1)
        assert np.array_equal(n1, n_c) and np.array_equal(l1, l_c)


def test_prepare_is_the_level_in_one_call(lidar):
    pts, nrm = core.prepare(lidar, 0.25, 7, True, 0)
    d = core.voxel_downsample(lidar, 0.25, 0)
    assert np.array_equal(pts, d) and np.array_equal(nrm, core.normals(d, 7, 0))
    pts, nrm = core.prepare(lidar[:3000], None, 15, False, 0)
    assert np.array_equal(pts, lidar[:3000]) and nrm is None
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        core.prepare(lidar[:, :2].copy(), 0.25, 7, True, 0)  # normals are 3D
    assert core.prepare(lidar[:, :2].copy(), 0.25, 7, False, 0)[0].shape[1] == 2


@pytest.mark.parametrize("d", [2, 3])
def test_valid_mask_and_overflow_refusal_match_numpy(d):
    rng = np.random.default_rng(7)
    p = rng.normal(0.0, 10.0, (5000, d))
    p[rng.choice(5000, 300, replace=False)] = 0.0  # "no return"
    for bad in (np.nan, np.inf, -np.inf, 1e-200):  # 1e-200: its square underflows to the origin
        p[rng.choice(5000, 50, replace=False), rng.integers(0, d)] = bad
    normals = rng.normal(0.0, 1.0, (5000, d))
    normals[rng.choice(5000, 40, replace=False), 0] = np.nan
    for cloud in (Cloud(p), Cloud(p, normals=normals)):
        assert np.array_equal(pp.valid_mask(cloud), pure(pp.valid_mask, cloud))
        got, n_got = pp.drop_invalid(cloud, "s", 3)
        ref, n_ref = pure(pp.drop_invalid, cloud, "s", 3)
        assert n_got == n_ref and np.array_equal(got.points, ref.points)
    huge = p.copy()
    huge[[3, 9], 0] = [3e160, -5e170]  # finite, but their squares overflow: refused, in both, alike
    msgs = []
    for fn in (pp.drop_invalid, lambda *a: pure(pp.drop_invalid, *a)):
        with pytest.raises(pp.RegistrationError) as err:
            fn(Cloud(huge), "source", 3)
        msgs.append(str(err.value))
    assert msgs[0] == msgs[1] and "2 points" in msgs[0] and "5e+170" in msgs[0]
