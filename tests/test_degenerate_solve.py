"""The degeneracy-aware solve (solution remapping) on scenes that do not constrain every direction.

Targets (issue 11): no step along the degenerate directions (the pose there within 1 mm of the
initial guess), the constrained directions within 1 mm / 0.05 deg of the truth, the degenerate
directions flagged, and a covariance that is finite everywhere and at least 100x larger along the
degenerate directions than along the constrained ones; on the default settings of each variant
(point-to-point reads the degeneracy from the point-to-plane Hessian of its pairs: its own cannot
see it, its translation block being sum(w) I).
"""

from __future__ import annotations

import numpy as np
import pytest

import registration as reg
from registration import lie
from registration.simulate import degenerate_offset, degenerate_scene
from registration.solvers import Truncation, solve_increment

CASES = [  # scene, points, variant, degenerate translation axes, degenerate rotation axes, tolerance (m, deg)
    ("corridor", 800, "point_to_line", [0], [], (1e-3, 0.05)),
    ("corridor", 800, "gicp", [0], [], (1e-3, 0.05)),
    ("corridor", 800, "point_to_point", [0], [], (1e-3, 0.05)),
    ("tunnel", 20000, "point_to_plane", [0], [], (1e-3, 0.05)),
    ("tunnel", 20000, "gicp", [0], [], (1e-3, 0.05)),
    # point-to-point pairs nearest samples 0.2 m apart on the tunnel's walls: its constrained
    # directions carry that sampling bias (its covariance says so: sigma_roll ~ 0.07 deg)
    ("tunnel", 20000, "point_to_point", [0], [], (3e-3, 0.15)),
    ("floor", 4000, "point_to_plane", [0, 1], [2], (1e-3, 0.05)),
    ("floor", 4000, "gicp", [0, 1], [2], (1e-3, 0.05)),
    ("floor", 4000, "point_to_point", [0, 1], [2], (1e-3, 0.05)),
]


@pytest.mark.parametrize(("kind", "n", "variant", "deg_t", "deg_r", "tol"), CASES)
@pytest.mark.parametrize("seed", [0, 1])
def test_no_step_along_degenerate_directions(kind, n, variant, deg_t, deg_r, tol, seed):
    """One level at full resolution with the gate these targets were set with (1 m in 3D, 0.5 m in
    2D) and no trimming: the solve's guarantee is per level (an auto pyramid's coarse voxels see a
    tunnel's open ends: test_auto_pyramid_on_a_tunnel_is_flagged)."""
    src, tgt, T = degenerate_scene(kind, n=n, seed=seed)
    d = src.shape[1]
    init = degenerate_offset(kind) @ T
    res = reg.align(src, tgt, variant=variant, init=init, voxel_size=None, trim_ratio=1.0,
                    max_correspondence_distance=1.0 if d == 3 else 0.5)
    assert res.converged, res.stop_reason
    # the first step is bounded by the scene (it was 1.6e25 m on a corridor with the unguarded 3x3 solve;
    # an auto pyramid's first level may take steps of a fraction of the scene's size)
    assert res.history[0].step_translation < 1.0
    # motion from the initial guess and error from the truth, as left twists in the target frame
    moved = lie.log(res.T_target_source @ lie.inverse(init))
    err = lie.log(res.T_target_source @ lie.inverse(T))
    k = lie.dof(d)
    deg = [*deg_t, *(d + (0 if d == 2 else a) for a in deg_r)]
    con = [i for i in range(k) if i not in deg]
    # the rotations of the left twist are about the target origin: compare the translation along the
    # degenerate axes on the points' own scale (these scenes are centred at the origin)
    assert np.all(np.abs(moved[deg_t]) < 1e-3), moved
    if deg_r:
        assert np.all(np.abs(np.degrees(moved[[d + a for a in deg_r]])) < 0.05), moved
    con_t = [i for i in con if i < d]
    con_r = [i for i in con if i >= d]
    assert np.all(np.abs(err[con_t]) < tol[0]), err
    assert np.all(np.abs(np.degrees(err[con_r])) < tol[1]), err
    # flagged, and the covariance says so: finite, and >= 100x larger along the degenerate axes
    assert res.degenerate_directions.shape[0] == len(deg)
    assert not res.quality.passed and any("degenerate" in r for r in res.quality.reasons)
    cov = res.covariance
    assert np.all(np.isfinite(cov))
    var = np.diag(cov)
    assert var[deg_t].min() >= 100.0 * var[con_t].max(), var
    for i in deg_r:
        # a rotation's variance in (m of arc)^2 at its lever arm, to compare with translations
        L = res.rotation_scale[0 if d == 2 else i]
        assert var[d + (0 if d == 2 else i)] * L**2 >= 100.0 * var[con_t].max(), var


