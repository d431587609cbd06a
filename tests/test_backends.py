"""The Open3D and small_gicp backends against exact answers, against our loop, and on real lidar."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

import registration as reg
from registration import lie
from registration.backends import BACKENDS as BACKENDS_REG
from registration.backends import open3d_backend
from registration.backends.base import LevelClouds, RunContext
from registration.config import resolve_config
from registration.icp.loop import ICP
from registration.icp.multiscale import Level
from registration.preprocess import CentredFrame
from registration.types import Cloud, RegistrationError

BACKENDS = ("native", "open3d", "small_gicp")
VARIANTS = ("point_to_point", "point_to_plane", "gicp")
LIDAR = Path(__file__).resolve().parents[1] / "registration" / "resources" / "data" / "lidar-pair"
TIGHT = {"translation_tolerance": 1e-8, "rotation_tolerance": 1e-8}


def pose_errors(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (rad) of ``T_true^-1 T_est``."""
    E = lie.inverse(T_true) @ T_est
    return float(np.linalg.norm(E[:3, 3])), lie.rotation_angle(E)


def room_corner(n: int = 5000, seed: int = 0) -> np.ndarray:
    """A room corner (floor, two walls) with an oblique panel and a box face, sampled at random."""
    rng = np.random.default_rng(seed)
    area = np.array([7.5, 5.0, 6.0, 1.5, 1.2])
    m = rng.multinomial(n, area / area.sum())
    u = [rng.random((k, 2)) for k in m]
    parts = [
        np.column_stack([3.0 * u[0][:, 0], 2.5 * u[0][:, 1], np.zeros(m[0])]),  # floor z = 0
        np.column_stack([np.zeros(m[1]), 2.5 * u[1][:, 0], 2.0 * u[1][:, 1]]),  # wall x = 0
        np.column_stack([3.0 * u[2][:, 0], np.zeros(m[2]), 2.0 * u[2][:, 1]]),  # wall y = 0
        np.column_stack([2.0 + 0.8 * u[3][:, 0], 1.2 + u[3][:, 1], 0.6 * u[3][:, 0]]),  # oblique panel
        np.column_stack([np.full(m[4], 1.2), 0.8 + 0.5 * u[4][:, 0], 0.7 * u[4][:, 1]]),  # box face
    ]
    return np.vstack(parts)


def perturbation(t: float = 0.2, deg: float = 5.0) -> np.ndarray:
    """A pose of exactly ``t`` metres and ``deg`` degrees about oblique axes."""
    v = np.array([0.6, -0.5, 0.62])
    w = np.array([0.5, -0.4, 0.75])
    T = lie.exp(np.r_[np.zeros(3), np.radians(deg) * w / np.linalg.norm(w)])
    T[:3, 3] = t * v / np.linalg.norm(v)
    return T


@pytest.fixture(scope="module")
def corner():
    """(source, target, T_target_source): the same random samples, 1 mm noise on each side."""
    P = room_corner()
    T = perturbation()
    rng = np.random.default_rng(1)
    tgt = P + rng.normal(0.0, 1e-3, P.shape)
    src = lie.transform_points(lie.inverse(T), P) + rng.normal(0.0, 1e-3, P.shape)
    return src, tgt, T


@pytest.fixture(scope="module")
def plane():
    """Points at random on z = 0 and a copy moved in the plane: x, y and yaw are unobservable."""
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(-2.0, 2.0, (4000, 2)), np.zeros(4000)])
    T = lie.exp(np.array([0.05, -0.03, 0.0, 0.0, 0.0, np.radians(2.0)]))
    return lie.transform_points(lie.inverse(T), P), P


@pytest.fixture(scope="module")
def lidar():
    def read(name):
        return np.asarray(o3d.io.read_point_cloud(str(LIDAR / name)).points)

    return read("source.ply"), read("target.ply"), np.loadtxt(LIDAR / "T_target_source.txt")


def options(backend: str, variant: str) -> dict:
    """Options every backend supports: the variant's defaults where possible."""
    if variant == "point_to_point":  # its defaults (Huber, 10 % trimming) are native-only
        return {"kernel": "none", "trim_ratio": 1.0, "max_iterations": 200}
    if backend == "small_gicp":  # no robust kernels in small_gicp.align
        return {"kernel": "none"}
    return {}


