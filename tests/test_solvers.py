"""Unit tests of registration.solvers on hand-made correspondences with known answers.

Every pair set here is built directly (no matching), so a solver is tested in isolation:
``Pairs.src`` are source points already moved by the current pose, ``Pairs.tgt`` their matches.
"""

from __future__ import annotations

import numpy as np
import pytest

from registration import lie
from registration.solvers import VARIANTS, Pairs, make_prior
from registration.solvers.base import solve_increment
from registration.solvers.gicp import GICP
from registration.solvers.point_to_line import PointToLine
from registration.solvers.point_to_plane import PointToPlane
from registration.solvers.point_to_point import PointToPoint, procrustes

SEED = 1234


def _rng(k: int = 0) -> np.random.Generator:
    return np.random.default_rng(SEED + k)


def _random_pose(rng, dim: int, t_max: float = 1.0, r_max: float = 1.0) -> np.ndarray:
    if dim == 2:
        return lie.exp([*rng.uniform(-t_max, t_max, 2), rng.uniform(-r_max, r_max)])
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return lie.exp(np.concatenate([rng.uniform(-t_max, t_max, 3), rng.uniform(-r_max, r_max) * axis]))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _spd(rng, n: int, d: int) -> np.ndarray:
    A = rng.normal(size=(n, d, d))
    return np.einsum("nij,nkj->nik", A, A) + 0.1 * np.eye(d)


def _cost_pp(T: np.ndarray, src: np.ndarray, tgt: np.ndarray, w: np.ndarray) -> float:
    e = lie.transform_points(T, src) - tgt
    return float(w @ np.einsum("ij,ij->i", e, e))


# ============================================================================================ procrustes


@pytest.mark.parametrize("dim", [2, 3])
def test_procrustes_recovers_known_transform(dim):
    rng = _rng(dim)
    for _ in range(10):
        T = _random_pose(rng, dim, t_max=5.0, r_max=3.0)
        src = rng.normal(scale=2.0, size=(30, dim))
        tgt = lie.transform_points(T, src)
        np.testing.assert_allclose(procrustes(src, tgt, np.ones(30)), T, rtol=0, atol=1e-12)
        # positive, non-uniform weights do not change the exact answer
        np.testing.assert_allclose(procrustes(src, tgt, rng.uniform(0.1, 3.0, 30)), T, rtol=0, atol=1e-12)


def test_procrustes_2d_rotation_sign():
    # a pure +30 degree rotation about the origin: the 2D closed form must not return -30 degrees
    th = np.deg2rad(30.0)
    src = np.array([[1.0, 0.0], [0.0, 2.0], [-1.0, -0.5]])
    tgt = lie.transform_points(lie.from_xytheta(0, 0, th), src)
    T = procrustes(src, tgt, np.ones(3))
    assert np.arctan2(T[1, 0], T[0, 0]) == pytest.approx(th, abs=1e-14)


