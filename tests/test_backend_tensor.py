"""The Open3D tensor backend (``multi_scale_icp``): real lidar, exact answers, agreement with the
legacy backend and our loop, degeneracy, and the options it refuses."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
import test_backends
from test_3d import perturbations
from test_backends import TIGHT, assert_complete, assert_in_plane_degenerate, pose_errors, room_corner

import registration as reg
from registration import lie
from registration.backends import BACKENDS
from registration.backends import open3d_tensor_backend as tensor
from registration.config import resolve_config
from registration.correspondences.kdtree import KDTreeMatcher
from registration.icp.loop import ICP
from registration.icp.multiscale import Level
from registration.types import Cloud, RegistrationError

# the same fixtures as the other backends' tests (pytest finds fixtures among a module's globals)
corner, plane, lidar = test_backends.corner, test_backends.plane, test_backends.lidar

PYRAMID = [1.0, 0.5, 0.25]
# a fixed Huber scale near our loop's final MAD scale on this pair (0.062 m), see test_once_estimated_scale
FIXED = {"variant": "point_to_plane", "kernel": "huber", "kernel_scale": 0.05}




def _errors_from_guesses(lidar, voxel, **kw):
    src, tgt, T = lidar
    icp = ICP(resolve_config(backend="open3d_tensor", voxel_size=voxel, **kw))
    src, tgt = Cloud(src), Cloud(tgt)
    out = []
    for xi in perturbations():
        r = icp.register(src, tgt, init=T @ lie.exp(xi))
        et, er = pose_errors(r.T_target_source, T)
        out.append((et, np.degrees(er), r))
    return out


# --------------------------------------------------------------------------- real lidar
@pytest.mark.slow
def test_lidar_pair_from_perturbed_guesses(lidar):
    """12 guesses up to 0.5 m / 10 deg off, pyramid 1.0 / 0.5 / 0.25 m: all within 5 cm and 0.5 deg."""
    for et, er, r in _errors_from_guesses(lidar, PYRAMID, **FIXED):
        assert et < 0.05 and er < 0.5, (et, er)
        assert r.converged and r.stop_reason == "cost_change" and r.quality.passed
        assert {h.level for h in r.history} == {0, 1, 2}


@pytest.mark.slow
def test_single_level_is_not_enough(lidar):
    """The same guesses at 0.25 m only: 7 of 12 end in a local optimum ~0.9 deg off (measured), so the
    pyramid is what makes the test above pass; the successes are as accurate."""
    res = _errors_from_guesses(lidar, 0.25, **FIXED)
    ok = [et < 0.05 and er < 0.5 for et, er, _ in res]
    assert not all(ok)
    assert all(er < 0.25 for (_, er, _), good in zip(res, ok, strict=True) if good)


@pytest.mark.slow
def test_once_estimated_scale_is_capped_at_a_fifth_of_the_voxel(lidar, monkeypatch):
    """kernel_scale=None: Open3D keeps one kernel for the pyramid, so the MAD scale is estimated once at
    the initial pose (0.18-0.59 m here, measuring the initial error) and capped at finest voxel / 5.
    Uncapped, 5 of these 12 end ~1 deg off (the least-squares optimum); capped, all 12 within bounds."""
    res = _errors_from_guesses(lidar, PYRAMID, variant="point_to_plane")  # the default: Huber, MAD scale
    assert all(et < 0.05 and er < 0.5 and r.converged for et, er, r in res), [(et, er) for et, er, _ in res]
    assert {r.history[0].kernel_scale for _, _, r in res} == {0.05}
    # the once-estimated MAD scales before the cap, one per initial pose
    seen = []
    real = tensor.initial_scale

    def spy(*a, **k):
        seen.append(real(*a, **k))
        return seen[-1]

    monkeypatch.setattr(tensor, "initial_scale", spy)
    _errors_from_guesses(lidar, PYRAMID, variant="point_to_plane")
    assert len(seen) == 12 and min(seen) > 0.1


def test_lidar_swap_gives_the_inverse(lidar):
    src, tgt, T = lidar
    kw = dict(backend="open3d_tensor", voxel_size=PYRAMID, **FIXED)
    fwd = reg.align(src, tgt, **kw)
    bwd = reg.align(tgt, src, **kw)
    et, er = pose_errors(fwd.T_target_source, T)
    assert et < 0.05 and np.degrees(er) < 0.5, (et, np.degrees(er))
    et, er = pose_errors(bwd.T_target_source, lie.inverse(T))
    assert et < 0.05 and np.degrees(er) < 0.5, (et, np.degrees(er))
    et, er = pose_errors(fwd.T_target_source @ bwd.T_target_source, np.eye(4))
    assert et < 0.02 and np.degrees(er) < 0.2, (et, np.degrees(er))


@pytest.mark.parametrize("guess", [0, 1])
def test_lidar_same_pose_as_legacy_open3d_and_ours(lidar, guess):
    """Same clouds, normals and gate, no kernel, one level: the three run Gauss-Newton on the same
    point-to-plane cost with the same nearest neighbours, whose fixed point they reach to rounding
    (both Open3D criteria stop only once the step is at rounding level here). Measured: <= 2e-14 m
    and rad apart; 1e-9 leaves room for other summation orders (thread counts)."""
    src, tgt, T = lidar
    init = np.eye(4) if guess == 0 else T @ lie.exp(perturbations()[1])
    kw = dict(variant="point_to_plane", voxel_size=0.25, kernel="none", init=init, max_iterations=200, **TIGHT)
    poses = {b: reg.align(src, tgt, backend=b, **kw).T_target_source for b in ("open3d_tensor", "open3d", "native")}
    for other in ("open3d", "native"):
        et, er = pose_errors(poses["open3d_tensor"], poses[other])
        assert et < 1e-9 and er < 1e-9, (other, et, er)


# --------------------------------------------------------------------------- exact answers
@pytest.mark.parametrize("voxel", [None, 0.05])
@pytest.mark.parametrize("variant", ["point_to_point", "point_to_plane"])
def test_recovers_known_pose(corner, variant, voxel):
    src, tgt, T = corner
    kw = {"kernel": "none", "trim_ratio": 1.0, "max_iterations": 200} if variant == "point_to_point" else {}
    r = reg.align(src, tgt, variant=variant, backend="open3d_tensor", voxel_size=voxel, **kw)
    et, er = pose_errors(r.T_target_source, T)
    assert et < 1e-3 and np.degrees(er) < 0.05, (et, np.degrees(er))
    assert r.backend == "open3d_tensor" and r.variant == variant
    assert r.converged and r.stop_reason == "cost_change"
    assert r.iterations == len(r.history) > 0
    assert_complete(r)


@pytest.mark.slow
@pytest.mark.parametrize("kernel", ["huber", "cauchy", "geman_mcclure", "tukey", "welsch"])
def test_kernels_are_ours(corner, kernel):
    """With a fixed scale, Open3D's tensor kernels reach our IRLS fixed point (GMLoss(c^2), and Welsch
    as GeneralizedLoss(c / sqrt 2, alpha -> -inf)). Measured <= 1.3e-6: IRLS converges linearly, and
    the two stop on different criteria. (A 0.3 m gate: the radius search at 1 m takes 3x longer.)"""
    src, tgt, _ = corner
    kw = dict(variant="point_to_plane", kernel=kernel, kernel_scale=0.002, max_iterations=100, normal_k=7,
              max_correspondence_distance=0.3, voxel_size=None, **TIGHT)
    et, er = pose_errors(reg.align(src, tgt, backend="open3d_tensor", **kw).T_target_source,
                         reg.align(src, tgt, backend="native", **kw).T_target_source)
    assert et < 1e-5 and er < 1e-5, (kernel, et, er)


def test_records(lidar):
    """Point-to-point records: Open3D's fitness and RMSE are our inlier count and cost; levels and
    steps follow the pyramid; point-to-plane records have no cost (Open3D reports point-to-point RMSE)."""
    src, tgt, _ = lidar
    r = reg.align(src, tgt, variant="point_to_point", backend="open3d_tensor", voxel_size=PYRAMID,
                  kernel="none", trim_ratio=1.0, max_iterations=200)
    h = r.history
    assert [x.level for x in h] == sorted(x.level for x in h) and {x.level for x in h} == {0, 1, 2}
    assert r.converged and h[-1].step_translation < 1e-6  # its last step is (nearly) zero, so ...
    assert h[-1].n_inliers == r.n_inliers  # ... its pairs are those of the final pose
    assert abs(h[-1].cost - r.inlier_rmse**2) < 1e-9 * r.inlier_rmse**2
    assert all(x.kernel_scale is None and np.isfinite(x.step_translation + x.step_rotation) for x in h)
    p = reg.align(src, tgt, variant="point_to_plane", backend="open3d_tensor", voxel_size=0.25, kernel="huber",
                  kernel_scale=0.05)
    assert p.history and all(np.isnan(x.cost) and x.kernel_scale == 0.05 for x in p.history)


# --------------------------------------------------------------------------- what the loop is handed
def _run(src, tgt, levels, T0, **overrides):
    """The tensor backend's run on our prepared pair with the given levels, and that pyramid."""
    icp = ICP(resolve_config(variant="point_to_plane", backend="open3d_tensor", **overrides))
    pair = icp.prepare(Cloud(src), Cloud(tgt))
    pyramid = pair.pyramid.with_levels(levels)
    return BACKENDS.get("open3d_tensor").run(pyramid, T0, icp.context(pair)), pyramid