def assert_in_plane_degenerate(r) -> None:
    """A finite pose, and exactly the three in-plane directions (x, y, yaw) flagged degenerate."""
    assert np.all(np.isfinite(r.T_target_source))
    D = r.degenerate_directions
    assert D.shape == (3, 6), D
    in_plane = D[:, [0, 1, 5]]
    assert np.allclose(np.linalg.norm(in_plane, axis=1), 1.0, atol=1e-6)
    assert np.linalg.matrix_rank(in_plane, tol=1e-3) == 3
    assert r.is_degenerate and not r.quality.passed


def assert_complete(r) -> None:
    """The Result's diagnostics are present and finite whoever ran the iterations."""
    assert np.all(np.isfinite(r.T_target_source)) and lie.is_rigid(r.T_target_source)
    assert r.hessian.shape == (6, 6) and np.all(np.isfinite(r.hessian))
    assert r.eigenvalues.shape == (6,) and np.all(np.isfinite(r.eigenvalues)) and r.eigenvalues[0] > 0
    assert r.covariance.shape == (6, 6) and np.all(np.isfinite(r.covariance))
    assert 0.9 < r.fitness <= 1.0 and r.n_inliers > 0
    assert np.isfinite(r.inlier_rmse) and np.isfinite(r.sigma2) and np.isfinite(r.condition_number)
    assert r.quality.passed, r.quality.reasons


# --------------------------------------------------------------------------- exact answers
@pytest.mark.parametrize("voxel", [None, 0.05])
@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("backend", BACKENDS)
def test_recovers_known_pose(corner, backend, variant, voxel):
    src, tgt, T = corner
    r = reg.align(src, tgt, variant=variant, backend=backend, voxel_size=voxel, **options(backend, variant))
    et, er = pose_errors(r.T_target_source, T)
    assert et < 1e-3 and np.degrees(er) < 0.05, (et, np.degrees(er))
    assert r.backend == backend and r.variant == variant
    assert r.converged, r.stop_reason
    assert r.iterations == -1 if backend == "open3d" else r.iterations > 0
    assert_complete(r)


@pytest.mark.parametrize("voxel", [None, 0.05])
def test_open3d_point_to_plane_reaches_our_pose(corner, voxel):
    """Same clouds, normals, gate and no kernel: Open3D and our loop stop at the same pose."""
    src, tgt, _ = corner
    kw = dict(variant="point_to_plane", voxel_size=voxel, kernel="none", trim_ratio=1.0, **TIGHT)
    ours = reg.align(src, tgt, backend="native", **kw)
    theirs = reg.align(src, tgt, backend="open3d", **kw)
    et, er = pose_errors(theirs.T_target_source, ours.T_target_source)
    assert et < 1e-4 and er < 1e-4, (et, er)


@pytest.mark.parametrize("backend", ["open3d", "small_gicp"])
def test_gicp_reaches_our_pose(corner, backend):
    """Both libraries get our covariances (Open3D) or the same ones (small_gicp): same GICP optimum."""
    src, tgt, _ = corner
    kw = dict(variant="gicp", voxel_size=0.05, **TIGHT)
    et, er = pose_errors(reg.align(src, tgt, backend=backend, **kw).T_target_source,
                         reg.align(src, tgt, backend="native", **kw).T_target_source)
    assert et < 1e-6 and er < 1e-6, (et, er)


@pytest.mark.parametrize("kernel", ["huber", "cauchy", "geman_mcclure", "tukey"])
def test_open3d_kernels_are_ours(corner, kernel):
    """With a fixed scale, Open3D's kernel reaches our IRLS fixed point (checks GMLoss(k = c^2))."""
    src, tgt, _ = corner
    kw = dict(variant="point_to_plane", kernel=kernel, kernel_scale=0.002, max_iterations=100, normal_k=7,
              voxel_size=None, **TIGHT)
    et, er = pose_errors(reg.align(src, tgt, backend="open3d", **kw).T_target_source,
                         reg.align(src, tgt, backend="native", **kw).T_target_source)
    assert et < 1e-5 and er < 1e-5, (kernel, et, er)


def test_open3d_covariances_go_over_as_normals():
    """Our plane-regularised covariances are exactly I - (1 - eps) n n^T; others are passed as matrices."""
    rng = np.random.default_rng(3)
    n = rng.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    C = np.eye(3) - (1.0 - 0.01) * n[:, :, None] * n[:, None, :]
    found = open3d_backend.plane_normals(C)
    assert found is not None and abs(found[1] - 0.01) < 1e-12
    assert np.all(found[0][:, 0] >= 0.0)  # never near -x, where Open3D snaps the disc to x
    assert np.allclose(np.abs(np.sum(found[0] * n, axis=1)), 1.0)
    C[0, 2, 2] += 1e-3
    assert open3d_backend.plane_normals(C) is None


