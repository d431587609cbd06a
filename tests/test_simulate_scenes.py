"""Simulated scenes: closed-form ray casting, object-scale turntable scans and room-scale depth data.

Ray casting is checked against hand-computed distances; the pairs against their exact truth by
re-casting: the noise-free source points mapped by ``T_target_source`` lie on the surface the
target's sensor sees (to rounding), and a 5 mm error of the truth moves them off it.
"""

from __future__ import annotations

import numpy as np
import pytest

from registration import lie
from registration.simulate import raycast
from registration.simulate.objects import (
    DEFAULT_VIEWS,
    object_pair,
    object_scene,
    object_views,
    scan_object,
    scan_overlap,
    view_label,
    view_pairs,
)
from registration.simulate.raycast import Scene, box, cast, cylinder, ellipsoid, rotation, shell, sphere
from registration.simulate.rooms import (
    depth_frame,
    draw_room_pair,
    fragment_path,
    kinect_sigma,
    room_fragment,
    room_pair,
    room_scene,
)

X, Y, Z = np.eye(3)
SMALL_FRAME = {"width": 80, "height": 60}
SMALL_FRAGMENT = {"width": 40, "height": 30, "n_frames": 3, "voxel": 0.03}


def _t(origin, direction, scene: Scene) -> float:
    return float(cast(np.asarray(origin, float), np.atleast_2d(direction), scene)[0])


def _recast_residual(points: np.ndarray, eye: np.ndarray, scene: Scene) -> np.ndarray:
    """Distance of each point from ``eye`` minus the first hit along the ray from ``eye`` through it."""
    return np.linalg.norm(points - eye, axis=1) - cast(eye, points - eye, scene)


# ----------------------------------------------------------------------------- ray casting
def test_box_hits_at_the_slab_distance():
    cube = box([3.0, 0.0, 0.0], [2.0, 2.0, 2.0])
    assert _t([0, 0, 0], X, cube) == pytest.approx(2.0)
    assert _t([0, 0, 0], [2.0, 0.9, 0.0], cube) == pytest.approx(np.hypot(2.0, 0.9))  # not normalised
    assert _t([0, 0, 0], Y, cube) == np.inf and _t([0, 0, 0], -X, cube) == np.inf
    assert _t([0, 0, 0], [1.0, 1.0, 0.0], cube) == np.inf  # passes above the corner (x = 1, y = 1)
    assert _t([3, 0, 0], X, cube) == np.inf  # starting inside a solid: not seen
    turned = box([3.0, 0.0, 0.0], [2.0, 2.0, 2.0], rotation(np.pi / 4))  # an edge towards the origin
    assert _t([0, 0, 0], X, turned) == pytest.approx(3.0 - np.sqrt(2.0))
    assert cast([0, 0, 0], np.atleast_2d(X), cube, max_range=1.5)[0] == np.inf


def test_ellipsoid_and_sphere_hit_at_the_quadratic_root():
    ball = sphere([3.0, 0.0, 0.0], 0.5)
    assert _t([0, 0, 0], X, ball) == pytest.approx(2.5)
    b = 0.3  # a ray 0.3 m off the centre: enters at D - sqrt(r^2 - b^2)
    assert _t([0, b, 0], X, ball) == pytest.approx(3.0 - np.sqrt(0.25 - b * b))
    assert _t([0, 0.51, 0], X, ball) == np.inf
    egg = ellipsoid([0.0, 4.0, 0.0], [1.0, 2.0, 3.0])
    assert _t([0, 0, 0], Y, egg) == pytest.approx(2.0)
    # turned by 90 deg about x: its z semi-axis (3 m) lies along -y
    assert _t([0, 0, 0], Y, ellipsoid([0.0, 4.0, 0.0], [1.0, 2.0, 3.0], rotation(roll=np.pi / 2))) == pytest.approx(1.0)


