"""The speed paths give the same answers as the plain ones.

One BLAS thread inside ``register``; Morton-ordered voxels; the annealed kernel-scale floor; the
small_gicp backend's own features, tree and Gauss-Newton system reused by our diagnostics; VGICP;
Open3D GICP's fixed-point test taken from the diagnostics; the closed-form 3D point-to-point sums.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from threadpoolctl import threadpool_info

import registration as reg
from registration import lie
from registration.backends import small_gicp_backend
from registration.config import resolve_config
from registration.config.schema import ICPConfig
from registration.preprocess import FeatureNeeds, spatial_order, voxel_downsample
from registration.solvers import VARIANTS, Pairs
from registration.solvers.base import point_jacobian
from registration.types import Cloud
from registration.weighting import kernel_scale_floor

LIDAR = Path(__file__).resolve().parents[1] / "registration" / "resources" / "data" / "lidar-pair"


def pose_errors(T_est, T_true):
    E = lie.inverse(T_true) @ T_est
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(lie.rotation_angle(E)))


@pytest.fixture(scope="module")
def lidar():
    from registration.io import load_cloud

    return load_cloud(LIDAR / "source.ply"), load_cloud(LIDAR / "target.ply"), np.loadtxt(LIDAR / "T_target_source.txt")


def _blas_threads() -> list[int]:
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


def test_register_runs_with_one_blas_thread_and_restores_it():
    seen = []

    class Spy:
        def on_level(self, *a, **k):
            seen.append(_blas_threads())

        def on_iteration(self, state):
            pass

        def on_result(self, result):
            pass

    before = _blas_threads()
    rng = np.random.default_rng(0)
    pts = rng.random((20000, 3)) * [4.0, 3.0, 1.0]  # the limit applies from 20k points
    T = lie.exp(np.r_[0.05, -0.02, 0.01, 0.0, 0.0, 0.03])
    cfg = resolve_config(variant="point_to_point", kernel="none", trim_ratio=1.0, max_correspondence_distance=None)
    r = reg.ICP(cfg, inspector=Spy()).register(
        Cloud(pts), Cloud(pts @ T[:3, :3].T + T[:3, 3])
    )
    assert r.converged
    assert seen and all(t == 1 for t in seen[0])
    assert _blas_threads() == before


def test_spatial_order_is_a_locality_preserving_permutation():
    rng = np.random.default_rng(1)
    for d in (2, 3):
        p = rng.random((5000, d)) * 50.0
        o = spatial_order(p, 0.5)
        assert np.array_equal(np.sort(o), np.arange(len(p)))
        step = np.linalg.norm(np.diff(p[o], axis=0), axis=1).mean()
        assert step < 0.25 * np.linalg.norm(np.diff(p, axis=0), axis=1).mean()
    assert spatial_order(np.zeros((1, 3)), 1.0).tolist() == [0]
    assert np.array_equal(np.sort(spatial_order(np.zeros((4, 3)), 1.0)), np.arange(4))  # zero extent


def test_voxel_downsample_keeps_open3d_voxels(lidar):
    import open3d as o3d

    src = lidar[0]
    pts = src.points[np.einsum("ij,ij->i", src.points, src.points) > 0]
    ours = voxel_downsample(Cloud(pts), 0.25).points
    theirs = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.copy())).voxel_down_sample(0.25).points)
    assert ours.shape == theirs.shape
    np.testing.assert_array_equal(ours[np.lexsort(ours.T)], theirs[np.lexsort(theirs.T)])


def test_kernel_scale_floor():
    cfg = ICPConfig(variant="point_to_plane", kernel="huber")
    assert kernel_scale_floor(cfg, 0.25) == (0.25, 0.005)
    assert kernel_scale_floor(cfg, 0.004) == (0.005, 0.005)
    assert kernel_scale_floor(cfg, None) == (0.005, 0.005)
    fixed = ICPConfig(variant="point_to_plane", kernel="huber", kernel_scale_min=0.002)
    assert kernel_scale_floor(fixed, 0.25) == (0.002, 0.002)


@pytest.mark.slow
def test_annealed_floor_converges_faster_to_the_same_pose():
    """Simulated 64-beam pair, 1 m / 2 deg from the truth, point-to-plane + trimming + Huber at 0.25 m.

    Measured: 17 iterations with a fixed 5 mm floor, 7 annealing from the voxel size; both end
    within 1 mm / 0.01 deg of the exact truth.
    """
    from registration.simulate import lidar_pair

    s, t, T = lidar_pair(0, beams=64, cols=1800)
    base = dict(variant="point_to_plane", voxel_size=0.25, trim_ratio=0.9, kernel="huber")
    fixed = reg.align(s, t, kernel_scale_min=0.005, **base)
    annealed = reg.align(s, t, **base)
    for r in (fixed, annealed):
        et, er = pose_errors(r.T_target_source, T)
        assert r.converged and et < 1e-3 and er < 0.01, (r.iterations, et, er)
    assert annealed.iterations < fixed.iterations
    scales = [h.kernel_scale for h in annealed.history]
    assert scales[0] >= 0.25 and min(scales) < 0.05


def test_closed_form_point_to_point_sums_match_the_jacobian():
    rng = np.random.default_rng(2)
    s, q = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    w = rng.random(50)
    H, g = VARIANTS.get("point_to_point").solver().linearize(Pairs(s, q, None, None), w)
    J = point_jacobian(s)
    np.testing.assert_allclose(H, np.einsum("n,nij,nik->jk", w, J, J), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g, np.einsum("n,nij,ni->j", w, J, s - q), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("variant", ["gicp"])
def test_small_gicp_system_equals_our_search_based_diagnostics(lidar, variant, monkeypatch):
    """small_gicp's own final system (converted) against our diagnostics' fresh search at its pose.

    (Point-to-point is not here: it reads the scene's constraint from the target normals, which
    small_gicp's system does not carry, so its diagnostics always search.)"""
    src, tgt, _ = lidar
    # small_gicp's system is the last linearisation, a step before the final pose: a 0.1 mm step
    # tolerance (not the scene's s / 100, 1.7 mm here) keeps that step below the comparison's tolerance
    kw = dict(variant=variant, backend="small_gicp", voxel_size=0.25, kernel="none", trim_ratio=1.0,
              max_correspondence_distance=1.0, translation_tolerance=1e-4)
    fast = reg.align(src, tgt, **kw)
    assert fast.stop_reason == "step_size"
    monkeypatch.setattr(small_gicp_backend, "our_system", lambda *a: None)
    slow = reg.align(src, tgt, **kw)
    np.testing.assert_allclose(fast.T_target_source, slow.T_target_source, atol=1e-12)
    assert fast.n_inliers == slow.n_inliers
    assert fast.inlier_rmse == pytest.approx(slow.inlier_rmse, rel=1e-4)
    scale = np.abs(slow.hessian).max()
    np.testing.assert_allclose(fast.hessian, slow.hessian, atol=1e-5 * scale)
    np.testing.assert_allclose(fast.eigenvalues, slow.eigenvalues, rtol=1e-4, atol=1e-6 * scale)
    np.testing.assert_allclose(fast.covariance, slow.covariance, rtol=1e-3, atol=1e-3 * np.abs(slow.covariance).max())
    # rotation_scale: lever arms of all source points (fast) against the inliers' (slow)
    assert np.all(slow.rotation_scale < fast.rotation_scale)
    assert np.all(fast.rotation_scale < 1.25 * slow.rotation_scale)
    assert len(fast.degenerate_directions) == len(slow.degenerate_directions)
    assert fast.quality.passed == slow.quality.passed


def test_small_gicp_features_are_our_features(lidar):
    """Normals / covariances read back from small_gicp equal Open3D's PCA of the same neighbours."""
    from registration.preprocess import o3d_gicp_covariances

    pts = voxel_downsample(Cloud(lidar[1].points[np.einsum("ij,ij->i", lidar[1].points, lidar[1].points) > 0]),
                           0.25).points
    icp = reg.ICP(resolve_config(variant="gicp", backend="small_gicp", voxel_size=0.25))
    prepared = icp.backend.prepare(Cloud(pts), "target", FeatureNeeds(False, True, True), icp.cfg)
    c, handle = prepared.cloud, prepared.handle
    assert handle["tree"] is not None and handle["voxelmap"] is None
    np.testing.assert_allclose(c.covariances, o3d_gicp_covariances(pts, 7), atol=1e-6)


def test_vgicp_on_the_lidar_pair_from_perturbed_guesses(lidar):
    """VGICP (1 m voxel map) through our small_gicp backend, coarse to fine, 6 guesses of +-0.5 m / +-10 deg."""
    src, tgt, T_gt = lidar
    rng = np.random.default_rng(3)
    icp = reg.ICP(resolve_config(variant="gicp", backend="small_gicp", voxel_size=[1.0, 0.5, 0.25],
                                 vgicp_resolution=1.0))
    for _ in range(6):
        xi = np.r_[rng.uniform(-0.5, 0.5, 3), np.radians(rng.uniform(-10, 10, 3))]
        r = icp.register(src, tgt, init=T_gt @ lie.exp(xi))
        et, er = pose_errors(r.T_target_source, T_gt)
        assert et < 0.05 and er < 0.5, (xi, et, er)
        assert r.converged and r.quality.passed and r.backend == "small_gicp"
        assert np.all(np.isfinite(r.covariance)) and r.n_inliers > 0.5 * r.n_source


@pytest.mark.parametrize("kw", [dict(backend="native"), dict(backend="open3d"), dict(variant="point_to_plane")])
def test_vgicp_resolution_needs_small_gicp_gicp(kw):
    opts = dict(variant="gicp", backend="small_gicp", vgicp_resolution=1.0) | kw
    with pytest.raises(reg.RegistrationError, match="vgicp_resolution"):
        resolve_config(**opts)


def test_open3d_gicp_fixed_point_comes_from_the_diagnostics(lidar):
    src, tgt, T_gt = lidar
    r = reg.align(src, tgt, variant="gicp", backend="open3d", voxel_size=0.25)
    assert r.stop_reason == "step_size" and r.converged
    loose = reg.align(src, tgt, variant="gicp", backend="open3d", voxel_size=0.25, max_iterations=1)
    assert loose.stop_reason == "backend" and not loose.converged


def test_small_gicp_point_to_plane_with_the_users_target_normals():
    """Target normals supplied by the user stay ours for the diagnostics; small_gicp still gets its own."""
    from test_backends import perturbation, room_corner

    from registration.preprocess import o3d_normals

    P = room_corner()
    T = perturbation()
    tgt = Cloud(P, normals=o3d_normals(P, 15))
    src = Cloud(lie.transform_points(lie.inverse(T), P))
    r = reg.align(src, tgt, variant="point_to_plane", backend="small_gicp", max_correspondence_distance=0.5)
    et, er = pose_errors(r.T_target_source, T)
    assert r.converged and et < 1e-3 and er < 0.05, (et, er)
