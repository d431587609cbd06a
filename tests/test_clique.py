"""TEASER++-style registration from putative matches: graph, cores, clique, GNC-TLS, TLS voting, the whole.

The units are checked against their definitions (brute force on small inputs); the registration
against known poses: synthetic matches with most of them outliers, and FPFH matches on the Stanford
bunny.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from registration import lie
from registration.globalreg.clique import (
    CliqueHypothesis,
    CliqueSolution,
    consistency_graph,
    core_numbers,
    gnc_tls_rotation,
    max_clique,
    tls_register,
    tls_translation,
)
from registration.types import RegistrationError


def random_graph(n: int, p: float, rng: np.random.Generator) -> np.ndarray:
    upper = np.triu(rng.random((n, n)) < p, 1)
    return upper | upper.T


def rotation_error_deg(R_est: np.ndarray, R_ref: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(R_est.T @ R_ref).magnitude()))


def pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def synthetic_matches(n: int, outlier_share: float, noise_bound: float, seed: int):
    """``n`` matches of a random box of points under a random SE(3): inliers within half the bound
    (uniform in a ball), outlier targets uniform in the target's bounding box."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-0.5, 0.5, (n, 3)) * [1.0, 0.8, 0.6]
    T = pose(Rotation.random(random_state=seed).as_matrix(), rng.uniform(-1.0, 1.0, 3))
    b = lie.transform_points(T, a)
    d = rng.normal(size=(n, 3))
    b += d / np.linalg.norm(d, axis=1, keepdims=True) * 0.5 * noise_bound * rng.uniform(0, 1, (n, 1)) ** (1 / 3)
    out = rng.choice(n, int(round(outlier_share * n)), replace=False)
    b[out] = rng.uniform(b.min(axis=0), b.max(axis=0), (out.size, 3))
    return a, b, T, np.setdiff1d(np.arange(n), out)


# ----------------------------------------------------------------------------- consistency graph
def test_consistency_graph_hand_case():
    a = np.array([[0.0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3]])
    b = a + [10.0, 0, 0]
    b[3] = [10.0, 0, 3.5]  # moved 0.5 along z: its distances to 0, 1, 2 grow by 0.5, 0.478, 0.425
    expected = np.zeros((4, 4), dtype=bool)
    for i, j in [(0, 1), (0, 2), (1, 2), (2, 3)]:  # threshold 2 * 0.22 = 0.44 keeps only (2, 3)
        expected[i, j] = expected[j, i] = True
    np.testing.assert_array_equal(consistency_graph(a, b, 0.22), expected)
    # invariant to a rigid motion of either side
    R = Rotation.from_euler("xyz", [30, -50, 110], degrees=True).as_matrix()
    np.testing.assert_array_equal(consistency_graph(a, b @ R.T - 4.0, 0.22), expected)
    # 0.478 <= 2 * 0.24: the threshold is inclusive of larger bounds, and the graph only grows
    assert consistency_graph(a, b, 0.24)[1, 3] and not consistency_graph(a, b, 0.24)[0, 3]


def test_consistency_graph_matches_the_dense_definition_beyond_one_chunk():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(700, 3)), rng.normal(size=(700, 3))
    da = np.linalg.norm(a[:, None] - a[None], axis=2)
    db = np.linalg.norm(b[:, None] - b[None], axis=2)
    ref = np.abs(da - db) <= 0.1
    np.fill_diagonal(ref, False)
    np.testing.assert_array_equal(consistency_graph(a, b, 0.05), ref)


# ----------------------------------------------------------------------------- core numbers
def brute_force_cores(adj: np.ndarray) -> np.ndarray:
    """Definition: core[v] = largest k with v in the k-core (remove nodes of degree < k until none)."""
    n = adj.shape[0]
    core = np.zeros(n, dtype=int)
    for k in range(1, n):
        keep = np.ones(n, dtype=bool)
        while True:
            deg = (adj & keep[None, :]).sum(axis=1)
            drop = keep & (deg < k)
            if not drop.any():
                break
            keep &= ~drop
        core[keep] = k
    return core


