"""Property tests of the whole registration: random rigid motions of noise-free, non-symmetric shapes.

The source is the target's own sample set moved by ``T^-1``, so ``T`` is an exact zero-cost
solution and every variant must land on it to round-off; 1e-6 on the matrix entries leaves room
for the stopping rule (tolerances are tightened to 1e-10 so that the loop does not stop early).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from registration import align, lie

SETTINGS = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,  # reproducible in CI: a failure is a failure, not a flake
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)

# The variant's recommended kernel (and trimming) are kept, but the distance gate is lifted: the
# default 0.5-1 m gate is sized for real data, and a 0.3 rad rotation alone moves a point 2 m from
# the centre by 0.6 m, so with the gate the correct pairs can be rejected at the start (a basin
# limit of the configuration, not of the algorithm). Noise-free data have no outliers to gate.
TIGHT = dict(translation_tolerance=1e-10, rotation_tolerance=1e-10, cost_tolerance=0.0, max_iterations=200,
             max_correspondence_distance=None)
ATOL = 1e-6


def _shape_2d() -> np.ndarray:
    """An irregular polygon (unequal sides, one reflex corner) plus an arc: no symmetry, ~3 x 2.5 m."""
    rng = np.random.default_rng(2)
    verts = np.array([[0, 0], [3.0, 0], [3.0, 1.2], [1.8, 1.2], [1.8, 2.5], [0, 2.0]])
    pts = []
    for a, b in zip(verts, np.roll(verts, -1, axis=0), strict=True):
        n = int(np.linalg.norm(b - a) / 0.03)
        pts.append(a + (b - a) * np.sort(rng.uniform(0, 1, n))[:, None])
    t = np.sort(rng.uniform(0.3, 2.0, 60))
    pts.append(np.column_stack([1.0 + 0.5 * np.cos(t), 0.6 + 0.4 * np.sin(t)]))
    return np.vstack(pts)


def _shape_3d() -> np.ndarray:
    """A box corner: floor 2.5 x 1.6, walls of different heights, randomly sampled; no symmetry."""
    rng = np.random.default_rng(3)
    n = 500
    floor = np.column_stack([rng.uniform(0, 2.5, n), rng.uniform(0, 1.6, n), np.zeros(n)])
    wall_x = np.column_stack([np.zeros(n // 2), rng.uniform(0, 1.6, n // 2), rng.uniform(0, 1.2, n // 2)])
    wall_y = np.column_stack([rng.uniform(0, 2.5, n // 2), np.zeros(n // 2), rng.uniform(0, 0.8, n // 2)])
    return np.vstack([floor, wall_x, wall_y]) + [0.3, 0.2, 0.1]


SHAPE_2D = _shape_2d()
SHAPE_3D = _shape_3d()


@st.composite
def se2(draw):
    th = draw(st.floats(-0.3, 0.3))
    direction = draw(st.floats(-np.pi, np.pi))
    norm = draw(st.floats(0.0, 0.3))
    return lie.from_xytheta(norm * np.cos(direction), norm * np.sin(direction), th)


@st.composite
def se3(draw):
    v = np.array([draw(st.floats(-1.0, 1.0)) for _ in range(3)])
    axis = np.array([draw(st.floats(-1.0, 1.0)) for _ in range(3)])
    angle = draw(st.floats(-0.3, 0.3))
    norm = draw(st.floats(0.0, 0.3))
    t = norm * v / np.linalg.norm(v) if np.linalg.norm(v) > 1e-3 else np.zeros(3)
    w = angle * axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 1e-3 else np.zeros(3)
    T = lie.exp(np.concatenate([np.zeros(3), w]))
    T[:3, 3] = t  # translation of the matrix itself bounded by 0.3 m
    return T


def _corner_se3(t, w) -> np.ndarray:
    T = lie.exp(np.concatenate([np.zeros(3), w]))
    T[:3, 3] = t
    return T


def _check_recovery(T_true, shape, variant):
    source = lie.transform_points(lie.inverse(T_true), shape)  # so that T_target_source = T_true
    res = align(source, shape, variant=variant, **TIGHT)
    err = np.abs(res.T_target_source - T_true).max()
    assert err < ATOL, f"{variant}: error {err:.3g} after {res.iterations} iterations ({res.stop_reason})"
    return res


@pytest.mark.parametrize("variant", ["point_to_point", "point_to_line"])
@SETTINGS
@given(T=se2())
@example(T=lie.from_xytheta(0.3 / np.sqrt(2), -0.3 / np.sqrt(2), 0.3))  # the corners of the allowed range
@example(T=lie.from_xytheta(-0.3, 0.0, -0.3))
def test_random_se2_is_recovered(variant, T):
    _check_recovery(T, SHAPE_2D, variant)


@pytest.mark.parametrize("variant", ["point_to_point", "point_to_plane", "gicp"])
@SETTINGS
@given(T=se3())
@example(T=_corner_se3([0.3, 0.0, 0.0], [0.0, 0.0, 0.3]))  # the corners of the allowed range
@example(T=_corner_se3(0.3 * np.array([-1.0, 1.0, 1.0]) / np.sqrt(3), 0.3 * np.array([1.0, -1.0, 1.0]) / np.sqrt(3)))
def test_random_se3_is_recovered(variant, T):
    _check_recovery(T, SHAPE_3D, variant)


@pytest.mark.parametrize(
    ("variant", "dim"),
    [("point_to_point", 2), ("point_to_line", 2), ("point_to_point", 3), ("point_to_plane", 3), ("gicp", 3)],
)
@settings(max_examples=8, deadline=None, derandomize=True, database=None)
@given(data=st.data())
def test_swapping_source_and_target_inverts_the_transform(variant, dim, data):
    T = data.draw(se2() if dim == 2 else se3())
    shape = SHAPE_2D if dim == 2 else SHAPE_3D
    source = lie.transform_points(lie.inverse(T), shape)
    forward = align(source, shape, variant=variant, **TIGHT).T_target_source
    backward = align(shape, source, variant=variant, **TIGHT).T_target_source
    np.testing.assert_allclose(forward @ backward, np.eye(dim + 1), rtol=0, atol=ATOL)
    np.testing.assert_allclose(backward, lie.inverse(T), rtol=0, atol=ATOL)


def _noisy_pair(dim: int, seed: int, T: np.ndarray):
    """Independently sampled, noisy source and target of the same shape (the cost never reaches 0)."""
    rng = np.random.default_rng(seed)
    shape = SHAPE_2D if dim == 2 else SHAPE_3D
    tgt = shape[rng.permutation(len(shape))[: int(0.8 * len(shape))]] + rng.normal(scale=0.01, size=(1, dim))
    tgt = tgt + rng.normal(scale=0.01, size=tgt.shape)
    src = shape[rng.permutation(len(shape))[: int(0.7 * len(shape))]]
    src = lie.transform_points(lie.inverse(T), src + rng.normal(scale=0.01, size=src.shape))
    return src, tgt


@pytest.mark.parametrize("dim", [2, 3])
@settings(max_examples=8, deadline=None, derandomize=True, database=None)
@given(data=st.data(), seed=st.integers(0, 10_000))
def test_point_to_point_cost_never_increases(dim, data, seed):
    """With exact nearest neighbours and the closed-form step each iteration can only lower the cost.

    Procrustes minimises the cost for fixed pairs, and re-matching to the nearest neighbour can only
    lower each pair's distance, so cost(k + 1) <= cost(k) exactly; 1e-12 relative allows round-off.
    """
    T = data.draw(se2() if dim == 2 else se3())
    src, tgt = _noisy_pair(dim, seed, T)
    res = align(src, tgt, variant="point_to_point", kernel="none", trim_ratio=1.0, max_correspondence_distance=None,
                max_iterations=60, translation_tolerance=1e-9, rotation_tolerance=1e-9, cost_tolerance=0.0)
    costs = np.array([h.cost for h in res.history])
    assert len(costs) >= 3, "the run must have iterated for the property to mean something"
    assert np.all(costs > 0.0)
    increase = np.diff(costs) / costs[:-1]
    assert np.all(increase <= 1e-12), f"cost went up by {increase.max():.3g} (relative): {costs}"


def _scattered(dim: int, seed: int) -> np.ndarray:
    """Points on a jittered 1 m grid: every point's nearest neighbour is at least ~0.8 m away."""
    rng = np.random.default_rng(seed)
    axes = [np.arange(-3.0, 4.0)] * dim
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, dim)
    return grid + rng.uniform(-0.1, 0.1, grid.shape) + 10.0  # away from the origin: centring matters


@pytest.mark.parametrize("dim", [2, 3])
@settings(max_examples=10, deadline=None, derandomize=True, database=None)
@given(data=st.data(), seed=st.integers(0, 10_000))
def test_point_to_point_one_iteration_is_exact_with_unambiguous_matches(dim, data, seed):
    """A motion much smaller than the point spacing: every nearest neighbour is the true partner, so a
    single closed-form step must land on T exactly. This pins how the loop composes the increment
    (on the left, in the target frame) and undoes its centring."""
    eps = data.draw(st.floats(0.1, 1.0))  # |theta| <= 0.01 rad, |t| <= 0.02 m: displacements < 0.1 m
    T = data.draw(se2() if dim == 2 else se3())
    xi = lie.log(T) * eps / 30.0
    T = lie.exp(xi)
    tgt = _scattered(dim, seed)
    src = lie.transform_points(lie.inverse(T), tgt)
    res = align(src, tgt, variant="point_to_point", kernel="none", trim_ratio=1.0, max_correspondence_distance=None,
                max_iterations=1)
    assert res.iterations == 1
    np.testing.assert_allclose(res.T_target_source, T, rtol=0, atol=1e-10)
