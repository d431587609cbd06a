"""The scene profile (registration/scene/profile.py, src/core/scene.cpp) and the distances derived
from it (registration/scene/distances.py).

* the compiled profile equals the numpy reference on real and simulated clouds of every kind;
* exact cases: a plane sampled on a grid, a circle scanned at a fixed angular step;
* the profile and every derived length scale with the cloud (a bunny at nanometres and at
  kilometres registers to the same rotation, the translation scaled);
* a single-viewpoint scan is told from a fused fragment and an object scan;
* user values win, the guess kinds set the guess uncertainty;
* the automatic trimming ratio finds a known overlap;
* the coarse-to-fine guard overrules a coarse level that throws a right start away.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import registration as reg
from registration import compiled, lie
from registration.io import load_cloud
from registration.scene import measure
from registration.scene.distances import GUESS_ROTATION_DEG, VIEWPOINT_ROTATION_DEG
from registration.scene.profile import _statistics
from registration.types import Cloud
from registration.weighting.trimming import auto_ratio

DATA = Path(__file__).resolve().parents[1] / "registration" / "resources" / "data"
LENGTHS = ("spacing", "spacing_p90", "radius", "range_median", "range_p90", "noise")
RATIOS = ("range_growth", "line_share", "self_occlusion", "angular_spacing")


def _lidar() -> np.ndarray:
    return load_cloud(DATA / "lidar-pair" / "source.ply").points


def _bunny() -> np.ndarray:
    return load_cloud(DATA / "bunny-scans" / "bun000.ply.xz").points


def _aces() -> Cloud:
    from registration.io.scans2d import read_carmen, scan_to_cloud

    return scan_to_cloud(read_carmen(DATA / "carmen-2d" / "aces.clf.bz2")[100], max_range=50.0)


@pytest.fixture(scope="module")
def fragment() -> np.ndarray:
    from registration.simulate import room_pair

    return room_pair(seed=3, kind="fragment")[1]


def _clouds(fragment) -> dict[str, Cloud]:
    rng = np.random.default_rng(5)
    return {
        "lidar": Cloud(_lidar()),
        "bunny": Cloud(_bunny()),
        "aces_beams": _aces(),
        "room_fragment": Cloud(fragment),
        "random_2d": Cloud(rng.uniform(-3, 3, (700, 2))),
    }


@pytest.mark.skipif(compiled.core() is None or not hasattr(compiled.core(), "scene_profile"),
                    reason="the compiled core (with its scene part) is not built")
@pytest.mark.parametrize("name", ["lidar", "bunny", "aces_beams", "room_fragment", "random_2d"])
def test_compiled_profile_equals_the_numpy_reference(name, fragment):
    cloud = _clouds(fragment)[name]
    prof = measure(cloud)
    ref = _statistics(cloud.points, prof.ordering == "beams", np.zeros(cloud.dim))
    fields = ("spacing", "spacing_p90", "extent", "radius", "range_median", "range_p90", "angular_spacing",
              "range_growth", "noise", "line_share", "self_occlusion", "sample")
    for f, r in zip(fields, ref, strict=True):
        # the noise's neighbourhoods: exact distance ties at the 15th neighbour (the bunny's
        # range-grid coordinates have some) go to the smallest index in the core, not in cKDTree
        rtol = 2e-3 if f == "noise" else 1e-9
        np.testing.assert_allclose(getattr(prof, f), r, rtol=rtol, atol=1e-12, err_msg=f"{name}: {f}")


def test_a_grid_and_a_scanned_circle_have_their_exact_spacing():
    h = 0.01
    g = np.arange(40) * h
    plane = np.column_stack([np.repeat(g, 40), np.tile(g, 40), np.zeros(1600)])
    p = measure(Cloud(plane + [1.0, 2.0, 0.5]))
    assert p.spacing == pytest.approx(h) and p.spacing_p90 == pytest.approx(h)
    assert p.noise == pytest.approx(0.0, abs=1e-12) and p.line_share == 0.0
    assert p.extent == pytest.approx((39 * h, 39 * h, 0.0))
    # a full-circle 2D scan of a round room of radius 3 m, one return every 0.5 deg
    step, r = math.radians(0.5), 3.0
    a = np.arange(720) * step
    scan = Cloud(r * np.column_stack([np.cos(a), np.sin(a)]), ordered=True)
    c = measure(scan)
    assert c.ordering == "beams" and c.viewpoint
    assert c.spacing == pytest.approx(2 * r * math.sin(step / 2), rel=1e-12)
    assert c.angular_spacing == pytest.approx(2 * math.sin(step / 2), rel=1e-12)
    assert c.range_median == pytest.approx(r) and c.radius == pytest.approx(r, rel=1e-3)


@pytest.mark.parametrize("k", [1e-6, 1e3])
def test_the_profile_scales_with_the_cloud(k):
    pts = _bunny()
    a, b = measure(Cloud(pts)), measure(Cloud(pts * k))
    for f in LENGTHS:
        assert getattr(b, f) == pytest.approx(k * getattr(a, f), rel=1e-6), f
    for f in RATIOS:
        assert getattr(b, f) == pytest.approx(getattr(a, f), rel=1e-6, abs=1e-9), f
    assert b.viewpoint == a.viewpoint


def test_single_viewpoint_scans_are_told_from_fused_and_object_scans(fragment):
    lidar, aces = measure(Cloud(_lidar())), measure(_aces())
    assert lidar.viewpoint and lidar.range_growth > 0.6 and lidar.line_share > 0.5  # scan rings
    assert aces.viewpoint and aces.ordering == "beams"
    # a fused fragment and an object scan not in its scanner's frame have points hidden from the origin
    for pts in (fragment, _bunny()):
        p = measure(Cloud(pts))
        assert not p.viewpoint and p.self_occlusion > 0.02 and p.growth == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("k", [1e-6, 1e3])
def test_a_bunny_at_nanometres_or_kilometres_registers_as_at_metres(k):
    """Every derived length scales with the clouds, so the registration is the same up to units."""
    src = load_cloud(DATA / "bunny-scans" / "bun045.ply.xz").points
    tgt = _bunny()
    init = lie.exp(np.r_[0.0, 0.0, 0.0, 0.0, np.radians(40.0), 0.0])  # the scans are 45 deg apart about y
    ref = reg.align(src, tgt, init=init)
    init_k = init.copy()
    init_k[:3, 3] *= k
    res = reg.align(src * k, tgt * k, init=init_k)
    assert res.converged == ref.converged and res.quality.passed == ref.quality.passed
    np.testing.assert_allclose(res.T_target_source[:3, :3], ref.T_target_source[:3, :3], atol=1e-6)
    np.testing.assert_allclose(res.T_target_source[:3, 3], k * ref.T_target_source[:3, 3],
                               atol=1e-6 * k * np.linalg.norm(ref.T_target_source[:3, 3]) + 1e-9 * k)
    for a in ref.scene.settings:
        b = res.scene.setting(a.name)
        assert b is not None, a.name
        if isinstance(a.value, float) and a.name not in ("kernel_scale_anneal",):
            assert b.value == pytest.approx(k * a.value, rel=1e-6), a.name


def test_every_length_scales_with_the_clouds():
    """The resolved settings of a registration of 1e-6-scaled clouds are the metre ones times 1e-6."""
    pts = _bunny()[::4]
    src = pts @ lie.exp(np.r_[0, 0, 0, 0.0, 0.1, 0.0])[:3, :3].T
    runs = [reg.align(src * k, pts * k, max_iterations=2) for k in (1.0, 1e-6)]
    a, b = (r.scene for r in runs)
    assert a.lever_arm > 0 and b.lever_arm == pytest.approx(1e-6 * a.lever_arm, rel=1e-6)
    assert b.guess_error == pytest.approx(1e-6 * a.guess_error, rel=1e-6)
    lengths = 0
    for s in a.settings:
        v = b.setting(s.name).value
        if isinstance(s.value, float):
            lengths += 1
            assert v == pytest.approx(1e-6 * s.value, rel=1e-6), s.name
        elif isinstance(s.value, list) and s.value and all(isinstance(x, float) for x in s.value):
            assert v == pytest.approx([1e-6 * x for x in s.value], rel=1e-6), s.name
    assert lengths >= 3  # the gate, the kernel floor, the tolerance at least


def test_user_values_win_and_are_marked_given():
    pts = _bunny()[::4]
    r = reg.align(pts, pts, max_iterations=1, voxel_size=0.004, max_correspondence_distance=0.01,
                  translation_tolerance=1e-5)
    for name, v in (("voxel_size", 0.004), ("max_correspondence_distance", 0.01), ("translation_tolerance", 1e-5)):
        s = r.scene.setting(name)
        assert s is not None and s.given and s.value == v, name
    auto = reg.align(pts, pts, max_iterations=1)
    s = auto.scene.setting("max_correspondence_distance")
    assert not s.given and s.rule  # derived, with its reason


def test_the_guess_kind_sets_the_guess_uncertainty():
    """Object scans: 30 deg by default; a robot's single-viewpoint scan: 15; the user's value wins."""
    bunny = _bunny()[::4]
    obj = reg.align(bunny, bunny, max_iterations=1).scene
    assert obj.guess_error == pytest.approx((0.1 + math.radians(GUESS_ROTATION_DEG)) * obj.lever_arm, rel=1e-9)
    lidar = _lidar()[::2]
    lid = reg.align(lidar, lidar, max_iterations=1).scene
    assert lid.guess_error == pytest.approx((0.1 + math.radians(VIEWPOINT_ROTATION_DEG)) * lid.lever_arm, rel=1e-9)
    given = reg.align(bunny, bunny, max_iterations=1, init_uncertainty=[0.01, 5.0]).scene
    assert given.guess_error == pytest.approx(0.01 + math.radians(5.0) * given.lever_arm, rel=1e-9)


def test_auto_trimming_finds_the_overlap():
    rng = np.random.default_rng(1)
    inl = np.abs(rng.normal(0.0, 0.01, 7000))
    out = rng.uniform(0.0, 0.5, 3000)
    ratio = auto_ratio(np.r_[inl, out])
    assert 0.68 <= ratio <= 0.78  # 70 % of the pairs, and the outliers that fall among them
    assert auto_ratio(inl) >= 0.95  # nothing to trim
    assert auto_ratio(inl[:5]) == 1.0


def test_the_guard_overrules_a_coarse_level_that_throws_a_right_start_away(monkeypatch):
    """A coarse level (forced here) that turns a right guess 90 deg away: the finest level starts
    from the guess again, and the result says why."""
    from registration.backends import native

    pts = _bunny()
    T = lie.exp(np.r_[0.002, -0.001, 0.0, 0.0, np.radians(3.0), 0.0])
    src = lie.transform_points(lie.inverse(T), pts)
    original = native.NativeBackend.run_level

    def flipping(self, lc, T0, ctx, first):
        out = original(self, lc, T0, ctx, first)
        if lc.index == 0:
            out.T = lie.exp(np.r_[0.0, 0.0, 0.0, 0.0, 0.0, np.pi / 2]) @ out.T
        return out

    monkeypatch.setattr(native.NativeBackend, "run_level", flipping)
    r = reg.align(src, pts, init=T)
    assert "coarse_levels" in r.extras and "started from the guess" in r.extras["coarse_levels"]
    E = lie.inverse(T) @ r.T_target_source
    assert np.linalg.norm(E[:3, 3]) < 1e-3 and lie.rotation_angle(E) < np.radians(0.1)
    assert r.quality.passed