@pytest.mark.parametrize("seed", range(6))
def test_core_numbers_match_the_definition(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 40))
    adj = random_graph(n, float(rng.uniform(0.05, 0.6)), rng)
    np.testing.assert_array_equal(core_numbers(adj), brute_force_cores(adj))


def test_core_numbers_of_known_graphs():
    assert core_numbers(np.zeros((3, 3), dtype=bool)).tolist() == [0, 0, 0]
    k5 = ~np.eye(5, dtype=bool)
    assert core_numbers(k5).tolist() == [4] * 5
    # a triangle with a pendant path: 2, 2, 2 for the triangle, 1 for the path
    adj = np.zeros((5, 5), dtype=bool)
    for i, j in [(0, 1), (1, 2), (0, 2), (2, 3), (3, 4)]:
        adj[i, j] = adj[j, i] = True
    assert core_numbers(adj).tolist() == [2, 2, 2, 1, 1]


# ----------------------------------------------------------------------------- maximum clique
def brute_force_clique_number(adj: np.ndarray) -> int:
    """Largest subset (all 2^n enumerated, as bitmasks) whose members are pairwise adjacent."""
    n = adj.shape[0]
    masks = np.arange(1 << n, dtype=np.int64)
    ok = np.ones(masks.size, dtype=bool)
    for i in range(n):
        closed = int(np.sum((adj[i] | (np.arange(n) == i)) * (1 << np.arange(n, dtype=np.int64))))
        ok &= ((masks >> i) & 1 == 0) | ((masks & ~closed) == 0)
    sizes = np.array([bin(m).count("1") for m in range(1 << n)])
    return int(sizes[ok].max())


def is_clique(adj: np.ndarray, idx: np.ndarray) -> bool:
    sub = adj[np.ix_(idx, idx)]
    return bool(np.all(sub | np.eye(idx.size, dtype=bool)))


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("n_seeds", [0, 8])
def test_max_clique_is_exact_on_small_graphs(seed, n_seeds):
    rng = np.random.default_rng(seed)
    adj = random_graph(15, [0.3, 0.5, 0.7, 0.85][seed % 4], rng)
    idx, proven = max_clique(adj, n_seeds=n_seeds)
    assert proven
    assert is_clique(adj, idx)
    assert idx.size == brute_force_clique_number(adj)
    assert np.all(np.diff(idx) > 0)


def test_max_clique_finds_a_planted_clique():
    rng = np.random.default_rng(7)
    adj = random_graph(400, 0.1, rng)
    planted = np.sort(rng.choice(400, 25, replace=False))
    adj[np.ix_(planted, planted)] = True
    np.fill_diagonal(adj, False)
    idx, proven = max_clique(adj)
    assert proven
    np.testing.assert_array_equal(idx, planted)


def test_max_clique_says_when_it_is_not_proven():
    # a 5-cycle: every core number is 2, so the cores allow a triangle; only the search rules it out
    adj = np.zeros((5, 5), dtype=bool)
    for i in range(5):
        adj[i, (i + 1) % 5] = adj[(i + 1) % 5, i] = True
    idx, proven = max_clique(adj, max_nodes=0)
    assert not proven and is_clique(adj, idx) and idx.size == 2
    idx, proven = max_clique(adj)
    assert proven and idx.size == 2


def test_max_clique_of_trivial_graphs():
    idx, proven = max_clique(np.zeros((0, 0), dtype=bool))
    assert idx.size == 0 and proven
    idx, proven = max_clique(np.zeros((4, 4), dtype=bool))
    assert idx.size == 1 and proven
    with pytest.raises(RegistrationError, match="square"):
        max_clique(np.zeros((3, 4), dtype=bool))


# ----------------------------------------------------------------------------- rotation, translation
@pytest.mark.parametrize("outlier_share", [0.5, 0.8])
@pytest.mark.parametrize("seed", range(4))
def test_gnc_tls_rotation_rejects_outliers(outlier_share, seed):
    rng = np.random.default_rng(seed)
    m = 200
    R = Rotation.random(random_state=100 + seed).as_matrix()
    u = rng.normal(size=(m, 3))
    v = u @ R.T
    out = rng.choice(m, int(outlier_share * m), replace=False)
    v[out] = rng.normal(size=(out.size, 3))
    # least squares is far off: the test would not notice a GNC that did nothing
    assert rotation_error_deg(gnc_tls_rotation(u, v, 1e9), R) > 1.0
    assert rotation_error_deg(gnc_tls_rotation(u, v, 0.01), R) < 0.1