def test_pairs_are_ours_at_the_final_pose(corner):
    """Open3D's finest scale is our finest level point for point: its pairs are our nearest neighbours."""
    src, tgt, _ = corner
    levels = [Level(1, 0.1, 1.0, 30), Level(1, 0.05, 0.5, 30)]
    out, pyramid = _run(src, tgt, levels, np.eye(4), kernel="none", voxel_size=0.05)
    s_l, t_l = pyramid.finest().source, pyramid.finest().target
    sel, tidx = out.pairs
    _, idx = KDTreeMatcher(t_l.points, None).match(lie.transform_points(out.T, s_l.points), 0.5)
    assert np.array_equal(sel, np.flatnonzero(idx >= 0)) and np.array_equal(tidx, idx[sel])


def test_no_correspondences_gives_back_the_input_pose(corner):
    """Open3D returns the identity when nothing is within the gate; we return the pose and say why."""
    src, tgt, _ = corner
    T0 = np.eye(4)
    T0[:3, 3] = [50.0, 0.0, 0.0]
    out, _ = _run(src, tgt, [Level(1, None, 0.5, 30)], T0, kernel="none")
    assert out.stop_reason == "too_few_correspondences" and out.pairs is None
    assert np.array_equal(out.T, T0)


def test_nan_gives_back_the_input_pose(corner, monkeypatch):
    src, tgt, _ = corner
    real = tensor._treg().multi_scale_icp

    class Poisoned:
        def __init__(self, res):
            self.res = res
            self.transformation = o3d.core.Tensor(np.full((4, 4), np.nan))

        def __getattr__(self, name):
            return getattr(self.res, name)

    monkeypatch.setattr(tensor._treg(), "multi_scale_icp", lambda *a: Poisoned(real(*a)))
    T0 = lie.exp(np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.001]))
    out, _ = _run(src, tgt, [Level(1, None, 0.5, 30)], T0, kernel="none")
    assert out.stop_reason == "backend_nan" and out.pairs is None and np.array_equal(out.T, T0)