def test_capped_cylinder_hits_its_side_its_caps_and_an_oblique_axis():
    assert _t([0, 0, 0], X, cylinder([3.0, -1.0, 0.0], [3.0, 1.0, 0.0], 0.5)) == pytest.approx(2.5)  # side
    assert _t([0, 0, 0], X, cylinder([2.0, 0.0, 0.0], [5.0, 0.0, 0.0], 0.5)) == pytest.approx(2.0)  # cap, along
    assert _t([0.5, 0, 0], Z, cylinder([0.0, 0.0, 1.0], [0.0, 0.0, 2.0], 1.0)) == pytest.approx(1.0)  # bottom cap
    oblique = cylinder([2.0, -1.0, -1.0], [2.0, 1.0, 1.0], 0.5)  # axis (0, 1, 1) through (2, 0, 0)
    assert _t([0, 0, 0], X, oblique) == pytest.approx(1.5)
    assert _t([0, 0, 0], X, cylinder([3.0, 0.5, 0.0], [3.0, 1.0, 0.0], 0.2)) == np.inf  # beyond its end
    # a ray 0.3 m off the axis: enters the side at x = 3 - sqrt(0.5^2 - 0.3^2)
    assert _t([0, 0, 0.3], X, cylinder([3.0, -1.0, 0.0], [3.0, 1.0, 0.0], 0.5)) == pytest.approx(2.6)
    assert _t([0, 0, 0], [1.0, 0.0, 1.0], cylinder([3.0, -1.0, 0.0], [3.0, 1.0, 0.0], 0.5)) == np.inf  # 2.1 m off


def test_a_room_shell_is_left_through_its_floor_walls_and_ceiling():
    room = shell([0.0, 0.0, 1.5], [6.0, 4.0, 3.0])  # x in [-3, 3], y in [-2, 2], z in [0, 3]
    o = np.array([1.0, 0.5, 1.2])
    dirs = np.array([X, -X, Y, -Y, Z, -Z, [1.0, 1.0, 0.0]])
    expected = [2.0, 4.0, 1.5, 2.5, 1.8, 1.2, 1.5 * np.sqrt(2.0)]
    np.testing.assert_allclose(cast(o, dirs, room), expected)
    furnished = room + box([2.0, 0.5, 1.2], [0.2, 0.2, 0.2])  # the first hit of a union: the nearest
    np.testing.assert_allclose(cast(o, dirs, furnished), [0.9] + expected[1:])
    assert _t([0, 0, -1.0], Z, room) == pytest.approx(1.0)  # from outside: its outer face


def test_the_union_is_the_nearest_part_and_origins_may_be_per_ray():
    scene = Scene.union([box([2.0, 0.3, 0.0], [0.5, 1.0, 0.4], rotation(0.4, 0.2)),
                         ellipsoid([2.5, -0.4, 0.1], [0.3, 0.2, 0.4], rotation(1.0, 0.0, 0.3)),
                         cylinder([1.8, 0.0, -0.5], [2.2, 0.1, 0.6], 0.15),
                         shell([0.0, 0.0, 0.0], [8.0, 8.0, 8.0])])
    d = np.random.default_rng(0).normal(size=(2000, 3)) * [0.2, 1.0, 1.0] + [1.0, 0.0, 0.0]
    t = cast(np.zeros(3), d, scene)
    assert np.all(np.isfinite(t))  # every ray leaves the shell
    np.testing.assert_array_equal(t, np.min([cast(np.zeros(3), d, p) for p in scene.parts()], axis=0))
    np.testing.assert_array_equal(t, cast(np.zeros((len(d), 3)), d, scene))
    assert scene.n_primitives == 4 and len(scene.parts()) == 4


# ----------------------------------------------------------------------------- objects
def test_objects_are_seeded_sized_centred_unions_of_4_to_10_primitives():
    for seed in range(6):
        scene = object_scene(seed)
        lo, hi = scene.solid_bounds()
        lo, hi = lo.min(axis=0), hi.max(axis=0)
        assert 4 <= scene.n_primitives <= 10 and len(scene.shell_centre) == 0  # no table, no room
        assert 0.10 - 1e-9 <= (hi - lo).max() <= 0.30 + 1e-9
        np.testing.assert_allclose((lo + hi) / 2.0, 0.0, atol=1e-12)
    a, b = object_scene(3), object_scene(3)
    assert all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("box_centre", "ell_radii", "cyl_end"))
    assert object_scene(4).n_primitives != object_scene(3).n_primitives or not np.array_equal(
        object_scene(4).ell_centre, object_scene(3).ell_centre)