def test_gnc_tls_rotation_validates():
    with pytest.raises(RegistrationError, match="bound"):
        gnc_tls_rotation(np.ones((4, 3)), np.ones((4, 3)), 0.0)
    with pytest.raises(RegistrationError, match="at least 2"):
        gnc_tls_rotation(np.ones((1, 3)), np.ones((1, 3)), 0.1)


def brute_force_tls_1d(x: np.ndarray, c: float) -> float:
    """min over t of sum_i min((x_i - t)^2, c^2): an optimum's inliers are a run of the sorted x
    whose mean is the optimum, so trying every run's mean finds it."""
    xs = np.sort(x)
    cands = [xs[i:j + 1].mean() for i in range(xs.size) for j in range(i, xs.size)]
    return min(float(np.minimum((x - t) ** 2, c * c).sum()) for t in cands)


@pytest.mark.parametrize("seed", range(5))
def test_tls_translation_is_the_exact_tls_minimiser(seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(int(rng.integers(2, 25)), 3)) * rng.uniform(0.1, 2.0)
    c = float(rng.uniform(0.05, 0.8))
    t = tls_translation(x, c)
    for k in range(3):
        cost = float(np.minimum((x[:, k] - t[k]) ** 2, c * c).sum())
        assert cost <= brute_force_tls_1d(x[:, k], c) + 1e-12


def test_tls_translation_with_outliers():
    rng = np.random.default_rng(11)
    t_true = np.array([0.3, -1.2, 2.5])
    bound = 0.02
    votes = t_true + rng.uniform(-0.5 * bound, 0.5 * bound, (400, 3))
    out = rng.choice(400, 280, replace=False)  # 70 % outliers
    votes[out] = rng.uniform(-3.0, 3.0, (out.size, 3))
    assert np.abs(np.mean(votes, axis=0) - t_true).max() > 0.1  # the plain mean is far off
    assert np.abs(tls_translation(votes, bound) - t_true).max() < 0.5 * bound


# ----------------------------------------------------------------------------- registration
@pytest.mark.parametrize(("n", "outlier_share", "seed"), [(1000, 0.95, 0), (1000, 0.95, 1), (2000, 0.99, 2)])
def test_tls_register_synthetic(n, outlier_share, seed):
    nb = 0.01
    a, b, T, inl = synthetic_matches(n, outlier_share, nb, seed)
    sol = tls_register(a, b, nb)
    assert isinstance(sol, CliqueSolution) and sol.n_matches == n and sol.n_edges > 0
    best = sol.hypotheses[0]
    assert isinstance(best, CliqueHypothesis) and lie.is_rigid(best.T)
    te, re = lie.pose_error(best.T, T)
    assert re < 0.5 and te < 2 * nb
    # the inliers are the planted ones (an outlier may land within the bound by chance)
    assert np.isin(inl, best.inliers).mean() >= 0.98
    assert best.n_inliers == best.inliers.size <= inl.size + 3
    assert best.clique_size >= 0.9 * inl.size
    assert sol.max_clique_proven