def test_iteration_cap_is_not_convergence(corner):
    src, tgt, _ = corner
    r = reg.align(src, tgt, variant="point_to_plane", backend="open3d_tensor", max_iterations=1, voxel_size=None)
    assert not r.converged and r.stop_reason == "max_iterations" and r.iterations == 1


def test_threads_are_applied(corner):
    src, tgt, _ = corner
    reg.align(src, tgt, variant="point_to_plane", backend="open3d_tensor", threads=1, voxel_size=0.1)
    assert o3d.utility.get_max_threads() == 1
    reg.align(src, tgt, variant="point_to_plane", backend="open3d_tensor", voxel_size=0.1)
    assert o3d.utility.get_max_threads() > 0


# --------------------------------------------------------------------------- degeneracy
def test_planar_scene_is_flagged_degenerate(plane):
    """x, y and yaw are free: Open3D's exactly singular 6x6 system ends the run ("singular_system",
    not an error), and our diagnostics find the three directions."""
    src, tgt = plane
    r = reg.align(src, tgt, variant="point_to_plane", backend="open3d_tensor")
    assert r.stop_reason == "singular_system" and not r.converged
    assert_in_plane_degenerate(r)


# --------------------------------------------------------------------------- unsupported options
@pytest.mark.parametrize(
    ("variant", "overrides", "message"),
    [
        ("gicp", {}, "variant='gicp'"),
        ("point_to_point", {"kernel": "huber", "trim_ratio": 1.0}, "kernel='huber'"),
        ("point_to_plane", {"trim_ratio": 0.9}, "trim_ratio"),
        ("point_to_plane", {"mutual": True}, "mutual"),
        ("point_to_plane", {"normal_gate_deg": 30.0}, "normal_gate_deg"),
        ("point_to_plane", {"tikhonov": 1e-3}, "tikhonov"),
        ("point_to_plane", {"correspondence": "projective"}, "correspondence"),
        ("point_to_plane", {"pyramid": [{"stride": 2}]}, "stride"),
        ("point_to_plane", {"voxel_size": 0.05, "pyramid": [{"max_iterations": 5}]}, "strictly decreasing"),
        ("point_to_plane", {"voxel_size": [0.1, 0.1]}, "strictly decreasing"),
    ],
)
def test_unsupported_options_raise(corner, variant, overrides, message):
    src, tgt, _ = corner
    with pytest.raises(RegistrationError, match=message) as info:
        reg.align(src[:500], tgt[:500], variant=variant, backend="open3d_tensor", **overrides)
    assert "open3d_tensor" in str(info.value)