def test_an_object_scan_is_in_the_turntable_frame_centred_on_the_object():
    scene = object_scene(2)
    points, T = scan_object(scene, 90.0, 20.0, spacing=0.002)
    assert 1000 < len(points) < 50000
    np.testing.assert_allclose(T[:3, :3], rotation(np.radians(90.0)), atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], 0.0)
    scanner = 0.6 * np.array([np.cos(np.radians(20.0)), 0.0, np.sin(np.radians(20.0))])  # azimuth 0 in it
    # the frame's origin: the object's centre, not the scanner
    assert np.linalg.norm(points.mean(axis=0)) < 0.1
    assert np.linalg.norm(points, axis=1).max() < 0.3 < np.linalg.norm(points - scanner, axis=1).min()
    # in the object frame, the points lie on the object seen from the scanner at azimuth 90
    noisy, clean, T = object_views(2, [(90.0, 20.0)], spacing=0.002)[0]
    eye = T[:3, :3] @ scanner
    res = _recast_residual(clean @ T[:3, :3].T, eye, scene)
    assert np.abs(res).max() < 1e-9
    assert 0.00005 < np.std(np.linalg.norm(noisy - clean, axis=1)) < 0.0002  # 0.1 mm along the rays


def test_object_pairs_are_deterministic_with_an_exact_truth():
    views = [(45.0, 0.0), (0.0, 0.0)]
    src, tgt, T, ov = object_pair(7, *views, spacing=0.002)
    src2, tgt2, T2, ov2 = object_pair(7, *views, spacing=0.002)
    assert np.array_equal(src, src2) and np.array_equal(tgt, tgt2) and np.array_equal(T, T2) and ov == ov2
    np.testing.assert_allclose(T, lie.exp([0, 0, 0, 0, 0, np.radians(45.0)]), atol=1e-12)
    (_, s_clean, T_os), (_, t_clean, T_ot) = object_views(7, views, spacing=0.002)
    assert ov == scan_overlap(s_clean, t_clean, T, 0.002) and 0.5 < ov <= 1.0
    # re-cast from the target's scanner, in the target's scan frame
    scene_t = object_scene(7).transformed(lie.inverse(T_ot))
    eye = np.array([0.6, 0.0, 0.0])
    for error, on_surface in ((np.zeros(6), True), (np.r_[0.005, 0, 0, 0, 0, 0], False)):
        Te = lie.exp(error) @ T
        res = _recast_residual(s_clean @ Te[:3, :3].T + Te[:3, 3], eye, scene_t)
        share = np.mean(np.abs(res) < 1e-9)
        assert (share > ov - 0.1) if on_surface else (share < 0.01), (error, share, ov)
    res = _recast_residual(src @ T[:3, :3].T + T[:3, 3], eye, scene_t)
    assert np.median(np.abs(res[np.abs(res) < 0.003])) < 3 * 0.0001  # the noisy points: within noise


def test_views_labels_and_neighbour_pairs():
    assert len(DEFAULT_VIEWS) == 10 and view_label((45, 0)) == "a045e00" and view_label((-90, 40)) == "a270e40"
    pairs = view_pairs(DEFAULT_VIEWS)
    assert len(pairs) == 28 and (1, 0) in pairs and (0, 1) in pairs and (0, 2) not in pairs  # 90 deg apart
    assert (8, 1) in pairs and (8, 9) not in pairs  # (0, 40) to (45, 0): 57 deg; to (180, 40): 100 deg
    assert len(view_pairs(DEFAULT_VIEWS, "all")) == 90