def test_tls_register_symmetric_object_gives_both_poses():
    """Matches of a two-fold symmetric object: 60 agree with the true pose, 40 with the pose turned
    by the symmetry (as features that cannot tell the halves apart give), 400 outliers."""
    rng = np.random.default_rng(5)
    nb = 0.005
    half = rng.uniform([0.05, -0.3, -0.2], [0.4, 0.3, 0.2], (50, 3))
    flip = np.diag([-1.0, -1.0, 1.0])  # 180 deg about z maps the object onto itself
    obj = np.vstack([half, half @ flip.T])
    T1 = pose(Rotation.from_euler("zyx", [40, 10, -20], degrees=True).as_matrix(), np.array([0.5, 0.2, -0.1]))
    T2 = T1 @ pose(flip, np.zeros(3))
    a1, a2 = obj[rng.choice(100, 60, replace=False)], obj[rng.choice(100, 40, replace=False)]
    a_out = rng.uniform(-0.4, 0.4, (400, 3))
    a = np.vstack([a1, a2, a_out])
    b = np.vstack([lie.transform_points(T1, a1), lie.transform_points(T2, a2),
                   rng.uniform(-0.2, 1.0, (400, 3))])
    b[:100] += rng.uniform(-0.25 * nb, 0.25 * nb, (100, 3))
    sol = tls_register(a, b, nb)
    assert len(sol.hypotheses) >= 2
    h1, h2 = sol.hypotheses[:2]
    assert h1.n_inliers >= 60 and h2.n_inliers >= 40
    for h, T in ((h1, T1), (h2, T2)):
        te, re = lie.pose_error(h.T, T)
        assert re < 0.5 and te < 2 * nb
    # a separation no pair of poses can exceed leaves one hypothesis
    assert len(tls_register(a, b, nb, separation=(180.0, 1e9)).hypotheses) == 1
    assert len(tls_register(a, b, nb, max_hypotheses=1).hypotheses) == 1


def test_tls_register_caps_the_graph_but_counts_inliers_over_all_matches():
    nb = 0.01
    a, b, T, inl = synthetic_matches(600, 0.5, nb, 4)
    sol = tls_register(a, b, nb, max_matches=200)
    assert sol.n_matches == 200
    best = sol.hypotheses[0]
    assert lie.pose_error(best.T, T)[1] < 0.5
    assert best.clique_size <= 200 and best.inliers.max() >= 200 and np.isin(inl, best.inliers).mean() >= 0.98


def test_tls_register_without_an_answer_returns_no_hypotheses():
    a = np.array([[0.0, 0, 0], [1, 0, 0]])
    sol = tls_register(a, a, 0.01)
    assert sol.hypotheses == () and sol.n_matches == 2
    # three matches whose distances all disagree: no clique of 3
    a = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    b = np.array([[0.0, 0, 0], [2, 0, 0], [0, 3, 0]])
    sol = tls_register(a, b, 0.01)
    assert sol.hypotheses == () and sol.n_edges == 0


def test_tls_register_rejects_bad_input():
    a = np.zeros((10, 3))
    with pytest.raises(RegistrationError, match="noise_bound"):
        tls_register(a, a, 0.0)
    with pytest.raises(RegistrationError, match="noise_bound"):
        tls_register(a, a, float("nan"))
    bad = a.copy()
    bad[3, 1] = np.inf
    with pytest.raises(RegistrationError, match="non-finite"):
        tls_register(a, bad, 0.1)
    with pytest.raises(RegistrationError, match="same shape"):
        tls_register(a, a[:5], 0.1)
    with pytest.raises(RegistrationError, match=r"\(n, 3\)"):
        tls_register(np.zeros((10, 2)), np.zeros((10, 2)), 0.1)
    with pytest.raises(RegistrationError, match="separation"):
        tls_register(a, a, 0.1, separation=(-1.0, 0.1))
    with pytest.raises(RegistrationError, match="max_hypotheses"):
        tls_register(a, a, 0.1, max_hypotheses=0)


def test_results_are_frozen():
    nb = 0.01
    a, b, _, _ = synthetic_matches(200, 0.5, nb, 0)
    sol = tls_register(a, b, nb)
    with pytest.raises(dataclasses.FrozenInstanceError):
        sol.n_edges = 0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        sol.hypotheses[0].n_inliers = 0  # type: ignore[misc]


# ----------------------------------------------------------------------------- real: the bunny
VOXEL = 0.004


def _fpfh(points: np.ndarray):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(points, dtype=float)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * VOXEL, max_nn=30))
    feat = o3d.pipelines.registration.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * VOXEL, max_nn=100))
    return np.asarray(feat.data).T


def _voxel(points: np.ndarray) -> np.ndarray:
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(points, dtype=float)))
    return np.asarray(pcd.voxel_down_sample(VOXEL).points)


@pytest.fixture(scope="module")
def bunny(data_dir) -> np.ndarray:
    from registration.io import load_cloud

    return load_cloud(data_dir / "bunny-scans" / "bun000.ply.xz").points