@pytest.mark.parametrize("seed", [0, 1])
def test_auto_pyramid_on_a_tunnel_is_flagged(seed):
    """With the scene-derived pyramid its coarse voxels see the tunnel's open ends and may move the
    pose along its axis (the remap across levels, ``backends.base._remapped_start``, takes that back
    when the finest level's weak test fires); either way the verdict says degenerate, the other
    directions are right, and the covariance is largest along the axis."""
    src, tgt, T = degenerate_scene("tunnel", n=20000, seed=seed)
    init = degenerate_offset("tunnel") @ T
    res = reg.align(src, tgt, variant="point_to_plane", init=init)
    err = lie.log(res.T_target_source @ lie.inverse(T))
    assert np.all(np.abs(err[1:3]) < 1e-3) and np.all(np.degrees(np.abs(err[3:])) < 0.05), err
    assert res.degenerate_directions.shape[0] == 1 and abs(res.degenerate_directions[0, 0]) > 0.99
    assert not res.quality.passed and any("degenerate" in r for r in res.quality.reasons)
    assert np.argmax(np.diag(res.covariance)[:3]) == 0


def test_remapping_can_be_switched_off():
    """``remap_degenerate=False`` takes the plain (minimum-norm) step: the pose drifts along the corridor."""
    src, tgt, T = degenerate_scene("corridor", n=800, seed=0)
    init = degenerate_offset("corridor") @ T
    on = reg.align(src, tgt, variant="point_to_line", init=init)
    off = reg.align(src, tgt, variant="point_to_line", init=init, remap_degenerate=False)
    moved_on = abs(lie.log(on.T_target_source @ lie.inverse(init))[0])
    moved_off = abs(lie.log(off.T_target_source @ lie.inverse(init))[0])
    assert moved_on < 1e-3 < 0.01 < moved_off


def test_a_strong_prior_fills_the_degenerate_direction():
    """A prior pose with real information along the corridor pulls the pose there: the remapping
    truncates what the data *and* the prior leave unconstrained, not what the data alone do."""
    src, tgt, T = degenerate_scene("corridor", n=800, seed=0)
    init = degenerate_offset("corridor") @ T
    info = np.diag([1e4, 0.0, 0.0])  # 1 cm standard deviation along x at the true pose
    res = reg.align(src, tgt, variant="point_to_line", init=init, prior_pose=T, prior_information=info)
    assert abs(lie.log(res.T_target_source @ lie.inverse(T))[0]) < 0.01


def test_truncated_solve_is_the_restricted_least_squares():
    """Exact case: H with one zero-curvature direction; the step solves the rest exactly, none there."""
    rng = np.random.default_rng(0)
    for k in (3, 6):
        A = rng.normal(size=(50, k))
        A[:, 0] = 0.0  # x is unobservable
        H = A.T @ A
        xi_true = rng.normal(size=k) * 0.01
        xi_true[0] = 0.0
        g = -H @ xi_true
        g[0] = 0.0
        L = np.ones(1 if k == 3 else 3)
        dT = solve_increment(H, g, None, Truncation(1e-2, L))
        xi = lie.log(dT)
        np.testing.assert_allclose(xi, xi_true, atol=1e-12)


def test_well_conditioned_systems_are_solved_exactly():
    """Without weak directions the truncation changes nothing (2D fast path and eigen path alike)."""
    rng = np.random.default_rng(1)
    for k in (3, 6):
        A = rng.normal(size=(50, k))
        H = A.T @ A
        g = rng.normal(size=k)
        xi = lie.log(solve_increment(H, g, None, Truncation(1e-2, np.ones(1 if k == 3 else 3))))
        np.testing.assert_allclose(xi, -np.linalg.solve(H, g), rtol=1e-9, atol=1e-12)


def test_exact_corridor_takes_no_huge_first_step():
    """Noise-free walls: the normals are exactly (0, +-1) and H is singular to rounding along x. The
    unguarded 3x3 solve took a first step of 5e11 m there (then "too few correspondences", an
    all-infinite covariance); the remapped solve takes none along x and converges."""
    rng = np.random.default_rng(0)

    def walls(n):
        return np.column_stack([rng.uniform(-20, 20, n), np.where(rng.random(n) < 0.5, -1.5, 1.5)])

    tgt, src_w = walls(800), walls(800)
    T = lie.exp_se2([0.4, 0.1, np.radians(1.0)])
    Ti = lie.inverse(T)
    src = src_w @ Ti[:2, :2].T + Ti[:2, 2]
    P = np.eye(3)
    P[0, 2] = 0.3
    res = reg.align(src, tgt, variant="point_to_line", init=P @ T)
    assert res.converged
    assert res.history[0].step_translation < 1e-3
    assert abs(lie.log(res.T_target_source @ lie.inverse(P @ T))[0]) < 1e-6
    assert np.all(np.isfinite(res.covariance))
    assert res.is_degenerate and not res.quality.passed