def test_2d_clouds_are_refused():
    pts = room_corner(300)[:, :2]
    with pytest.raises(RegistrationError, match="3D clouds only"):
        reg.align(pts, pts, variant="point_to_point", backend="open3d_tensor", kernel="none", trim_ratio=1.0)


def test_a_radius_search_that_would_take_minutes_is_refused_up_front():
    """Dense clouds at full resolution with a wide gate: refused with the estimate and the alternatives,
    before Open3D starts (the LiDAR pair at 1 m ran 85 s); the estimate's sample stays below the limit
    for the same clouds at a tight gate."""
    import time

    from registration.types import RegistrationError

    rng = np.random.default_rng(0)
    pts = rng.uniform(0.0, 1.0, (20000, 3))  # 20k points in a unit cube: ~8k neighbours within 0.5
    t0 = time.perf_counter()
    with pytest.raises(RegistrationError, match=r"would visit ~.* neighbours per iteration.*backend='open3d'"):
        tensor._refuse_slow_search(pts, pts, 0.5)
    assert time.perf_counter() - t0 < 2.0
    tensor._refuse_slow_search(pts, pts, 0.05)  # ~6 neighbours: fine
    tensor._refuse_slow_search(pts[:100], pts[:100], 10.0)  # tiny clouds are never sampled
    with pytest.raises(RegistrationError, match="open3d_tensor"):
        reg.align(pts, pts + 0.01, backend="open3d_tensor", max_correspondence_distance=0.5)