# --------------------------------------------------------------------------- what the loop is handed
def _level_inputs(src, tgt, variant, **overrides):
    """The prepared, centred finest level a backend's run_level receives, and its run context."""
    icp = ICP(resolve_config(variant=variant, backend="native", **overrides))
    pair = icp.prepare(Cloud(src), Cloud(tgt))
    return pair.pyramid.finest(), icp.context(pair)


def test_open3d_pairs_are_at_the_final_pose(corner):
    src, tgt, _ = corner
    lc, ctx = _level_inputs(src, tgt, "point_to_plane", kernel="none")
    s, t = lc.source, lc.target
    out = BACKENDS_REG.get("open3d").run_level(lc, np.eye(4), ctx, 0)
    sel, tidx = out.pairs
    assert np.all(np.diff(sel) > 0)
    pc = [o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(c.points))) for c in (s, t)]
    ev = np.asarray(o3d.pipelines.registration.evaluate_registration(pc[0], pc[1], 1.0, out.T).correspondence_set)
    ev = ev[np.argsort(ev[:, 0])]
    assert np.array_equal(ev[:, 0], sel) and np.array_equal(ev[:, 1], tidx)


def test_iteration_cap_is_not_convergence(corner):
    src, tgt, _ = corner
    for backend in ("open3d", "small_gicp"):
        r = reg.align(src, tgt, variant="gicp", backend=backend, max_iterations=1, voxel_size=None)
        assert not r.converged, backend
        assert r.stop_reason == ("backend" if backend == "open3d" else "max_iterations")
        assert r.iterations == (-1 if backend == "open3d" else 1)


def test_open3d_threads_are_applied(corner):
    src, tgt, _ = corner
    reg.align(src, tgt, variant="point_to_plane", backend="open3d", threads=1, voxel_size=0.1)
    assert o3d.utility.get_max_threads() == 1
    reg.align(src, tgt, variant="point_to_plane", backend="open3d", voxel_size=0.1)
    assert o3d.utility.get_max_threads() > 0


def test_open3d_gicp_nan_gives_back_the_input_pose(plane):
    """Raw (singular) covariances on z = 0 make Open3D's GICP return NaN; we never pass it on."""
    src, tgt = plane

    def raw_cov(p):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p - p.mean(axis=0)))
        pc.estimate_covariances(o3d.geometry.KDTreeSearchParamKNN(7))
        return np.asarray(pc.covariances).copy(), pc

    (Cs, ps), (Ct, pt) = raw_cov(src), raw_cov(tgt)
    direct = o3d.pipelines.registration.registration_generalized_icp(ps, pt, 1.0, np.eye(4))
    if np.all(np.isfinite(direct.transformation)):
        pytest.skip("this Open3D build does not return NaN here")
    icp = ICP(resolve_config(variant="gicp", backend="open3d"))
    s = Cloud(src - src.mean(axis=0), covariances=Cs)
    t = Cloud(tgt - tgt.mean(axis=0), covariances=Ct)
    T0 = lie.exp(np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.001]))
    lc = LevelClouds(0, Level(1, None, 1.0, 30), s, t)
    ctx = RunContext(icp.cfg.model_copy(update={"max_correspondence_distance": 1.0, "voxel_size": None,
                                                "translation_tolerance": 1e-4}),
                     icp.solver, CentredFrame(np.zeros(3), np.zeros(3)))
    out = BACKENDS_REG.get("open3d").run_level(lc, T0, ctx, 0)
    assert out.stop_reason == "backend_nan" and out.pairs is None and out.iterations == -1
    assert np.all(np.isfinite(out.T)) and np.array_equal(out.T, T0)


