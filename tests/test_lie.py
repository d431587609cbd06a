"""Unit tests of registration.lie: exp/log, compose/inverse, transform_points, is_rigid, rotation_angle.

Tolerances: ``exp`` is evaluated in closed form, so a round trip through a numerically stable ``log``
is exact to a few ulps (~1e-15). We allow 1e-12 for generic angles and 1e-9 near pi, where
``scipy.spatial.transform.Rotation`` still reaches ~1e-15 on the same matrices (so 1e-9 is generous).
"""

from __future__ import annotations

import numpy as np
import pytest

from registration import lie

RNG_SEED = 20240601


def _rot_z(th: float) -> np.ndarray:
    c, s = np.cos(th), np.sin(th)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _random_se3_twist(rng: np.random.Generator, angle: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return np.concatenate([rng.uniform(-2.0, 2.0, 3), angle * axis])


# ---------------------------------------------------------------------------------------------- SE(2)


def test_exp_se2_matches_hand_computed_matrix():
    # theta = pi/2, (x, y) = (1, 0): V = [[a, -b], [b, a]] with a = sin/th = 2/pi, b = (1-cos)/th = 2/pi
    T = lie.exp([1.0, 0.0, np.pi / 2])
    expected = np.array([[0.0, -1.0, 2 / np.pi], [1.0, 0.0, 2 / np.pi], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(T, expected, atol=1e-15)


def test_exp_se2_pure_translation_and_pure_rotation():
    np.testing.assert_allclose(lie.exp([0.3, -0.7, 0.0]), lie.from_xytheta(0.3, -0.7, 0.0), atol=0)
    np.testing.assert_allclose(lie.exp([0.0, 0.0, 0.4]), lie.from_xytheta(0.0, 0.0, 0.4), atol=1e-16)


@pytest.mark.parametrize("seed", range(5))
def test_se2_log_exp_round_trip_random(seed):
    rng = np.random.default_rng(RNG_SEED + seed)
    for _ in range(50):
        xi = np.array([*rng.uniform(-3.0, 3.0, 2), rng.uniform(-np.pi + 1e-6, np.pi - 1e-6)])
        np.testing.assert_allclose(lie.log(lie.exp(xi)), xi, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "theta",
    [0.0, 1e-14, -1e-12, 1e-10, 3e-10, 1e-8, -1e-6, 1e-3, np.pi - 1e-3, np.pi - 1e-8, -(np.pi - 1e-9), np.pi],
)
def test_se2_round_trip_tiny_and_near_pi(theta):
    xi = np.array([0.8, -1.3, theta])
    T = lie.exp(xi)
    assert lie.is_rigid(T)
    np.testing.assert_allclose(lie.log(T), xi, rtol=0, atol=1e-9)
    np.testing.assert_allclose(lie.exp(lie.log(T)), T, rtol=0, atol=1e-12)


def test_se2_exp_log_of_matrix_from_xytheta():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(50):
        T = lie.from_xytheta(*rng.uniform(-5, 5, 2), rng.uniform(-np.pi, np.pi))
        np.testing.assert_allclose(lie.exp(lie.log(T)), T, rtol=0, atol=1e-12)


def test_se2_angle_beyond_pi_wraps_but_gives_same_matrix():
    xi = np.array([0.5, 0.2, np.pi + 0.3])
    T = lie.exp(xi)
    back = lie.log(T)
    assert back[2] == pytest.approx(-np.pi + 0.3, abs=1e-12)
    np.testing.assert_allclose(lie.exp(back), T, atol=1e-12)


# ---------------------------------------------------------------------------------------------- SE(3)


def test_exp_se3_pure_rotation_about_z_is_rot_z():
    T = lie.exp([0, 0, 0, 0, 0, 0.7])
    np.testing.assert_allclose(T[:3, :3], _rot_z(0.7), atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], 0.0, atol=0)


def test_exp_se3_translation_uses_left_jacobian():
    # rotation pi/2 about z, v = (1, 0, 0): t = V v with V = I + b K + c K^2, b = (1-cos)/th^2, c = (th-sin)/th^3
    th = np.pi / 2
    T = lie.exp([1.0, 0.0, 0.0, 0.0, 0.0, th])
    b = 1.0 / th**2
    c = (th - 1.0) / th**3
    # K e_x = e_y, K^2 e_x = -e_x
    np.testing.assert_allclose(T[:3, 3], [1.0 - c * th**2, b * th, 0.0], atol=1e-15)


def test_exp_first_order_is_the_hat_map():
    """(exp(h xi) - I) / h -> hat(xi): checks the (translation, rotation) ordering of the twist."""
    h = 1e-7
    xi3 = np.array([0.3, -0.2, 0.5])
    hat3 = np.array([[0, -0.5, 0.3], [0.5, 0, -0.2], [0, 0, 0]])
    np.testing.assert_allclose((lie.exp(h * xi3) - np.eye(3)) / h, hat3, atol=1e-6)
    xi6 = np.array([0.3, -0.2, 0.1, 0.4, -0.5, 0.6])
    hat6 = np.zeros((4, 4))
    hat6[:3, :3] = lie.skew(xi6[3:])
    hat6[:3, 3] = xi6[:3]
    np.testing.assert_allclose((lie.exp(h * xi6) - np.eye(4)) / h, hat6, atol=1e-6)


@pytest.mark.parametrize("seed", range(5))
def test_se3_log_exp_round_trip_random(seed):
    rng = np.random.default_rng(RNG_SEED + 100 + seed)
    for _ in range(50):
        xi = _random_se3_twist(rng, rng.uniform(0.0, 3.0))
        T = lie.exp(xi)
        assert lie.is_rigid(T)
        np.testing.assert_allclose(lie.log(T), xi, rtol=0, atol=1e-12)
        np.testing.assert_allclose(lie.exp(lie.log(T)), T, rtol=0, atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-14, 1e-12, 1e-9, 9.9e-9, 1.01e-8, 1e-7, 1e-5, 1e-3])
def test_se3_round_trip_tiny_angles(angle):
    rng = np.random.default_rng(RNG_SEED + 7)
    for _ in range(10):
        xi = _random_se3_twist(rng, angle)
        T = lie.exp(xi)
        assert lie.is_rigid(T, atol=1e-12)
        np.testing.assert_allclose(lie.log(T), xi, rtol=0, atol=1e-12)
        np.testing.assert_allclose(lie.exp(lie.log(T)), T, rtol=0, atol=1e-12)


_NEAR_PI_AXES = [np.array([1.0, 2.0, 3.0]), np.array([-1.0, -2.0, -3.0]), np.array([0.3, -2.0, 0.5])]


@pytest.mark.parametrize("gap", [1e-2, 1e-3, 1e-4, 1e-5, 1.01e-6, 1e-8])
@pytest.mark.parametrize("axis_id", range(len(_NEAR_PI_AXES)))
def test_se3_exp_log_exp_near_pi(gap, axis_id):
    """exp(log(T)) == T for rotation angles pi - gap (scipy's rotvec is exact to 1e-15 on these)."""
    axis = _NEAR_PI_AXES[axis_id] / np.linalg.norm(_NEAR_PI_AXES[axis_id])
    xi = np.concatenate([[0.4, -0.2, 0.7], (np.pi - gap) * axis])
    T = lie.exp(xi)
    assert lie.is_rigid(T, atol=1e-12)
    np.testing.assert_allclose(lie.exp(lie.log(T)), T, rtol=0, atol=1e-9)


@pytest.mark.parametrize("gap", [1e-3, 1e-8])
@pytest.mark.parametrize("axis_id", range(len(_NEAR_PI_AXES)))
def test_se3_log_near_pi_returns_the_twist(gap, axis_id):
    """Below pi the log is unique (|w| < pi): log(exp(xi)) must give xi back, not a flipped axis."""
    axis = _NEAR_PI_AXES[axis_id] / np.linalg.norm(_NEAR_PI_AXES[axis_id])
    xi = np.concatenate([[0.4, -0.2, 0.7], (np.pi - gap) * axis])
    w = lie.log(lie.exp(xi))[3:]
    assert np.dot(w, axis) > 0.0, f"log flipped the rotation axis: {w} vs {xi[3:]}"
    np.testing.assert_allclose(w, xi[3:], rtol=0, atol=1e-6)


def test_se3_log_at_exactly_pi_is_a_valid_log():
    # at exactly pi, w and -w are both valid; the translation must still be reproduced exactly
    for axis in ([1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 2.0, -2.0]):
        a = np.asarray(axis) / np.linalg.norm(axis)
        T = lie.exp(np.concatenate([[0.3, 0.1, -0.4], np.pi * a]))
        back = lie.log(T)
        assert np.linalg.norm(back[3:]) == pytest.approx(np.pi, abs=1e-9)
        np.testing.assert_allclose(lie.exp(back), T, atol=1e-9)


# ---------------------------------------------------------------------------------------------- group ops


@pytest.mark.parametrize("dim", [2, 3])
def test_compose_inverse_identities(dim):
    rng = np.random.default_rng(RNG_SEED + dim)
    k = lie.dof(dim)
    I = np.eye(dim + 1)
    for _ in range(20):
        A, B, C = (lie.exp(rng.uniform(-1.5, 1.5, k)) for _ in range(3))
        np.testing.assert_allclose(lie.compose(A, lie.inverse(A)), I, atol=1e-14)
        np.testing.assert_allclose(lie.compose(lie.inverse(A), A), I, atol=1e-14)
        np.testing.assert_allclose(lie.inverse(lie.inverse(A)), A, atol=1e-14)
        np.testing.assert_allclose(lie.inverse(A), np.linalg.inv(A), atol=1e-13)
        np.testing.assert_allclose(lie.compose(A, B, C), A @ B @ C, atol=1e-14)
        np.testing.assert_allclose(lie.compose(lie.compose(A, B), C), lie.compose(A, lie.compose(B, C)), atol=1e-13)
        np.testing.assert_allclose(
            lie.inverse(lie.compose(A, B)), lie.compose(lie.inverse(B), lie.inverse(A)), atol=1e-13
        )
        assert lie.is_rigid(lie.compose(A, B, C))
    np.testing.assert_array_equal(lie.compose(A), A)


@pytest.mark.parametrize("dim", [2, 3])
def test_exp_of_negated_twist_is_inverse(dim):
    rng = np.random.default_rng(RNG_SEED + 10 + dim)
    for _ in range(20):
        xi = rng.uniform(-1.0, 1.0, lie.dof(dim))
        np.testing.assert_allclose(lie.exp(-xi), lie.inverse(lie.exp(xi)), atol=1e-14)
        # a one-parameter subgroup: exp(a xi) exp(b xi) = exp((a + b) xi)
        np.testing.assert_allclose(lie.exp(0.3 * xi) @ lie.exp(0.5 * xi), lie.exp(0.8 * xi), atol=1e-14)


def test_compose_order_matters():
    A = lie.from_xytheta(1.0, 0.0, 0.0)
    B = lie.from_xytheta(0.0, 0.0, np.pi / 2)
    # A @ B: rotate then translate; B @ A: translate then rotate
    np.testing.assert_allclose(lie.compose(A, B)[:2, 2], [1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(lie.compose(B, A)[:2, 2], [0.0, 1.0], atol=1e-15)


@pytest.mark.parametrize("dim", [2, 3])
def test_transform_points_matches_homogeneous_product(dim):
    rng = np.random.default_rng(RNG_SEED + 20 + dim)
    T = lie.exp(rng.uniform(-1.0, 1.0, lie.dof(dim)))
    P = rng.normal(size=(17, dim))
    homog = (T @ np.c_[P, np.ones(len(P))].T).T[:, :dim]
    np.testing.assert_allclose(lie.transform_points(T, P), homog, atol=1e-14)
    # the inverse maps back
    np.testing.assert_allclose(lie.transform_points(lie.inverse(T), lie.transform_points(T, P)), P, atol=1e-13)
    assert lie.transform_points(T, np.empty((0, dim))).shape == (0, dim)


def test_transform_points_hand_case():
    T = lie.from_xytheta(1.0, 2.0, np.pi / 2)
    np.testing.assert_allclose(lie.transform_points(T, np.array([[1.0, 0.0], [0.0, 1.0]])), [[1, 3], [0, 2]],
                               atol=1e-15)


def test_skew_is_cross_product():
    rng = np.random.default_rng(RNG_SEED)
    w, v = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(lie.skew(w) @ v, np.cross(w, v), atol=1e-15)
    np.testing.assert_allclose(lie.skew(w).T, -lie.skew(w), atol=0)


def test_dof_and_bad_sizes():
    assert lie.dof(2) == 3 and lie.dof(3) == 6
    with pytest.raises(ValueError):
        lie.dof(4)
    with pytest.raises(ValueError):
        lie.exp(np.zeros(4))
    with pytest.raises(ValueError):
        lie.log(np.eye(5))


# ---------------------------------------------------------------------------------------------- is_rigid


@pytest.mark.parametrize("dim", [2, 3])
def test_is_rigid_accepts_rigid_transforms(dim):
    rng = np.random.default_rng(RNG_SEED + 30 + dim)
    assert lie.is_rigid(np.eye(dim + 1))
    for _ in range(10):
        assert lie.is_rigid(lie.exp(rng.uniform(-3.0, 3.0, lie.dof(dim))))
    # diag(-1, -1) is a rotation by pi in 2D (det +1), not a reflection
    assert lie.is_rigid(np.diag([-1.0, -1.0, 1.0]))
    # a tiny perturbation within atol is still accepted
    T = np.eye(dim + 1)
    T[0, 0] += 1e-9
    assert lie.is_rigid(T)


def _bad_matrices():
    T3 = lie.exp([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    scaled = T3.copy()
    scaled[:3, :3] *= 1.01
    reflected = T3.copy()
    reflected[:3, :3] = reflected[:3, :3] @ np.diag([1.0, 1.0, -1.0])
    reflected2d = np.diag([1.0, -1.0, 1.0])
    shear = np.eye(3)
    shear[0, 1] = 0.05
    nan = T3.copy()
    nan[0, 3] = np.nan
    inf = T3.copy()
    inf[1, 1] = np.inf
    nan_rot = np.eye(3)
    nan_rot[0, 0] = np.nan
    bad_bottom = T3.copy()
    bad_bottom[3, 0] = 0.2
    bad_corner = T3.copy()
    bad_corner[3, 3] = 2.0
    return {
        "scaled": scaled,
        "reflected": reflected,
        "reflected2d": reflected2d,
        "shear": shear,
        "nan": nan,
        "inf": inf,
        "nan_rotation_2d": nan_rot,
        "bad_bottom_row": bad_bottom,
        "bad_corner": bad_corner,
        "zeros": np.zeros((4, 4)),
        "shape_3x4": np.eye(4)[:3],
        "shape_2x2": np.eye(2),
        "shape_5x5": np.eye(5),
        "shape_1d": np.ones(9),
        "shape_3d_array": np.ones((1, 4, 4)),
    }


@pytest.mark.parametrize("name", list(_bad_matrices()))
def test_is_rigid_rejects(name):
    assert not lie.is_rigid(_bad_matrices()[name])


# ---------------------------------------------------------------------------------------------- rotation_angle


def test_rotation_angle_se2():
    for th in (0.0, 0.3, -0.3, 2.0, -3.0, np.pi):
        assert lie.rotation_angle(lie.from_xytheta(1.0, -2.0, th)) == pytest.approx(abs(th), abs=1e-15)
    # beyond pi it is the geodesic angle in [0, pi]
    assert lie.rotation_angle(lie.from_xytheta(0, 0, np.pi + 0.5)) == pytest.approx(np.pi - 0.5, abs=1e-12)


def test_rotation_angle_se3():
    rng = np.random.default_rng(RNG_SEED + 40)
    for th in (0.1, 0.7, 1.5, 2.5, 3.0, np.pi):
        xi = _random_se3_twist(rng, th)
        assert lie.rotation_angle(lie.exp(xi)) == pytest.approx(th, abs=1e-12)
    # |w| > pi wraps: the geodesic angle is 2 pi - |w|
    xi = _random_se3_twist(rng, np.pi + 0.4)
    assert lie.rotation_angle(lie.exp(xi)) == pytest.approx(np.pi - 0.4, abs=1e-12)
    assert lie.rotation_angle(np.eye(4)) == 0.0


@pytest.mark.parametrize("th", [1e-3, 1e-5, 1e-7])
def test_rotation_angle_se3_small(th):
    # arccos of the trace: an O(1e-16) error in cos(th) becomes ~1e-16 / sin(th) in th, and for
    # th < ~1.5e-8 cos(th) rounds to 1. The achievable absolute accuracy is therefore ~sqrt(eps) = 1.5e-8;
    # we allow 3e-8 (the ICP step criterion compares against tolerances of 1e-5 by default).
    rng = np.random.default_rng(RNG_SEED + 41)
    xi = _random_se3_twist(rng, th)
    assert lie.rotation_angle(lie.exp(xi)) == pytest.approx(th, abs=3e-8)