def test_procrustes_minimal_sets():
    # two points fix an SE(2) motion, three non-collinear points an SE(3) one
    T2 = lie.from_xytheta(0.3, -1.0, 2.0)
    src2 = np.array([[0.0, 0.0], [1.0, 0.5]])
    np.testing.assert_allclose(procrustes(src2, lie.transform_points(T2, src2), np.ones(2)), T2, atol=1e-12)
    T3 = lie.exp([0.5, 0.2, -0.1, 0.3, -1.2, 0.8])
    src3 = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    np.testing.assert_allclose(procrustes(src3, lie.transform_points(T3, src3), np.ones(3)), T3, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_procrustes_zero_weight_outlier_is_ignored(dim):
    rng = _rng(10 + dim)
    T = _random_pose(rng, dim)
    src = rng.normal(size=(20, dim))
    tgt = lie.transform_points(T, src)
    tgt[7] += 50.0  # a wild outlier ...
    w = np.ones(20)
    # ... which does spoil the unweighted fit ...
    assert np.abs(procrustes(src, tgt, w) - T).max() > 1e-2
    w[7] = 0.0
    # ... and is ignored with weight zero
    np.testing.assert_allclose(procrustes(src, tgt, w), T, rtol=0, atol=1e-12)


def test_procrustes_3d_coplanar_points():
    # planar data make H rank 2: the SVD's third singular vectors are arbitrary and the plain
    # V U^T can come out a reflection (Arun's failure case); the det fix must still give T exactly
    rng = _rng(20)
    for _ in range(20):
        T = _random_pose(rng, 3, r_max=3.0)
        src = np.c_[rng.normal(size=(15, 2)), np.zeros(15)]
        T_hat = procrustes(src, lie.transform_points(T, src), np.ones(15))
        assert np.linalg.det(T_hat[:3, :3]) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(T_hat, T, rtol=0, atol=1e-12)


def _local_rotation_perturbations(dim: int, h: float):
    if dim == 2:
        return [lie.exp([0, 0, s * h]) for s in (-1, 1)]
    return [lie.exp(np.r_[0, 0, 0, s * h * e]) for e in np.eye(3) for s in (-1, 1)]


@pytest.mark.parametrize("dim", [2, 3])
def test_procrustes_reflection_configuration_gives_a_proper_rotation(dim):
    """Target = mirror image of the source: the best orthogonal map is a reflection; we need det(R) = +1."""
    rng = _rng(30 + dim)
    src = rng.normal(size=(40, dim)) * np.arange(1, dim + 1)  # anisotropic, not symmetric
    mirror = np.eye(dim)
    mirror[-1, -1] = -1.0
    tgt = src @ mirror.T + 0.3
    w = rng.uniform(0.5, 1.5, 40)
    T = procrustes(src, tgt, w)
    R = T[:dim, :dim]
    assert lie.is_rigid(T)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    # it is the constrained optimum: no small rotation or translation about it lowers the cost
    c0 = _cost_pp(T, src, tgt, w)
    for dR in _local_rotation_perturbations(dim, 1e-3):
        c = centred_rotation_cost(dR, T, src, tgt, w)
        assert c >= c0 - 1e-12 * c0
    for e in np.eye(dim):
        for s in (-1, 1):
            Tt = T.copy()
            Tt[:dim, dim] += s * 1e-3 * e
            assert _cost_pp(Tt, src, tgt, w) >= c0


def centred_rotation_cost(dR, T, src, tgt, w):
    """Cost after rotating the fitted source about its weighted centroid by dR."""
    dim = src.shape[1]
    moved = lie.transform_points(T, src)
    c = w @ moved / w.sum()
    moved = (moved - c) @ dR[:dim, :dim].T + c
    e = moved - tgt
    return float(w @ np.einsum("ij,ij->i", e, e))


def test_procrustes_2d_matches_brute_force_angle_search():
    # 2D mirror data: the optimum angle from a dense 1D search equals the closed form
    rng = _rng(40)
    src = rng.normal(size=(25, 2)) * [3.0, 1.0]
    tgt = src * [1.0, -1.0] + rng.normal(scale=0.1, size=(25, 2))
    w = np.ones(25)
    T = procrustes(src, tgt, w)
    ths = np.linspace(-np.pi, np.pi, 200001)
    ps, qs = src - src.mean(0), tgt - tgt.mean(0)
    costs = [np.sum((ps @ lie.from_xytheta(0, 0, th)[:2, :2].T - qs) ** 2) for th in ths[::100]]
    best = ths[::100][int(np.argmin(costs))]
    fine = np.linspace(best - 0.01, best + 0.01, 20001)
    costs = [np.sum((ps @ lie.from_xytheta(0, 0, th)[:2, :2].T - qs) ** 2) for th in fine]
    th_bf = fine[int(np.argmin(costs))]
    assert np.arctan2(T[1, 0], T[0, 0]) == pytest.approx(th_bf, abs=2e-6)  # grid step 1e-6


def test_point_to_point_step_without_prior_is_procrustes():
    rng = _rng(50)
    src = rng.normal(size=(30, 3))
    tgt = lie.transform_points(_random_pose(rng, 3), src) + rng.normal(scale=0.01, size=(30, 3))
    w = rng.uniform(0.2, 1.0, 30)
    np.testing.assert_array_equal(PointToPoint().step(Pairs(src, tgt), w, None), procrustes(src, tgt, w))


# ============================================================================================ point-to-line/plane


def _lines_2d(rng, n_per: int = 15):
    """Points on 4 lines of different directions and offsets, with their unit normals."""
    pts, nrm = [], []
    for ang, off in [(0.1, 1.0), (1.4, -2.0), (2.5, 0.5), (-0.8, 3.0)]:
        d = np.array([np.cos(ang), np.sin(ang)])
        n = np.array([-d[1], d[0]])
        s = rng.uniform(-2.0, 2.0, n_per)
        pts.append(off * n + s[:, None] * d + rng.uniform(-1, 1) * d)
        nrm.append(np.tile(n, (n_per, 1)))
    return np.vstack(pts), np.vstack(nrm)


def _planes_3d(rng, n_per: int = 15):
    """Points on 5 planes in general position, with their unit normals."""
    pts, nrm = [], []
    normals = _unit(np.array([[0, 0, 1.0], [1, 0, 0.2], [0.1, 1, 0], [1, 1, 1.0], [-1, 0.5, 0.3]]))
    for n, off in zip(normals, [0.0, 2.0, -1.5, 1.0, 0.7], strict=True):
        u = _unit(np.cross(n, [0.3, 0.5, 0.7]))
        v = np.cross(n, u)
        ab = rng.uniform(-2.0, 2.0, (n_per, 2))
        pts.append(off * n + ab[:, :1] * u + ab[:, 1:] * v)
        nrm.append(np.tile(n, (n_per, 1)))
    return np.vstack(pts), np.vstack(nrm)


@pytest.mark.parametrize(("solver", "dim"), [(PointToLine, 2), (PointToPlane, 3)])
def test_point_to_normal_pure_translation_single_step_is_exact(solver, dim):
    rng = _rng(60 + dim)
    q, n = _lines_2d(rng) if dim == 2 else _planes_3d(rng)
    n = n * rng.choice([-1.0, 1.0], size=(len(n), 1))  # unoriented normals: the sign must not matter
    t = rng.uniform(-0.3, 0.3, dim)
    # the source points slid along their line/plane (zero-residual along it) then shifted by -t
    slide = rng.normal(scale=0.2, size=q.shape)
    slide -= np.einsum("ij,ij->i", slide, n)[:, None] * n
    src = q + slide - t
    dT = solver().step(Pairs(src, q, n), np.ones(len(q)), None)
    expected = np.eye(dim + 1)
    expected[:dim, dim] = t
    np.testing.assert_allclose(dT, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize(("solver", "dim"), [(PointToLine, 2), (PointToPlane, 3)])
def test_point_to_normal_residuals_are_signed_distances(solver, dim):
    q = np.zeros((2, dim))
    n = np.zeros((2, dim))
    n[:, -1] = 1.0
    src = q.copy()
    src[0, -1] = 0.25
    src[1, -1] = -0.5
    src[1, 0] = 3.0  # sliding along the line/plane does not count
    np.testing.assert_allclose(solver().residuals(Pairs(src, q, n)), [0.25, -0.5], atol=0)


@pytest.mark.parametrize(("solver", "dim"), [(PointToLine, 2), (PointToPlane, 3)])
def test_point_to_normal_converges_quadratically_on_a_rigid_motion(solver, dim):
    # Gauss-Newton on zero-residual data: a few steps on a moderate motion reach machine precision
    rng = _rng(70 + dim)
    q, n = _lines_2d(rng, 30) if dim == 2 else _planes_3d(rng, 30)
    T = _random_pose(rng, dim, t_max=0.2, r_max=0.2)
    src = lie.transform_points(lie.inverse(T), q)
    T_hat = np.eye(dim + 1)
    s = solver()
    for _ in range(6):
        # correspondences fixed to the true ones; normals held at the target
        T_hat = s.step(Pairs(lie.transform_points(T_hat, src), q, n), np.ones(len(q)), None) @ T_hat
    np.testing.assert_allclose(T_hat, T, rtol=0, atol=1e-12)


# ============================================================================================ Jacobians


def _make_case(name: str, dim: int, rng):
    K = 12
    src = rng.normal(size=(K, dim))
    tgt = src + rng.normal(scale=0.3, size=(K, dim))
    normals = _unit(rng.normal(size=(K, dim)))
    info = np.linalg.inv(_spd(rng, K, dim))
    return Pairs(src, tgt, normals if name in ("point_to_line", "point_to_plane") else None,
                 info if name == "gicp" else None)


def _residual_vector(name: str, pairs: Pairs, s_moved: np.ndarray) -> np.ndarray:
    """The residual each solver whitens and squares, as a (K, m) array, at moved source points."""
    e = s_moved - pairs.tgt
    if name == "point_to_point":
        return e
    if name in ("point_to_line", "point_to_plane"):
        return np.einsum("ij,ij->i", e, pairs.tgt_normals)[:, None]
    # gicp: whitened e -> L^T e with info = L L^T, so ||L^T e||^2 = e^T info e (info held fixed)
    L = np.linalg.cholesky(pairs.info)
    return np.einsum("nji,nj->ni", L, e)


CASES = [("point_to_point", 2), ("point_to_point", 3), ("point_to_line", 2), ("point_to_plane", 3),
         ("gicp", 2), ("gicp", 3)]


@pytest.mark.parametrize(("name", "dim"), CASES)
def test_linearize_matches_finite_differences(name, dim):
    """H = J^T W J and g = J^T W r, with J the derivative of the residual under src -> exp(xi) src.

    Central differences with h = 1e-6: truncation ~h^2 |r'''| ~ 1e-12, rounding ~eps/h ~ 1e-10, so
    a relative 1e-7 on H and g catches any sign, ordering or factor error in the analytic Jacobian.
    """
    rng = _rng(80 + dim + 10 * len(name))
    pairs = _make_case(name, dim, rng)
    w = rng.uniform(0.1, 2.0, len(pairs.src))
    k = lie.dof(dim)
    h = 1e-6
    r0 = _residual_vector(name, pairs, pairs.src)
    J = np.empty((r0.shape[0], r0.shape[1], k))
    for j in range(k):
        xi = np.zeros(k)
        xi[j] = h
        rp = _residual_vector(name, pairs, lie.transform_points(lie.exp(xi), pairs.src))
        rm = _residual_vector(name, pairs, lie.transform_points(lie.exp(-xi), pairs.src))
        J[:, :, j] = (rp - rm) / (2 * h)
    H_fd = np.einsum("n,nij,nik->jk", w, J, J)
    g_fd = np.einsum("n,nij,ni->j", w, J, r0)
    H, g = VARIANTS.get(name).solver().linearize(pairs, w)
    assert H.shape == (k, k) and g.shape == (k,)
    np.testing.assert_allclose(H, H_fd, rtol=1e-7, atol=1e-7 * np.abs(H_fd).max())
    np.testing.assert_allclose(g, g_fd, rtol=1e-7, atol=1e-7 * np.abs(g_fd).max())
    # and the scalar residuals the solver reports are the norms of that residual vector
    r = VARIANTS.get(name).solver().residuals(pairs)
    np.testing.assert_allclose(np.abs(r), np.linalg.norm(r0, axis=1), rtol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_gicp_identity_information_reproduces_point_to_point(dim):
    rng = _rng(90 + dim)
    src = rng.normal(size=(20, dim))
    tgt = src + rng.normal(scale=0.2, size=(20, dim))
    w = rng.uniform(0.1, 1.0, 20)
    info = np.tile(np.eye(dim), (20, 1, 1))
    H_g, g_g = GICP().linearize(Pairs(src, tgt, info=info), w)
    H_p, g_p = PointToPoint().linearize(Pairs(src, tgt), w)
    np.testing.assert_allclose(H_g, H_p, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(g_g, g_p, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(GICP().residuals(Pairs(src, tgt, info=info)),
                               PointToPoint().residuals(Pairs(src, tgt)), rtol=1e-14)


def test_gicp_step_recovers_small_motion_of_zero_residual_data():
    rng = _rng(95)
    q = rng.normal(size=(40, 3))
    info = np.linalg.inv(_spd(rng, 40, 3))
    T = _random_pose(rng, 3, t_max=0.1, r_max=0.1)
    src = lie.transform_points(lie.inverse(T), q)
    T_hat = np.eye(4)
    for _ in range(6):
        T_hat = GICP().step(Pairs(lie.transform_points(T_hat, src), q, info=info), np.ones(40), None) @ T_hat
    np.testing.assert_allclose(T_hat, T, rtol=0, atol=1e-12)


# ============================================================================================ priors


def _some_system(rng, dim=3):
    src = rng.normal(size=(20, dim))
    tgt = lie.transform_points(_random_pose(rng, dim, 0.2, 0.2), src)
    pairs = Pairs(src, tgt)
    w = np.ones(20)
    return pairs, w, *PointToPoint().linearize(pairs, w)


def test_make_prior_none_when_nothing_configured():
    assert make_prior(0.0, np.eye(4), None, None) is None


def test_make_prior_pose_without_information_is_an_error():
    with pytest.raises(ValueError):
        make_prior(0.0, np.eye(4), np.eye(4), None)


def test_tikhonov_adds_lambda_identity():
    rng = _rng(100)
    _, _, H, g = _some_system(rng)
    lam = 0.37
    T_init = _random_pose(rng, 3, 0.3, 0.3)
    add = make_prior(lam, T_init, None, None)
    # at the initial guess the motion is zero: H += lambda I, g unchanged
    H2, g2 = add(H, g, T_init)
    np.testing.assert_allclose(H2 - H, lam * np.eye(6), atol=1e-15)
    np.testing.assert_allclose(g2, g, atol=1e-15)
    # away from it, g gains lambda * log(T T_init^-1) (the gradient of lambda ||xi + e0||^2 at xi = 0)
    T = _random_pose(rng, 3, 0.3, 0.3) @ T_init
    H3, g3 = add(H, g, T)
    np.testing.assert_allclose(H3 - H, lam * np.eye(6), atol=1e-15)
    np.testing.assert_allclose(g3 - g, lam * lie.log(T @ lie.inverse(T_init)), atol=1e-14)
    # the inputs are not modified in place
    H4, g4 = add(H, g, T_init)
    np.testing.assert_array_equal(H4, H2)
    np.testing.assert_array_equal(g4, g2)


def test_tikhonov_shrinks_the_increment():
    rng = _rng(101)
    pairs, w, H, g = _some_system(rng)
    xi_free = -np.linalg.solve(H, g)
    prev = np.linalg.norm(xi_free)
    for lam in (1.0, 10.0, 100.0, 1e4):
        add = make_prior(lam, np.eye(4), None, None)
        dT = solve_increment(H, g, lambda H_, g_, _a=add: _a(H_, g_, np.eye(4)))
        xi = lie.log(dT)
        np.testing.assert_allclose(xi, -np.linalg.solve(H + lam * np.eye(6), g), atol=1e-12)
        assert np.linalg.norm(xi) < prev
        prev = np.linalg.norm(xi)


def test_strong_tikhonov_pulls_back_to_the_initial_guess():
    rng = _rng(104)
    _, _, H, g = _some_system(rng)
    T_init = _random_pose(rng, 3, 0.2, 0.2)
    T = _random_pose(rng, 3, 0.05, 0.05) @ T_init  # the loop has moved away from the initial guess
    add = make_prior(1e12, T_init, None, None)
    dT = solve_increment(H, g, lambda H_, g_: add(H_, g_, T))
    # xi = -log(T T_init^-1) to O(|H| / lambda): exp(xi) T = T_init exactly in the limit
    np.testing.assert_allclose(dT @ T, T_init, rtol=0, atol=1e-8)


def test_prior_pose_adds_information_and_its_error():
    rng = _rng(102)
    _, _, H, g = _some_system(rng)
    T = _random_pose(rng, 3, 0.3, 0.3)
    T_prior = _random_pose(rng, 3, 0.3, 0.3)
    Omega = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    H2, g2 = make_prior(0.0, np.eye(4), T_prior, Omega)(H, g, T)
    np.testing.assert_allclose(H2, H + Omega, atol=1e-14)
    np.testing.assert_allclose(g2, g + Omega @ lie.log(T @ lie.inverse(T_prior)), atol=1e-14)


@pytest.mark.parametrize("dim", [2, 3])
def test_prior_pose_pulls_the_step_toward_the_prior(dim):
    rng = _rng(103 + dim)
    k = lie.dof(dim)
    q = rng.normal(size=(30, dim))
    T_data = _random_pose(rng, dim, 0.2, 0.2)  # where the data alone would put the pose
    T_prior = _random_pose(rng, dim, 0.2, 0.2)  # where the prior wants it
    T_cur = np.eye(dim + 1)
    src = lie.transform_points(lie.inverse(T_data), q)
    pairs = Pairs(lie.transform_points(T_cur, src), q)
    w = np.ones(30)

    def new_pose(strength):
        add = make_prior(0.0, T_cur, T_prior, strength * np.eye(k))
        dT = PointToPoint().step(pairs, w, lambda H, g: add(H, g, T_cur))
        return dT @ T_cur

    def dist(A, B):
        return np.linalg.norm(lie.log(A @ lie.inverse(B)))

    # no prior weight: the Gauss-Newton step of the data; one step from identity is close to T_data
    assert dist(new_pose(0.0), T_data) < 0.05
    # increasing the information moves the step monotonically from the data towards the prior
    d_prior = [dist(new_pose(s), T_prior) for s in (0.0, 1.0, 10.0, 100.0, 1e3)]
    assert all(a > b for a, b in zip(d_prior, d_prior[1:], strict=False))
    # an overwhelming prior lands on it: exp(-e0) exp(e0) = I, so the step is exactly -log(T T_prior^-1)
    np.testing.assert_allclose(new_pose(1e12), T_prior, rtol=0, atol=1e-8)


def test_point_to_point_with_prior_takes_gauss_newton_step():
    rng = _rng(110)
    pairs, w, H, g = _some_system(rng)
    add = make_prior(1e-3, np.eye(4), None, None)
    dT = PointToPoint().step(pairs, w, lambda H_, g_: add(H_, g_, np.eye(4)))
    np.testing.assert_allclose(lie.log(dT), -np.linalg.solve(H + 1e-3 * np.eye(6), g), atol=1e-12)


# ============================================================================================ solve_increment


def test_solve_increment_singular_and_rank_deficient():
    assert solve_increment(np.zeros((3, 3)), np.zeros(3), None) is None
    assert solve_increment(np.full((3, 3), np.nan), np.zeros(3), None) is None
    # 2D points on one line y = 0 with normals (0, 1): translation along x is unobservable
    x = np.linspace(-2, 2, 21)
    q = np.c_[x, np.zeros_like(x)]
    n = np.tile([0.0, 1.0], (21, 1))
    src = q + [0.3, -0.1]  # offset along and across the line
    pairs = Pairs(src, q, n)
    H, g = PointToLine().linearize(pairs, np.ones(21))
    assert np.linalg.matrix_rank(H) == 2
    xi = lie.log(PointToLine().step(pairs, np.ones(21), None))
    # minimum-norm: no step along the unobservable x; the across-line offset is removed exactly
    np.testing.assert_allclose(xi, [0.0, 0.1, 0.0], atol=1e-12)


# ============================================================================================ Open3D


@pytest.fixture(scope="module")
def o3d():
    import open3d  # a hard dependency of the package; its import needs libusb-1.0-0 (see Makefile)

    return open3d


def _o3d_clouds(o3d, src, tgt, normals=None):
    s = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
    t = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt))
    if normals is not None:
        t.normals = o3d.utility.Vector3dVector(normals)
    return s, t


def test_point_to_point_matches_open3d(o3d):
    rng = _rng(120)
    src = rng.normal(size=(80, 3)) * [2.0, 1.0, 0.5]
    tgt = lie.transform_points(_random_pose(rng, 3, 1.0, 1.0), src) + rng.normal(scale=0.05, size=(80, 3))
    perm = rng.permutation(80)
    tgt_shuffled = np.empty_like(tgt)
    tgt_shuffled[perm] = tgt  # target i sits at index perm[i]: the correspondence list must be honoured
    corres = np.c_[np.arange(80), perm].astype(np.int32)
    s, t = _o3d_clouds(o3d, src, tgt_shuffled)
    T_o3d = o3d.pipelines.registration.TransformationEstimationPointToPoint().compute_transformation(
        s, t, o3d.utility.Vector2iVector(corres))
    ours = PointToPoint().step(Pairs(src, tgt), np.ones(80), None)
    # both are the closed-form least-squares optimum (Open3D: Eigen::umeyama); noise does not matter
    np.testing.assert_allclose(ours, np.asarray(T_o3d), rtol=0, atol=1e-9)


def _euler_xyz_to_matrix(a):
    """Open3D's TransformVector6dToMatrix4d rotation: Rz(a2) @ Ry(a1) @ Rx(a0)."""
    cx, cy, cz = np.cos(a)
    sx, sy, sz = np.sin(a)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _matrix_to_euler_xyz(R):
    """Inverse of the above for |angles| < pi/2."""
    return np.array([np.arctan2(R[2, 1], R[2, 2]), -np.arcsin(R[2, 0]), np.arctan2(R[1, 0], R[0, 0])])


def test_point_to_plane_matches_open3d(o3d):
    """One point-to-plane step on the same correspondences as Open3D.

    Both solve the same linear system: residual n.(s - q), Jacobian rows [n, s x n] (Open3D orders
    them [s x n, n]). They differ only in how the solution x = (v, w) becomes a matrix: we take
    exp(x) (Rodrigues rotation, translation V(w) v); Open3D takes R = Rz(w_z) Ry(w_y) Rx(w_x) and t = v.
    So we compare (1) the twists, which must agree to round-off (1e-9), recovering Open3D's from its
    matrix (t directly, w by inverting the Euler composition) and ours with log; and (2) the matrices,
    which differ at second order: |R_euler - R_exp| <= |w|^2 and |t - V v| <= |w| |v| / 2 + O(|w|^2 |v|),
    so on a small motion (|w| ~ 0.03, |v| ~ 0.05) we allow |w|^2 + |w| |v| entry-wise.
    """
    rng = _rng(130)
    q, n = _planes_3d(rng, 40)
    T = lie.exp([0.03, -0.02, 0.035, 0.02, -0.015, 0.012])
    src = lie.transform_points(lie.inverse(T), q) + rng.normal(scale=0.002, size=q.shape)
    K = len(q)
    s, t = _o3d_clouds(o3d, src, q, n)
    corres = o3d.utility.Vector2iVector(np.c_[np.arange(K), np.arange(K)].astype(np.int32))
    T_o3d = np.asarray(
        o3d.pipelines.registration.TransformationEstimationPointToPlane().compute_transformation(s, t, corres))
    dT = PointToPlane().step(Pairs(src, q, n), np.ones(K), None)
    xi = lie.log(dT)
    xi_o3d = np.concatenate([T_o3d[:3, 3], _matrix_to_euler_xyz(T_o3d[:3, :3])])
    np.testing.assert_allclose(_euler_xyz_to_matrix(xi_o3d[3:]), T_o3d[:3, :3], atol=1e-14)
    np.testing.assert_allclose(xi, xi_o3d, rtol=0, atol=1e-9)
    w, v = np.linalg.norm(xi[3:]), np.linalg.norm(xi[:3])
    np.testing.assert_allclose(dT, T_o3d, rtol=0, atol=w**2 + w * v)
    # and the difference really is second order, not zero (so the comparison above is meaningful)
    assert np.abs(dT - T_o3d).max() > 1e-6