# ----------------------------------------------------------------------------- rooms
def _camera(xy, z, yaw_deg, pitch_deg=10.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation(np.radians(yaw_deg), np.radians(pitch_deg))
    T[:3, 3] = [xy[0], xy[1], z]
    return T


def test_rooms_are_seeded_furnished_shells():
    for seed in range(3):
        scene = room_scene(seed)
        size = 2 * scene.shell_half[0]
        assert 4.0 <= size[0] <= 7.0 and 3.0 <= size[1] <= 6.0 and 2.4 <= size[2] <= 3.0
        assert len(scene.shell_centre) == 1 and scene.n_primitives > 15 and len(scene.cyl_start) >= 1
        lo, hi = scene.solid_bounds()
        assert np.all(lo[:, :2] >= -size[:2] / 2 - 1e-9) and np.all(hi[:, :2] <= size[:2] / 2 + 1e-9)
        assert lo[:, 2].min() >= 0.0
    assert np.array_equal(room_scene(5).box_centre, room_scene(5).box_centre)


def test_a_depth_frame_is_x_forward_y_left_z_up_with_kinect_noise():
    scene = room_scene(1)
    T = _camera([0.0, 0.0], 1.4, 30.0)
    clean = depth_frame(scene, T, noise_scale=0.0, **SMALL_FRAME)
    noisy = depth_frame(scene, T, seed=3, **SMALL_FRAME)
    assert clean.shape == noisy.shape and 0.5 * 80 * 60 < len(clean) <= 80 * 60
    assert np.all(clean[:, 0] >= 0.4) and np.all(clean[:, 0] <= 4.5)  # x: the depth, forward
    # the first pixels (the image's top left) look up and to the left: +z and +y
    assert clean[0, 1] > 0 and clean[0, 2] > 0 and clean[-1, 1] < 0 and clean[-1, 2] < 0
    world = clean @ T[:3, :3].T + T[:3, 3]
    assert np.abs(_recast_residual(world, T[:3, 3], scene)).max() < 1e-9
    # the noise is along the rays, with Nguyen et al.'s sigma of the depth
    dz = noisy[:, 0] - clean[:, 0]
    np.testing.assert_allclose(noisy[:, 1:] / noisy[:, :1], clean[:, 1:] / clean[:, :1], atol=1e-9)
    assert 0.8 < np.std(dz / kinect_sigma(clean[:, 0])) < 1.2


def test_a_fragment_fuses_its_path_into_the_first_frame_on_voxels():
    scene = room_scene(1)
    T = _camera([0.0, 0.0], 1.4, 30.0)
    path = fragment_path(T, n_frames=3, seed=2)
    assert np.allclose(path[0], T) and len(path) == 3
    assert np.linalg.norm(path[-1][:3, 3] - T[:3, 3]) == pytest.approx(0.3, abs=0.01)
    frag = room_fragment(scene, T, n_frames=3, width=40, height=30, voxel=0.03, seed=2)
    clean = room_fragment(scene, T, n_frames=3, width=40, height=30, voxel=0.03, seed=2, noise_scale=0.0)
    keys = np.floor(frag / 0.03).astype(int)
    assert len(np.unique(keys, axis=0)) == len(frag)  # one point per voxel
    world = clean @ T[:3, :3].T + T[:3, 3]
    res = _recast_residual(world, T[:3, 3], scene)
    assert np.median(np.abs(res)) < 1e-9  # in the first camera's frame: on the surfaces (planes) it sees


@pytest.mark.parametrize("kind, kw", [("frame", SMALL_FRAME), ("fragment", SMALL_FRAGMENT)])
def test_room_pairs_are_deterministic_exact_and_in_the_overlap_range(kind, kw):
    pair = draw_room_pair(2, kind, (0.3, 0.6), **kw)
    again = room_pair(2, kind, (0.3, 0.6), **kw)
    assert np.array_equal(pair.source, again[0]) and np.array_equal(pair.target, again[1])
    assert np.array_equal(pair.T_target_source, again[2]) and pair.overlap == again[3]
    assert 0.3 <= pair.overlap <= 0.6 and lie.is_rigid(pair.T_target_source)
    assert np.all(pair.source[:, 0] > 0) and np.all(pair.target[:, 0] > 0)
    np.testing.assert_allclose(pair.T_target_source, lie.inverse(pair.T_world_target) @ pair.T_world_source)
    assert 0.3 <= np.linalg.norm(pair.T_world_source[:2, 3] - pair.T_world_target[:2, 3]) <= 1.5
    for T in (pair.T_world_source, pair.T_world_target):
        assert 1.0 <= T[2, 3] <= 1.8 and T[2, 0] < 0  # at head height, looking slightly down
    # the source's noise-free points, mapped by the truth, lie on the surfaces seen from the target camera
    scene, eye = room_scene(2), pair.T_world_target[:3, 3]
    for error, on_surface in ((np.zeros(6), True), (np.r_[0.005, 0, 0, 0, 0, 0], False)):
        T = pair.T_world_target @ lie.exp(error) @ pair.T_target_source
        share = np.mean(np.abs(_recast_residual(pair.source_clean @ T[:3, :3].T + T[:3, 3], eye, scene)) < 1e-9)
        assert (share > pair.overlap - 0.1) if on_surface else (share < 0.01), (error, share, pair.overlap)
    T = pair.T_world_target @ pair.T_target_source
    res = _recast_residual(pair.source @ T[:3, :3].T + T[:3, 3], eye, scene)
    depth = np.linalg.norm(pair.source, axis=1)
    assert np.mean(np.abs(res) < 4 * kinect_sigma(depth)) > pair.overlap  # the noisy ones: within 4 sigma
    other = draw_room_pair(2, kind, (0.3, 0.6), index=1, **kw)
    assert not np.array_equal(other.T_target_source, pair.T_target_source)


def test_room_pair_says_when_nothing_fits():
    with pytest.raises(ValueError, match=r"room 0: no frame pair with an overlap in \[0.999, 1.0\] in 2 draws"):
        room_pair(0, "frame", (0.999, 1.0), max_draws=2, **SMALL_FRAME)
    with pytest.raises(ValueError, match="kind must be"):
        room_pair(0, "lidar")


# ----------------------------------------------------------------------------- study datasets
def test_the_simulated_study_kinds_give_pairs(tmp_path):
    from registration.studies.datasets import PAIR_KINDS, load_pair, pair_ids
    from registration.studies.schema import PAIR_DATASETS, StudyError, load_study

    assert {"simulated_objects", "simulated_rooms"} <= set(PAIR_KINDS) == set(PAIR_DATASETS)
    objects = {"name": "obj", "kind": "simulated_objects", "objects": [7], "views": [[0, 0], [45, 0], [90, 0]],
               "spacing": 0.002, "voxel_size": 0.004, "init": "identity"}
    rooms = {"name": "rooms", "kind": "simulated_rooms", "rooms": 1, "seed": 2, "pairs_per_room": 2,
             "sensor": "fragment", "width": 40, "height": 30, "n_frames": 3, "fusion_voxel": 0.03}
    ids = pair_ids(objects)
    assert ids == ["obj7:a000e00->a045e00", "obj7:a045e00->a000e00", "obj7:a045e00->a090e00",
                   "obj7:a090e00->a045e00"]
    pair = load_pair(objects, "obj7:a045e00->a000e00")
    assert load_pair(objects, "obj7:a045e00->a000e00") is pair  # cached
    np.testing.assert_allclose(pair.T_truth, lie.exp([0, 0, 0, 0, 0, np.radians(45.0)]), atol=1e-12)
    assert np.array_equal(pair.T_nominal, np.eye(4)) and pair.meta["overlap"] >= 0.3
    assert len(pair.source) < pair.meta["n_source_raw"]  # the voxel filter ran
    assert pair_ids(rooms) == ["room2:p0", "room2:p1"]
    room = load_pair(rooms, "room2:p1")
    assert 0.3 <= room.meta["overlap"] <= 0.6 and np.array_equal(room.T_nominal, room.T_truth)
    # the study file accepts both kinds, and checks their keys
    method = "methods: [{name: a, variant: point_to_point}]\n"
    path = tmp_path / "s.yaml"
    path.write_text("name: s\n" + method + "datasets:\n  - {name: o, kind: simulated_objects, objects: 2, "
                    "views: [[0, 0], [45, 0]], pairs: all, min_overlap: 0.5}\n  - {name: r, kind: simulated_rooms, "
                    "rooms: [3, 5], sensor: frame, overlap: [0.4, 0.6]}\n")
    assert [d["kind"] for d in load_study(path).datasets] == ["simulated_objects", "simulated_rooms"]
    for bad, message in (("sensor: lidar", "datasets.0.sensor"), ("overlap: [0.6, 0.4]", "lo <= hi"),
                         ("pairs_per_room: 0", "datasets.0.pairs_per_room")):
        path.write_text("name: s\n" + method + f"datasets: [{{name: r, kind: simulated_rooms, {bad}}}]\n")
        with pytest.raises(StudyError, match=message):
            load_study(path)


def test_raycast_module_lists_its_public_names():
    assert set(raycast.__all__) >= {"Scene", "cast", "box", "ellipsoid", "sphere", "cylinder", "shell"}
