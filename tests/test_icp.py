"""The ICP loop end to end on synthetic scenes with exact answers."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import lesson_reference, room_2d

import registration as reg
from registration import lie
from registration.types import Cloud


def pose_errors(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    E = lie.inverse(T_true) @ T_est
    d = E.shape[0] - 1
    return float(np.linalg.norm(E[:d, d])), lie.rotation_angle(E)


# --------------------------------------------------------------------------- the textbook example
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lesson_example_both_variants(seed):
    """Textbook example: source = R(0.25) ref + (0.8, -0.4) + N(0, 0.01^2); the lesson_2d preset."""
    ref = lesson_reference()
    T_gt = lie.from_xytheta(0.8, -0.4, 0.25)  # maps reference points to source points
    rng = np.random.default_rng(seed)
    src = lie.transform_points(T_gt, ref) + rng.normal(0.0, 0.01, ref.shape)
    T_true = lie.inverse(T_gt)  # T_target_source with target = reference
    its = {}
    for variant in ("point_to_point", "point_to_line"):
        r = reg.align(src, ref, variant=variant, config="lesson_2d")
        et, er = pose_errors(r.T_target_source, T_true)
        assert er < 2e-3, (variant, er)
        assert et < 5e-3, (variant, et)
        assert r.converged
        its[variant] = r.iterations
    assert its["point_to_line"] < its["point_to_point"]


# --------------------------------------------------------------------------- result contents
def test_result_is_frozen_and_complete():
    ref = room_2d()
    T = lie.from_xytheta(0.1, -0.05, 0.03)
    r = reg.align(lie.transform_points(lie.inverse(T), ref), ref, variant="point_to_line")
    assert r.T_target_source.shape == (3, 3)
    with pytest.raises(ValueError):
        r.T_target_source[0, 0] = 2.0  # read-only array
    with pytest.raises(AttributeError):
        r.converged = False  # frozen dataclass
    assert r.hessian.shape == (3, 3) and r.covariance.shape == (3, 3)
    assert np.all(np.diff(r.eigenvalues) >= 0)
    assert r.iterations == len(r.history)
    assert 0.99 <= r.fitness <= 1.0
    assert r.n_inliers >= 0.99 * r.n_source  # trim_ratio auto may drop a corner's pairs
    assert r.quality.passed and r.ok
    assert r.scene is not None and r.scene.setting("max_correspondence_distance").value > 0
    d = r.to_dict()
    assert d["stop_reason"] == r.stop_reason and len(d["history"]) == r.iterations
    et, er = pose_errors(r.T_target_source, T)
    # not exact: near the corners the PCA normals straddle two walls (a few micrometres of bias)
    assert et < 2e-5 and er < 1e-5


def test_dropped_invalid_points_are_counted():
    ref = room_2d()
    src = ref.copy()
    src[:5] = np.nan
    src[5:8] = 0.0
    src[8] = np.inf
    r = reg.align(src, ref, variant="point_to_line")
    assert r.n_dropped_source == 9
    assert r.n_source == len(ref) - 9


# --------------------------------------------------------------------------- degeneracy
def _wall(n=400, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    x = np.linspace(-5.0, 5.0, n)
    return np.column_stack([x, np.full(n, 2.0) + rng.normal(0.0, noise, n)])


def test_single_wall_is_degenerate_along_the_wall():
    wall = _wall()
    T_true = lie.from_xytheta(0.0, 0.1, 0.01)
    src = lie.transform_points(lie.inverse(T_true), wall)
    r = reg.align(src, wall, variant="point_to_line", kernel="none")
    assert r.is_degenerate
    assert r.degenerate_directions.shape[0] == 1
    # the weak twist is translation along x (the wall's direction)
    v = r.degenerate_directions[0]
    assert abs(v[0]) > 0.999
    # the covariance is largest along the wall
    assert np.argmax(np.diag(r.covariance)) == 0
    evals, evecs = np.linalg.eigh(r.covariance)
    assert abs(evecs[0, -1]) > 0.999
    assert not r.quality.passed
    assert any("degenerate" in s for s in r.quality.reasons)


def test_tikhonov_keeps_the_along_wall_step_at_the_prior():
    """Noisy wall: the along-wall direction is only constrained by noise; Tikhonov keeps it at init."""
    target = _wall(noise=0.005, seed=1)
    source_world = _wall(noise=0.005, seed=2)
    T_true = lie.from_xytheta(0.0, 0.1, 0.02)
    src = lie.transform_points(lie.inverse(T_true), source_world)
    init = lie.from_xytheta(0.3, 0.0, 0.0)  # wrong along the wall by 0.3 m
    r = reg.align(src, target, variant="point_to_line", init=init, tikhonov=5.0, kernel="none")
    # how far the wall slid: the along-wall translation of the motion from init, expressed about
    # the target's centroid (the rotation centre of Result.hessian), since a rotation about the
    # far-away origin would also move T's x entry
    c = np.eye(3)
    c[:2, 2] = target.mean(axis=0)
    motion = lie.inverse(c) @ r.T_target_source @ lie.inverse(init) @ c
    x_change = abs(motion[0, 2])
    assert x_change < 2e-3, x_change
    # the constrained directions are still recovered
    assert abs(r.T_target_source[1, 2] - T_true[1, 2]) < 0.01
    assert abs(np.arctan2(r.T_target_source[1, 0], r.T_target_source[0, 0]) - 0.02) < 2e-3
    assert r.is_degenerate


def test_room_is_not_degenerate():
    ref = room_2d()
    r = reg.align(ref, ref, variant="point_to_line")
    assert not r.is_degenerate
    assert np.isfinite(r.condition_number) and r.condition_number < 100


# --------------------------------------------------------------------------- outliers, partial overlap
def _outlier_scene(seed=0):
    rng = np.random.default_rng(seed)
    target = room_2d(0.02)
    T_true = lie.from_xytheta(0.25, -0.2, 0.12)
    # partial overlap: the source sees only 70 % of the outline (a contiguous part)
    n = len(target)
    seen = target[: int(0.7 * n)] + rng.normal(0.0, 0.005, (int(0.7 * n), 2))
    n_out = int(0.3 / 0.7 * len(seen))  # 30 % of the source points are outliers
    outliers = rng.uniform([-1.0, -1.0], [7.0, 6.0], (n_out, 2))
    src_world = np.vstack([seen, outliers])
    return lie.transform_points(lie.inverse(T_true), src_world), target, T_true


def test_outliers_and_partial_overlap_trimmed_and_robust_succeed_plain_fails():
    src, tgt, T_true = _outlier_scene()
    plain = reg.align(src, tgt, variant="point_to_point", kernel="none", trim_ratio=1.0,
                      max_correspondence_distance=None)
    et, er = pose_errors(plain.T_target_source, T_true)
    assert et > 0.05 or er > np.deg2rad(1.0), (et, er)  # plain point-to-point is pulled off
    for kw in (
        dict(variant="point_to_point", trim_ratio=0.6, kernel="none", max_correspondence_distance=None),
        dict(variant="point_to_point", kernel="welsch", max_correspondence_distance=1.0),
        dict(variant="point_to_line", kernel="cauchy", trim_ratio=0.8),
        dict(config="trimmed_partial_overlap"),
    ):
        r = reg.align(src, tgt, **kw)
        et, er = pose_errors(r.T_target_source, T_true)
        assert et < 0.01 and er < np.deg2rad(0.3), (kw, et, np.degrees(er))


# --------------------------------------------------------------------------- correspondences, pyramid
def _ordered_scan(points: np.ndarray, n_beams: int = 720, fov=np.deg2rad(360.0)):
    """Ray-cast-free 'scan': bin the points by bearing and keep the nearest in each beam."""
    ang = np.arctan2(points[:, 1], points[:, 0])
    inc = fov / n_beams
    beam = np.floor((ang + np.pi) / inc).astype(int) % n_beams
    rng_ = np.linalg.norm(points, axis=1)
    order = np.lexsort((rng_, beam))
    beam_s = beam[order]
    first = np.r_[True, beam_s[1:] != beam_s[:-1]]
    idx = order[first]
    b = beam[idx]
    rr = rng_[idx]
    a = -np.pi + (b + 0.5) * inc
    pts = np.column_stack([rr * np.cos(a), rr * np.sin(a)])
    return Cloud(pts, ordered=True, beam_index=b, angle_min=-np.pi + 0.5 * inc, angle_increment=inc)


def test_projective_matches_kdtree_on_an_ordered_scan():
    room = room_2d(0.005) - [2.0, 2.0]  # sensor inside the room
    tgt = _ordered_scan(room)
    T_true = lie.from_xytheta(0.05, 0.03, 0.02)
    src = _ordered_scan(lie.transform_points(lie.inverse(T_true), room))
    rk = reg.align(src, tgt, variant="point_to_line", correspondence="kdtree")
    rp = reg.align(src, tgt, variant="point_to_line", correspondence="projective", projective_window=6)
    for r in (rk, rp):
        et, er = pose_errors(r.T_target_source, T_true)
        assert et < 0.02 and er < np.deg2rad(0.5), (et, er)


def test_coarse_to_fine_widens_the_basin():
    ref = room_2d(0.02)
    T_true = lie.from_xytheta(1.0, 0.8, 0.6)
    src = lie.transform_points(lie.inverse(T_true), ref)
    single = reg.align(src, ref, variant="point_to_line", max_correspondence_distance=0.3)
    et, er = pose_errors(single.T_target_source, T_true)
    assert et > 0.1 or er > 0.05  # the single level with a tight gate fails from this far
    assert not single.quality.passed  # and the quality gates notice
    multi = reg.align(src, ref, config="scan2d_coarse_to_fine", max_correspondence_distance=0.3)
    et, er = pose_errors(multi.T_target_source, T_true)
    assert et < 1e-3 and er < 1e-4, (et, er)
    assert {h.level for h in multi.history} == {0, 1, 2}


def test_mutual_and_normal_gates_run_and_recover():
    ref = room_2d()
    T_true = lie.from_xytheta(0.05, 0.02, 0.03)
    src = lie.transform_points(lie.inverse(T_true), ref)
    r = reg.align(src, ref, variant="point_to_line", mutual=True, normal_gate_deg=30.0)
    et, er = pose_errors(r.T_target_source, T_true)
    assert et < 1e-4 and er < 1e-5
    assert r.n_inliers > 0.5 * len(ref)


def test_utm_offset_registers_to_millimetres():
    ref = room_2d() + [4.5e5, 5.2e6]  # UTM-like coordinates
    T_true = lie.from_xytheta(0.2, -0.1, 0.05)
    # the source is georeferenced too: its frame's origin is also ~5e6 m away from its points
    src = lie.transform_points(lie.inverse(T_true), ref)
    # an initial guess off by (5 cm, -5 cm, 0.01 rad) about the scene's centre, not the far origin
    c = np.eye(3)
    c[:2, 2] = ref.mean(axis=0)
    init = c @ lie.exp([0.05, -0.05, 0.01]) @ lie.inverse(c) @ T_true
    r = reg.align(src, ref, variant="point_to_line", init=init)
    et, er = pose_errors(r.T_target_source, T_true)
    assert et < 1e-3 and er < 1e-6, (et, er)


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "src, msg",
    [
        (np.zeros((0, 2)), "source is empty"),
        (np.full((10, 2), np.nan), "valid points"),
        (np.ones((5, 4)), "shape"),
        ([[1.0, "a"]], "array of numbers"),
    ],
)
def test_bad_source_gives_a_clear_error(src, msg):
    with pytest.raises(reg.RegistrationError, match=msg):
        reg.align(src, room_2d())


def test_dimension_mismatch_and_wrong_variant():
    with pytest.raises(reg.RegistrationError, match="2D but target is 3D"):
        reg.align(room_2d(), np.random.default_rng(0).normal(size=(50, 3)))
    with pytest.raises(reg.RegistrationError, match="point_to_line is for 2D"):
        pts = np.random.default_rng(0).normal(size=(50, 3))
        reg.align(pts, pts, variant="point_to_line")


def test_non_rigid_init_is_rejected():
    with pytest.raises(reg.RegistrationError, match="rigid"):
        reg.align(room_2d(), room_2d(), init=np.diag([2.0, 1.0, 1.0]))


def test_too_few_correspondences_is_reported_not_raised():
    ref = room_2d()
    far = ref + [100.0, 0.0]
    r = reg.align(far, ref, variant="point_to_line")
    assert not r.converged
    assert r.stop_reason == "too_few_correspondences"
    assert not r.quality.passed


# --------------------------------------------------------------------------- diagnose: the report of any pose
def test_diagnose_reports_what_register_reports_at_its_pose():
    """``diagnose`` at a registration's final pose gives that registration's figures (one fresh search)."""
    tgt = room_2d(0.03) + [1.0, 2.0]
    src = lie.transform_points(lie.inverse(lie.from_xytheta(0.12, -0.08, np.radians(3.0))), tgt[::2])
    res = reg.align(src, tgt, variant="point_to_line")
    d = reg.diagnose(src, tgt, res.T_target_source, variant="point_to_line")
    assert isinstance(d, reg.Diagnostics) and not isinstance(d, reg.Result)
    np.testing.assert_array_equal(d.T_target_source, res.T_target_source)
    assert abs(d.n_inliers - res.n_inliers) <= 0.01 * res.n_inliers
    np.testing.assert_allclose(d.hessian, res.hessian, rtol=1e-2, atol=1e-6 * np.abs(res.hessian).max())
    assert d.quality.passed and d.linearization_point == pytest.approx(res.linearization_point)
    assert set(d.to_dict()) < set(res.to_dict())


def test_diagnose_judges_a_wrong_pose_and_refuses_a_non_rigid_one():
    tgt = room_2d(0.03)
    good = reg.diagnose(tgt, tgt, np.eye(3), variant="point_to_line")
    bad = reg.diagnose(tgt, tgt, lie.from_xytheta(0.4, 0.0, 0.2), variant="point_to_line")
    assert good.fitness == pytest.approx(1.0) and good.inlier_rmse < 1e-9
    assert bad.fitness < good.fitness and bad.inlier_rmse > 0.01
    jump = reg.diagnose(tgt, tgt, lie.from_xytheta(0.4, 0.0, 0.2), variant="point_to_line", init=np.eye(3),
                        quality={"max_translation": 0.1})
    assert not jump.quality.passed and any("jump" in r for r in jump.quality.reasons)
    with pytest.raises(reg.RegistrationError, match="T must be a rigid 3x3 transform"):
        reg.diagnose(tgt, tgt, np.diag([2.0, 1.0, 1.0]))