# --------------------------------------------------------------------------- degeneracy
@pytest.mark.parametrize("variant", ["point_to_plane", "gicp"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_planar_scene_is_flagged_degenerate(plane, backend, variant):
    """x, y and yaw are free on a plane. (GICP's in-plane information is eps = 1e-3 of the normal
    one, so its threshold must be above 1e-3: 1e-2, set explicitly. Point-to-point is not tested:
    its Hessian sum J^T J is full rank on any cloud; only the sampling pins the in-plane motion.)"""
    src, tgt = plane
    kw = {"kernel": "none"} if backend == "small_gicp" else {}
    if variant == "gicp":
        kw["degeneracy_threshold"] = 1e-2
    r = reg.align(src, tgt, variant=variant, backend=backend, **kw)
    assert_in_plane_degenerate(r)


# --------------------------------------------------------------------------- unsupported options
@pytest.mark.parametrize(
    ("backend", "variant", "overrides", "message"),
    [
        ("open3d", "point_to_plane", {"kernel": "welsch"}, "kernel='welsch'"),
        ("open3d", "point_to_point", {"kernel": "huber", "trim_ratio": 1.0}, "kernel='huber'"),
        ("open3d", "gicp", {"kernel": "cauchy"}, "kernel='cauchy'"),
        ("small_gicp", "point_to_plane", {"kernel": "huber"}, "no robust kernel"),
        ("open3d", "point_to_plane", {"trim_ratio": 0.9}, "trim_ratio"),
        ("small_gicp", "gicp", {"trim_ratio": 0.9}, "trim_ratio"),
        ("open3d", "gicp", {"mutual": True}, "mutual"),
        ("small_gicp", "point_to_point", {"mutual": True, "kernel": "none", "trim_ratio": 1.0}, "mutual"),
        ("open3d", "point_to_plane", {"normal_gate_deg": 30.0}, "normal_gate_deg"),
        ("small_gicp", "gicp", {"normal_gate_deg": 30.0}, "normal_gate_deg"),
        ("open3d", "gicp", {"tikhonov": 1e-3}, "tikhonov"),
        ("small_gicp", "gicp", {"tikhonov": 1e-3}, "tikhonov"),
    ],
)
def test_unsupported_options_raise(corner, backend, variant, overrides, message):
    src, tgt, _ = corner
    with pytest.raises(RegistrationError, match=message) as info:
        reg.align(src[:500], tgt[:500], variant=variant, backend=backend, **overrides)
    assert backend in str(info.value)


@pytest.mark.parametrize("backend", ["open3d", "small_gicp"])
def test_2d_clouds_are_refused(backend):
    pts = room_corner(300)[:, :2]
    with pytest.raises(RegistrationError, match="3D clouds only"):
        reg.align(pts, pts, variant="point_to_point", backend=backend, kernel="none", trim_ratio=1.0)


# --------------------------------------------------------------------------- real lidar
@pytest.mark.parametrize("variant", ["point_to_plane", "gicp"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_lidar_pair(lidar, backend, variant):
    """The 64-beam pair at 0.25 m voxels from the identity: within 5 cm and 0.5 deg of the reference."""
    src, tgt, T = lidar
    r = reg.align(src, tgt, variant=variant, backend=backend, voxel_size=0.25, **options(backend, variant))
    et, er = pose_errors(r.T_target_source, T)
    assert et < 0.05 and np.degrees(er) < 0.5, (et, np.degrees(er))
    assert r.converged and r.quality.passed, (r.stop_reason, r.quality.reasons)


@pytest.mark.parametrize(
    ("backend", "variant"),
    [(b, v) for b in ("native", "open3d", "small_gicp", "open3d_tensor") for v in ("point_to_plane", "gicp")
     if not (b == "open3d_tensor" and v == "gicp")],  # Open3D 0.20's tensor pipeline has no GICP
)
@pytest.mark.slow
def test_lidar_pair_from_perturbed_guesses_on_every_backend(lidar, backend, variant):
    """12 fixed-seed guesses up to 0.5 m / 10 deg off, each backend's recommended defaults, voxel pyramid
    1 / 0.5 / 0.25 m: within 5 cm and 0.5 deg, converged; swapping source and target gives the inverse.

    (A single 0.25 m level fails from the larger guesses on every backend: 4-6 of 12 within bounds.)"""
    from test_3d import perturbations

    src, tgt, T = lidar
    icp = ICP(resolve_config(variant=variant, backend=backend, voxel_size=[1.0, 0.5, 0.25]))
    s, t = Cloud(src), Cloud(tgt)
    for xi in perturbations():
        r = icp.register(s, t, init=T @ lie.exp(xi))
        et, er = pose_errors(r.T_target_source, T)
        assert et < 0.05 and np.degrees(er) < 0.5 and r.converged, (xi, et, np.degrees(er), r.stop_reason)
    fwd = icp.register(s, t)
    bwd = icp.register(t, s)
    et, er = pose_errors(bwd.T_target_source, lie.inverse(T))
    assert et < 0.05 and np.degrees(er) < 0.5, (et, np.degrees(er))
    et, er = pose_errors(fwd.T_target_source @ bwd.T_target_source, np.eye(4))
    assert et < 0.02 and np.degrees(er) < 0.2, (et, np.degrees(er))
