"""3D registration on real data with ground truth, planar degeneracy, and coarse-to-fine."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import registration as reg
from registration import lie
from registration.io import load_cloud


def pose_errors(T_est, T_true):
    E = lie.inverse(T_true) @ T_est
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(lie.rotation_angle(E)))


def perturbations(n=12, max_t=0.5, max_deg=10.0, seed=0):
    """Fixed-seed perturbations: random directions, translation up to max_t m, rotation up to max_deg."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        a = rng.normal(size=3)
        b = rng.normal(size=3)
        out.append(np.r_[b / np.linalg.norm(b) * rng.uniform(0, max_t),
                         a / np.linalg.norm(a) * np.radians(rng.uniform(0, max_deg))])
    return out


@pytest.fixture(scope="module")
def lidar(data_dir):
    d = data_dir / "lidar-pair"
    return load_cloud(d / "source.ply"), load_cloud(d / "target.ply"), np.loadtxt(d / "T_target_source.txt")


@pytest.fixture(scope="module")
def bunny_scans(data_dir):
    d = data_dir / "bunny-scans"
    poses = {}
    for line in (d / "bun.conf").read_text().splitlines():
        p = line.split()
        if p and p[0] == "bmesh":
            # bun.conf: x_bun000 = R(q)^T x_scan + t (data README)
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat(np.array(p[5:9], float)).as_matrix().T
            T[:3, 3] = np.array(p[2:5], float)
            poses[p[1].removesuffix(".ply")] = T
    clouds = {k: load_cloud(d / f"{k}.ply.xz") for k in ("bun000", "bun045", "bun090")}
    return clouds, poses


@pytest.mark.parametrize("preset", ["point_to_plane", "point_to_plane_robust", "gicp"])
def test_lidar_pair_from_perturbed_guesses(lidar, preset):
    """+-0.5 m / +-10 deg perturbations of the truth, 12 of them, coarse to fine ending at 0.25 m voxels."""
    src, tgt, T_gt = lidar
    icp = reg.ICP(reg.resolve_config(config=preset))
    for xi in perturbations():
        r = icp.register(src, tgt, init=T_gt @ lie.exp(xi))
        et, er = pose_errors(r.T_target_source, T_gt)
        assert et < 0.05 and er < 0.5, (preset, xi, et, er)
        assert r.converged
    assert r.n_dropped_source >= 5107  # the invalid (0, 0, 0) returns are dropped and counted


def test_lidar_pair_swap_gives_the_inverse(lidar):
    src, tgt, T_gt = lidar
    fwd = reg.align(src, tgt, config="point_to_plane")
    bwd = reg.align(tgt, src, config="point_to_plane")
    et, er = pose_errors(fwd.T_target_source, T_gt)
    assert et < 0.05 and er < 0.5
    et, er = pose_errors(bwd.T_target_source, lie.inverse(T_gt))
    assert et < 0.05 and er < 0.5
    et, er = pose_errors(fwd.T_target_source @ bwd.T_target_source, np.eye(4))
    assert et < 0.02 and er < 0.2


def test_voxel_pyramid_converges_where_a_single_level_does_not(lidar):
    src, tgt, T_gt = lidar
    init = T_gt @ lie.exp(np.r_[0.1, -0.45, 0.05, np.radians([3.0, -4.0, 12.0])])
    single = reg.align(src, tgt, variant="point_to_plane", voxel_size=0.25, init=init)
    multi = reg.align(src, tgt, config="point_to_plane", init=init)
    es, rs = pose_errors(single.T_target_source, T_gt)
    em, rm = pose_errors(multi.T_target_source, T_gt)
    assert es > 0.05 or rs > 0.5, (es, rs)
    assert em < 0.05 and rm < 0.5, (em, rm)
    assert len({h.level for h in multi.history}) >= 3  # the scene-derived pyramid


def test_bunny_pcl_robust_config(data_dir):
    """bun0 -> bun4, about 34 deg apart, partial overlap, from the identity."""
    d = data_dir / "bunny-pcl"
    src, tgt = load_cloud(d / "bun0.pcd"), load_cloud(d / "bun4.pcd")
    T_gt = np.eye(4)
    T_gt[:3, :3] = [[0.825336, 0, -0.564642], [0, 1, 0], [0.564642, 0, 0.825336]]
    T_gt[:3, 3] = [0.037267, 0, 0.038325]
    r = reg.align(src, tgt, config="partial_overlap_3d")
    et, er = pose_errors(r.T_target_source, T_gt)
    assert et < 0.003 and er < 2.0, (et, er)
    # plain point-to-point (no gate, no kernel, no trimming) is recorded in the README: ~4 mm / 6.6 deg
    plain = reg.align(src, tgt, variant="point_to_point", kernel="none", trim_ratio=1.0,
                      max_correspondence_distance=None)
    assert pose_errors(plain.T_target_source, T_gt)[1] > er


@pytest.mark.parametrize("pair", [("bun045", "bun000"), ("bun090", "bun045")])
def test_bunny_scans_partial_overlap_from_identity(bunny_scans, pair):
    """bun045 -> bun000 (34 deg, ~90 % overlap) and bun090 -> bun045 (56 deg, ~60 %), from the identity.

    Open3D's point-to-point, point-to-plane (with and without Huber) and GICP all fail on the
    second pair from the identity (60-150 deg errors, peers.md); this configuration does not.
    """
    clouds, poses = bunny_scans
    s, t = pair
    T_gt = lie.inverse(poses[t]) @ poses[s]
    r = reg.align(clouds[s], clouds[t], config="partial_overlap_3d")
    et, er = pose_errors(r.T_target_source, T_gt)
    assert et < 0.002 and er < 1.0, (pair, et, er)


def test_one_plane_is_degenerate_in_three_in_plane_directions():
    rng = np.random.default_rng(3)
    plane = np.column_stack([rng.uniform(-20, 20, 4000), rng.uniform(-20, 20, 4000), rng.normal(0, 0.01, 4000)])
    moved = lie.transform_points(lie.exp([0.3, 0.2, 0.05, 0.0, 0.0, 0.05]), plane)
    for variant in ("point_to_plane", "gicp"):
        r = reg.align(moved, plane, variant=variant, max_correspondence_distance=1.0)
        assert r.degenerate_directions.shape[0] == 3, (variant, r.eigenvalues)
        D = r.degenerate_directions
        # the weak subspace is spanned by x, y translation and yaw (twist components 0, 1, 5)
        proj = np.linalg.norm(D[:, [0, 1, 5]], axis=1)
        assert np.all(proj > 0.99), (variant, D)
        assert not r.quality.passed


@pytest.fixture(scope="module")
def sim_pair():
    from registration.simulate import lidar_pair

    return lidar_pair(seed=1, beams=32, cols=900)


def test_simulated_scan_pair_kdtree_and_spherical_projective(sim_pair):
    """A simulated 32-beam scan pair (exact ground truth): kd-tree and range-image correspondences."""
    src, tgt, T_gt = sim_pair
    for kw in (dict(), dict(correspondence="projective", projective_rows=32, projective_cols=900)):
        r = reg.align(src, tgt, config="point_to_plane", **kw)
        et, er = pose_errors(r.T_target_source, T_gt)
        assert et < 0.01 and er < 0.05, (kw, et, er)
        assert r.converged and r.quality.passed