def bunny_matches(points: np.ndarray, seed: int, resample: bool):
    """FPFH mutual nearest-feature matches between the voxelised bunny and a moved copy (``resample``:
    the full cloud moved, then voxelised on its own grid, so no point repeats exactly), sorted by
    feature distance."""
    rng = np.random.default_rng(seed)
    T = pose(Rotation.random(random_state=seed).as_matrix(), rng.uniform(-0.2, 0.2, 3))
    src = _voxel(points)
    tgt = _voxel(lie.transform_points(T, points)) if resample else lie.transform_points(T, src)
    fa, fb = _fpfh(src), _fpfh(tgt)
    d_ab, i_ab = cKDTree(fb).query(fa)
    _, i_ba = cKDTree(fa).query(fb)
    mutual = np.flatnonzero(i_ba[i_ab] == np.arange(len(fa)))
    order = mutual[np.argsort(d_ab[mutual], kind="stable")]
    return src[order], tgt[i_ab[order]], T


@pytest.mark.parametrize(("seed", "resample"), [(0, False), (1, False), (0, True), (2, True)])
def test_tls_register_bunny_fpfh(bunny, seed, resample):
    a, b, T = bunny_matches(bunny, seed, resample)
    nb = 1.5 * VOXEL
    true_inliers = np.linalg.norm(b - lie.transform_points(T, a), axis=1) <= nb
    assert len(a) > 150 and true_inliers.mean() < 0.95  # a real outlier share, not a trivial case
    sol = tls_register(a, b, nb)
    best = sol.hypotheses[0]
    te, re = lie.pose_error(best.T, T)
    assert re < 1.0 and te < 2 * VOXEL, (te, re)
    assert best.n_inliers >= 0.9 * true_inliers.sum()
    # the best's inliers outnumber any other hypothesis's by far on this (asymmetric) object
    assert all(h.n_inliers < 0.5 * best.n_inliers for h in sol.hypotheses[1:])


def test_tls_register_bunny_scan_pair(data_dir):
    """Two real scans, bun045 -> bun000 (45 deg apart, partial overlap, about half the FPFH
    matches wrong), against the Stanford alignment in bun.conf."""
    from registration.io import load_cloud

    d = data_dir / "bunny-scans"
    poses = {}
    for line in (d / "bun.conf").read_text().splitlines():
        p = line.split()
        if p and p[0] == "bmesh":  # x_bun000 = R(q)^T x_scan + t (data README)
            poses[p[1].removesuffix(".ply")] = pose(Rotation.from_quat(np.array(p[5:9], float)).as_matrix().T,
                                                    np.array(p[2:5], float))
    T = lie.inverse(poses["bun000"]) @ poses["bun045"]
    src, tgt = (_voxel(load_cloud(d / f"{k}.ply.xz").points) for k in ("bun045", "bun000"))
    fa, fb = _fpfh(src), _fpfh(tgt)
    d_ab, i_ab = cKDTree(fb).query(fa)
    _, i_ba = cKDTree(fa).query(fb)
    mutual = np.flatnonzero(i_ba[i_ab] == np.arange(len(fa)))
    order = mutual[np.argsort(d_ab[mutual], kind="stable")]
    a, b = src[order], tgt[i_ab[order]]
    nb = 1.5 * VOXEL
    assert np.mean(np.linalg.norm(b - lie.transform_points(T, a), axis=1) <= nb) < 0.7
    sol = tls_register(a, b, nb)
    te, re = lie.pose_error(sol.hypotheses[0].T, T)
    assert re < 1.0 and te < 2 * VOXEL, (te, re)


def test_brute_force_helpers_agree_with_themselves():
    """The references the tests compare against: a triangle's clique number, a star's cores."""
    tri = np.zeros((4, 4), dtype=bool)
    for i, j in itertools.combinations(range(3), 2):
        tri[i, j] = tri[j, i] = True
    assert brute_force_clique_number(tri) == 3
    star = np.zeros((5, 5), dtype=bool)
    star[0, 1:] = star[1:, 0] = True
    assert brute_force_cores(star).tolist() == [1, 1, 1, 1, 1]
    assert brute_force_tls_1d(np.array([0.0, 0.1, 5.0]), 0.5) == pytest.approx(0.005 + 0.25)
