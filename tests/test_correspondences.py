"""Unit tests of registration.correspondences: kd-tree, projective matching, mutual check."""

from __future__ import annotations

import numpy as np
import pytest

from registration import Cloud, RegistrationError
from registration.correspondences import KDTreeMatcher, ProjectiveMatcher, make_matcher, mutual_mask


def _brute_force(query: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d2 = ((query[:, None, :] - target[None, :, :]) ** 2).sum(-1)
    idx = np.argmin(d2, axis=1)
    return np.sqrt(d2[np.arange(len(query)), idx]), idx


# ============================================================================================ kd-tree


@pytest.mark.parametrize("dim", [2, 3])
def test_kdtree_equals_brute_force(dim):
    rng = np.random.default_rng(dim)
    target = rng.uniform(-5.0, 5.0, (700, dim))
    query = rng.uniform(-6.0, 6.0, (500, dim))
    dist, idx = KDTreeMatcher(target).match(query, None)
    bd, bi = _brute_force(query, target)
    np.testing.assert_array_equal(idx, bi)
    np.testing.assert_allclose(dist, bd, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_kdtree_max_distance(dim):
    rng = np.random.default_rng(10 + dim)
    target = rng.uniform(-5.0, 5.0, (300, dim))
    query = rng.uniform(-7.0, 7.0, (400, dim))
    dmax = 0.6
    dist, idx = KDTreeMatcher(target).match(query, dmax)
    bd, bi = _brute_force(query, target)
    far = bd > dmax
    assert far.any() and (~far).any(), "the case must have both kinds of point"
    assert np.all(idx[far] == -1)
    assert np.all(np.isinf(dist[far]))
    np.testing.assert_array_equal(idx[~far], bi[~far])
    np.testing.assert_allclose(dist[~far], bd[~far], rtol=1e-12)
    assert idx.dtype.kind == "i"


def test_kdtree_query_on_target_points_is_identity():
    rng = np.random.default_rng(20)
    target = rng.normal(size=(100, 3))
    dist, idx = KDTreeMatcher(target).match(target, 1e-9)
    np.testing.assert_array_equal(idx, np.arange(100))
    np.testing.assert_array_equal(dist, 0.0)


# ============================================================================================ projective


def _ordered_scan(angle_min: float, inc: float, n_beams: int, drop: float, seed: int, origin=(0.0, 0.0)):
    """A synthetic 2D scan of a star-shaped room, sensor at ``origin``, some beams without return."""
    rng = np.random.default_rng(seed)
    beams = np.arange(n_beams)
    keep = rng.uniform(size=n_beams) >= drop
    keep[[0, -1]] = True  # beam_index.max() + 1 must be the number of beams
    beams = beams[keep]
    th = angle_min + inc * beams
    r = 3.0 + 0.6 * np.sin(3 * th) + 0.25 * np.cos(7 * th + 0.4)
    pts = np.column_stack([r * np.cos(th), r * np.sin(th)]) + np.asarray(origin)
    return Cloud(pts, ordered=True, beam_index=beams, angle_min=angle_min, angle_increment=inc)


def _near_scan_queries(scan: Cloud, seed: int) -> np.ndarray:
    """Points near the scan: on it, between consecutive returns, and jittered (all << beam spacing)."""
    rng = np.random.default_rng(seed)
    p = scan.points
    mids = 0.5 * (p[1:] + p[:-1]) + rng.normal(scale=0.002, size=(len(p) - 1, 2))
    jitter = p + rng.normal(scale=0.004, size=p.shape)
    return np.vstack([p, mids, jitter])


def test_projective_equals_brute_force_near_the_scan():
    scan = _ordered_scan(-np.pi / 2, np.pi / 360, 361, drop=0.1, seed=1)
    q = _near_scan_queries(scan, 2)
    dist, idx = ProjectiveMatcher(scan, window=4).match(q, None)
    bd, bi = _brute_force(q, scan.points)
    np.testing.assert_array_equal(idx, bi)
    np.testing.assert_allclose(dist, bd, rtol=1e-12, atol=1e-15)


def test_projective_honours_max_distance_and_the_beam_fan():
    scan = _ordered_scan(-np.pi / 2, np.pi / 360, 361, drop=0.0, seed=3)
    m = ProjectiveMatcher(scan, window=4)
    # a point on a return, one pushed 0.2 m outwards from a return, two behind the sensor
    # (outside the +-90 deg fan)
    p = scan.points[100]
    out = p + 0.2 * p / np.linalg.norm(p)
    q = np.array([p, out, [-2.0, 0.3], [-2.0, -0.3]])
    dist, idx = m.match(q, 0.1)
    assert idx[0] == 100 and dist[0] == 0.0
    assert _brute_force(out[None], scan.points)[0][0] > 0.1  # nothing within the gate
    assert idx[1] == -1 and np.isinf(dist[1])
    np.testing.assert_array_equal(idx[2:], [-1, -1])
    assert np.all(np.isinf(dist[2:]))
    # without the gate the pushed point gets the nearest return among beams 100 +- 4
    dist, idx = m.match(out[None], None)
    window = scan.points[96:105]
    d_win = np.linalg.norm(window - out, axis=1)
    assert idx[0] == 96 + int(np.argmin(d_win))
    assert dist[0] == pytest.approx(d_win.min(), rel=1e-12)
    # behind the sensor even without a gate
    assert np.all(m.match(q[2:], None)[1] == -1)


def test_projective_window_and_missing_beams():
    scan = _ordered_scan(-np.pi / 2, np.pi / 360, 361, drop=0.0, seed=4)
    keep = (scan.beam_index < 195) | (scan.beam_index > 205)  # beams 195..205 have no return
    scan = scan.select(keep)
    th = -np.pi / 2 + 200 * np.pi / 360
    q = np.array([[3.0 * np.cos(th), 3.0 * np.sin(th)]])  # projects onto the empty beam 200
    _, bi = _brute_force(q, scan.points)
    assert scan.beam_index[bi[0]] in (194, 206)
    # window 1 sees beams 199..201 only, all empty: no match
    dist, idx = ProjectiveMatcher(scan, window=1).match(q, None)
    assert idx[0] == -1 and np.isinf(dist[0])
    # a wide enough window reaches the returns on either side and picks the nearest
    _, idx = ProjectiveMatcher(scan, window=8).match(q, None)
    assert idx[0] == bi[0]


def test_projective_honours_sensor_origin():
    """Points shifted (e.g. centred) must be matched with the sensor's position in the new coordinates."""
    scan = _ordered_scan(-np.pi / 2, np.pi / 360, 361, drop=0.1, seed=5)
    c = scan.points.mean(axis=0)
    shifted = scan.with_(points=scan.points - c)
    q = _near_scan_queries(scan, 6) - c
    bd, bi = _brute_force(q, shifted.points)
    dist, idx = ProjectiveMatcher(shifted, window=4, sensor_origin=-c).match(q, None)
    np.testing.assert_array_equal(idx, bi)
    np.testing.assert_allclose(dist, bd, rtol=1e-12, atol=1e-15)
    # the argument matters: with the sensor wrongly assumed at (0, 0) most matches are wrong
    _, idx_wrong = ProjectiveMatcher(shifted, window=4).match(q, None)
    assert np.mean(idx_wrong == bi) < 0.5
    # make_matcher passes it through
    _, idx_mm = make_matcher("projective", shifted, window=4, sensor_origin=-c).match(q, None)
    np.testing.assert_array_equal(idx_mm, bi)


def test_projective_sensor_not_at_origin():
    origin = (1.5, -0.7)
    scan = _ordered_scan(-np.pi / 2, np.pi / 360, 361, drop=0.05, seed=7, origin=origin)
    q = _near_scan_queries(scan, 8)
    _, bi = _brute_force(q, scan.points)
    _, idx = ProjectiveMatcher(scan, window=4, sensor_origin=origin).match(q, None)
    np.testing.assert_array_equal(idx, bi)


def test_projective_clockwise_scan():
    """Beams may sweep clockwise (a negative angle_increment, as some drivers publish them)."""
    scan = _ordered_scan(np.pi / 2, -np.pi / 360, 361, drop=0.1, seed=11)
    q = _near_scan_queries(scan, 12)
    bd, bi = _brute_force(q, scan.points)
    dist, idx = ProjectiveMatcher(scan, window=4).match(q, None)
    np.testing.assert_array_equal(idx, bi)
    np.testing.assert_allclose(dist, bd, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("angle_min", [0.0, -np.pi])
def test_projective_full_circle_scan(angle_min):
    """A 360-degree scanner (720 beams of 0.5 deg), beam 0 forward (angle_min = 0) or backward (-pi).

    With angle_min = 0 bearings in (pi, 2 pi) are valid beams of this scan; with -pi the last beam
    sits next to beam 0 across the +-pi seam. Either way every point near the scan must be matched.
    """
    scan = _ordered_scan(angle_min, 2 * np.pi / 720, 720, drop=0.0, seed=9)
    q = _near_scan_queries(scan, 10)
    bd, bi = _brute_force(q, scan.points)
    dist, idx = ProjectiveMatcher(scan, window=4).match(q, None)
    unmatched = np.flatnonzero(idx < 0)
    assert unmatched.size == 0, f"{unmatched.size} of {len(q)} points near the scan got no match"
    np.testing.assert_array_equal(idx, bi)


def test_projective_needs_an_ordered_2d_scan():
    pts = np.random.default_rng(0).normal(size=(20, 2))
    with pytest.raises(RegistrationError):
        ProjectiveMatcher(Cloud(pts))
    with pytest.raises(RegistrationError):
        ProjectiveMatcher(Cloud(np.zeros((20, 3)) + 1.0, ordered=True, beam_index=np.arange(20), angle_min=0.0,
                                angle_increment=0.01))
    with pytest.raises(RegistrationError):
        ProjectiveMatcher(Cloud(pts, ordered=True, beam_index=np.arange(20), angle_min=0.0, angle_increment=0.0))
    with pytest.raises(ValueError):
        make_matcher("octree", Cloud(pts))


# ============================================================================================ mutual


def test_mutual_mask_hand_made():
    target = np.array([[0.0, 0.0], [10.0, 0.0], [5.0, 5.0]])
    source_t = np.array([
        [0.1, 0.0],  # -> t0; t0's nearest source is s0: mutual
        [0.2, 0.0],  # -> t0 too, but t0 prefers s0: not mutual
        [9.0, 0.0],  # -> t1; t1's nearest source is s2: mutual
        [9.5, 3.0],  # -> t1 (dist 3.04 vs t2 4.7); t1 prefers s2 (1.0): not mutual
        [4.0, 4.0],  # no match given (-1): never mutual
    ])
    idx = np.array([0, 0, 1, 1, -1])
    np.testing.assert_array_equal(mutual_mask(source_t, target, idx), [True, False, True, False, False])


def test_mutual_mask_uses_the_given_indices_and_handles_none():
    target = np.array([[0.0, 0.0], [1.0, 0.0]])
    source_t = np.array([[0.0, 0.1], [1.0, 0.1]])
    # correct matches are mutual; swapped ones are not
    np.testing.assert_array_equal(mutual_mask(source_t, target, np.array([0, 1])), [True, True])
    np.testing.assert_array_equal(mutual_mask(source_t, target, np.array([1, 0])), [False, False])
    np.testing.assert_array_equal(mutual_mask(source_t, target, np.array([-1, -1])), [False, False])


def test_mutual_mask_agrees_with_brute_force():
    rng = np.random.default_rng(30)
    target = rng.uniform(-3, 3, (200, 2))
    source_t = rng.uniform(-3, 3, (150, 2))
    _, fwd = _brute_force(source_t, target)
    _, back = _brute_force(target, source_t)
    expected = back[fwd] == np.arange(150)
    assert expected.any() and not expected.all()
    np.testing.assert_array_equal(mutual_mask(source_t, target, fwd), expected)
