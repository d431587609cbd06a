"""Correlative scan matching by branch and bound (registration.globalreg.correlative): the answer is
brute force's over the whole lattice, found poses match known offsets on synthetic and real scans,
a symmetric room shows its symmetric answers, bad input is refused."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import room_2d
from scipy.spatial import cKDTree

from registration import lie
from registration.globalreg.correlative import CorrelativeSearch, correlative_search
from registration.io.scans2d import read_carmen, read_relations, scan_to_cloud
from registration.types import RegistrationError


# ----------------------------------------------------------------------------- brute force
def brute_force(source, target, center, search: CorrelativeSearch, max_translation, sigma=None):
    """Score of every pose of the search's lattice, computed independently of the module: every
    transformed point's cell, the distance of the cell centre to the nearest target point (kd-tree),
    the truncated Gaussian, the mean. Returns ``S (n_headings, n_t * n_t)`` and a pose function."""
    r = search.resolution
    sigma = r if sigma is None else sigma
    W = math.floor(max_translation / r + 1e-9)
    n_t = 2 * W + 1
    n_a = search.n_poses // n_t**2
    assert n_a * n_t**2 == search.n_poses
    k0 = n_a // 2  # phi = 0 is heading n // 2, full circle or not
    th_c, tc = math.atan2(center[1, 0], center[0, 0]), center[:2, 2]
    heading = th_c + (np.arange(n_a) - k0) * search.angular_step
    c, s = np.cos(heading), np.sin(heading)
    R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (n_a, 2, 2)
    ii, jj = np.meshgrid(np.arange(-W, W + 1), np.arange(-W, W + 1), indexing="ij")
    delta = np.column_stack([ii.ravel(), jj.ravel()]) * r  # (n_t^2, 2), index q = (i + W) n_t + (j + W)
    x = np.einsum("kab,nb->kna", R, source) + tc  # (n_a, N, 2)
    cells = np.floor((x[:, None] + delta[None, :, None]) / r)
    d, _ = cKDTree(target).query(((cells + 0.5) * r).reshape(-1, 2))
    L = np.where(d <= 4 * sigma, np.exp(-(d**2) / (2 * sigma**2)), 0.0)
    S = L.reshape(n_a, n_t**2, len(source)).mean(axis=-1)

    def pose(k: int, q: int) -> np.ndarray:
        i, j = q // n_t - W, q % n_t - W
        T = np.eye(3)
        T[:2, :2] = R[k]
        T[:2, 2] = tc + np.array([i, j]) * r
        return T

    return S, pose


def brute_hypotheses(S, pose, keep, n_max, separation):
    """Brute force's hypotheses: every pose >= keep * best, best first (ties: lowest (k, i, j)),
    greedily kept when at least ``separation`` (m or rad) from every better one kept."""
    k, q = np.nonzero(S >= keep * S.max())
    score = S[k, q]
    order = np.lexsort((q, k, -score))
    kept = []
    for o in order:
        T = pose(int(k[o]), int(q[o]))
        if all(np.linalg.norm(T[:2, 2] - U[:2, 2]) >= separation[0]
               or abs(math.remainder(math.atan2(T[1, 0], T[0, 0]) - math.atan2(U[1, 0], U[0, 0]), 2 * math.pi))
               >= separation[1] for U, _ in kept):
            kept.append((T, float(score[o])))
        if len(kept) == n_max:
            break
    return kept


def assert_same_as_brute_force(source, target, center, max_translation, max_rotation, resolution, levels,
                               keep=0.8, separation=(0.25, math.radians(5)), sigma=None):
    search = correlative_search(source, target, center, max_translation=max_translation, max_rotation=max_rotation,
                                resolution=resolution, levels=levels, keep=keep, max_hypotheses=8,
                                separation=separation, sigma=sigma)
    S, pose = brute_force(source, target, center, search, max_translation, sigma)
    best = search.matches[0]
    assert best.score == pytest.approx(S.max(), abs=1e-12)
    k, q = np.unravel_index(np.argmax(S), S.shape)
    np.testing.assert_allclose(best.T, pose(int(k), int(q)), atol=1e-9)
    expected = brute_hypotheses(S, pose, keep, 8, separation)
    assert len(search.matches) == len(expected)
    for m, (T, sc) in zip(search.matches, expected, strict=True):
        assert m.score == pytest.approx(sc, abs=1e-12)
        np.testing.assert_allclose(m.T, T, atol=1e-9)
    return search


# ----------------------------------------------------------------------------- real data
@pytest.fixture(scope="module")
def aces_pairs(data_dir):
    """(target points, source points, T_target_source) of every ACES relation, scans read once."""
    scans = {s.timestamp: s for s in read_carmen(data_dir / "carmen-2d" / "aces.clf.bz2")}
    out = []
    for rel in read_relations(data_dir / "carmen-2d" / "aces.relations"):
        out.append((scan_to_cloud(scans[rel.t1]).points, scan_to_cloud(scans[rel.t2]).points, rel.T_t1_t2))
    return out


def random_offset(rng: np.random.Generator, max_metres: float = 2.0) -> np.ndarray:
    """An SE(2) offset of up to ``max_metres`` (uniform over the disc) and any heading."""
    rad, d = max_metres * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
    return lie.from_xytheta(rad * math.cos(d), rad * math.sin(d), rng.uniform(-math.pi, math.pi))


def heading(T: np.ndarray) -> float:
    return math.atan2(T[1, 0], T[0, 0])


# ----------------------------------------------------------------------------- 1. exhaustive
@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("max_rotation,levels", [(math.radians(10), None), (math.radians(10), 3), (0.0, 3),
                                                 (math.pi, None), (math.pi, 5)])
def test_random_scenes_match_brute_force(seed, max_rotation, levels):
    """The best pose and every hypothesis equal brute force's over the whole lattice."""
    rng = np.random.default_rng(seed)
    target = rng.uniform(-2, 2, (60, 2))
    T = lie.from_xytheta(0.15, -0.1, 0.05)
    source = lie.transform_points(lie.inverse(T), target[:40]) + rng.normal(0, 0.03, (40, 2))
    center = lie.from_xytheta(*rng.normal(0, 0.1, 2), rng.uniform(-0.1, 0.1))
    mt = 0.3 if max_rotation < math.pi else 0.2
    search = assert_same_as_brute_force(source, target, center, mt, max_rotation, 0.1, levels)
    assert search.levels > 1 and (levels is None or search.levels <= levels)


def test_wide_likelihood_matches_brute_force():
    rng = np.random.default_rng(9)
    target = rng.uniform(-2, 2, (60, 2))
    source = lie.transform_points(lie.from_xytheta(-0.1, 0.1, 0.3), target[:45])
    assert_same_as_brute_force(source, target, np.eye(3), 0.4, math.pi, 0.1, None, sigma=0.27)


@pytest.mark.parametrize("index,levels", [(100, None), (400, 4), (700, 2)])
def test_real_scans_match_brute_force(aces_pairs, index, levels):
    """A small window about an ACES relation, coarse cells: the search is brute force's answer."""
    target, source, T = aces_pairs[index]
    center = T @ lie.from_xytheta(0.12, -0.07, 0.02)
    search = assert_same_as_brute_force(source[::3], target, center, 0.3, math.radians(10), 0.1, levels)
    assert search.n_poses > 1000 and search.levels > 1


@pytest.mark.parametrize("case", ["random", "real"])
@pytest.mark.parametrize("levels", [None, 6])
def test_every_pose_above_keep_is_found(aces_pairs, case, levels):
    """With no suppression the hypotheses are every lattice pose scoring >= keep * best: a bound
    that undercuts a single pose anywhere in the window, at any level, would lose it."""
    rng = np.random.default_rng(21)
    if case == "random":
        target = rng.uniform(-2, 2, (80, 2))
        source = lie.transform_points(lie.from_xytheta(0.1, 0.2, -1.0), target[:50]) + rng.normal(0, 0.05, (50, 2))
        center, mt, mr = np.eye(3), 0.5, math.pi
    else:
        target, source, T = aces_pairs[250]
        source, center, mt, mr = source[::2], T @ lie.from_xytheta(0.2, 0.1, 0.1), 0.4, math.radians(15)
    keep = 0.4
    s = correlative_search(source, target, center, max_translation=mt, max_rotation=mr, resolution=0.1, keep=keep,
                           max_hypotheses=10**6, separation=(0.0, 0.0), levels=levels)
    S, pose = brute_force(source, target, center, s, mt)
    k, q = np.nonzero(S >= keep * S.max())
    assert 100 < len(k) == len(s.matches)
    order = np.lexsort((q, k, -S[k, q]))
    np.testing.assert_allclose([m.score for m in s.matches], S[k, q][order], atol=1e-12)
    for m, o in zip(s.matches[::7], order[::7], strict=True):
        np.testing.assert_allclose(m.T, pose(int(k[o]), int(q[o])), atol=1e-9)


def test_angular_step_moves_the_farthest_point_by_at_most_a_cell():
    rng = np.random.default_rng(3)
    src = rng.uniform(-4, 4, (50, 2))
    rho = np.linalg.norm(src, axis=1).max()
    for max_rotation in (0.3, math.pi, 10.0):
        s = correlative_search(src, src, max_translation=0.1, max_rotation=max_rotation, resolution=0.05)
        assert 2 * rho * math.sin(s.angular_step / 2) <= 0.05
        assert 2 * rho * math.sin(s.angular_step / 2) > 0.045  # not needlessly fine
        n_a = s.n_poses // 5**2  # W = 2: 5 x 5 translations
        if max_rotation >= math.pi:  # full circle: n headings 2 pi / n apart, -pi and pi not both there
            assert n_a * s.angular_step == pytest.approx(2 * math.pi)
        else:
            assert n_a == 2 * math.floor(max_rotation / s.angular_step) + 1


# ----------------------------------------------------------------------------- 2. known offsets
@pytest.mark.parametrize("seed", range(3))
def test_recovers_a_known_pose_in_an_asymmetric_room(seed):
    """L-shaped room with a pillar: guess 2 m and any heading away, window +-3 m, full circle."""
    rng = np.random.default_rng(seed)
    T_true = lie.from_xytheta(*rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi))
    target = room_2d(0.03) + rng.normal(0, 0.005, (len(room_2d(0.03)), 2))
    source = lie.transform_points(lie.inverse(T_true), room_2d(0.045) + rng.normal(0, 0.01, (len(room_2d(0.045)), 2)))
    center = T_true @ random_offset(rng)
    s = correlative_search(source, target, center, max_translation=3.0, max_rotation=math.pi, resolution=0.05)
    et, er = lie.pose_error(s.matches[0].T, T_true)
    assert et <= 2 * s.resolution, et
    assert math.radians(er) <= 2 * s.angular_step, (er, math.degrees(s.angular_step))
    assert s.matches[0].score > 0.5
    assert s.n_evaluated < 0.01 * s.n_poses  # the bounds prune: far less than brute force


def test_real_relations_from_two_metres_and_any_heading(aces_pairs):
    """Eight evenly spaced ACES relations, guess = relation composed with a random offset of up to
    2 m and any heading, +-3 m and the full circle at 5 cm: the best pose is within 2 cells of the
    relation and 1.5 deg (the relations are good to a few cm; the score's own heading precision on
    these scans, before any ICP refinement, is a few tenths of a degree)."""
    rng = np.random.default_rng(7)
    for index in range(0, len(aces_pairs), 96):
        target, source, T = aces_pairs[index]
        s = correlative_search(source, target, T @ random_offset(rng), max_translation=3.0, max_rotation=math.pi,
                               resolution=0.05)
        et, er = lie.pose_error(s.matches[0].T, T)
        assert et <= 2 * s.resolution and er <= 1.5, (index, et, er)
        assert s.n_evaluated < 0.005 * s.n_poses, (index, s.n_evaluated, s.n_poses)


def test_subsampled_source_still_recovers_the_pose(aces_pairs):
    target, source, T = aces_pairs[300]
    center = T @ lie.from_xytheta(0.8, -1.1, 2.0)
    s = correlative_search(source, target, center, max_translation=3.0, max_rotation=math.pi, resolution=0.05,
                           max_points=60)
    et, er = lie.pose_error(s.matches[0].T, T)
    assert et <= 2 * s.resolution and er <= 1.5, (et, er)


# ----------------------------------------------------------------------------- 3. symmetry
def square_outline(side: float, spacing: float, phase: float = 0.0) -> np.ndarray:
    t = np.arange(phase, 4 * side, spacing)
    edge, u = np.floor(t / side).astype(int), t % side - side / 2
    h = side / 2
    return np.select([edge[:, None] == e for e in range(4)],
                     [np.column_stack([u, -h + 0 * u]), np.column_stack([h + 0 * u, u]),
                      np.column_stack([-u, h + 0 * u]), np.column_stack([-h + 0 * u, -u])])


def test_square_room_gives_its_four_symmetric_answers():
    """An empty square room looks the same every 90 deg: four hypotheses of near-equal score, each
    the true pose turned by a multiple of 90 deg about the room's centre."""
    target = square_outline(4.0, 0.02)
    T_true = lie.from_xytheta(0.4, -0.3, 0.5)
    source = lie.transform_points(lie.inverse(T_true), square_outline(4.0, 0.03, phase=0.011))
    s = correlative_search(source, target, max_translation=3.0, max_rotation=math.pi, resolution=0.05)
    assert len(s.matches) == 4
    scores = np.array([m.score for m in s.matches])
    assert scores.min() >= 0.95 * scores.max(), scores
    symmetric = [lie.from_xytheta(0, 0, q * math.pi / 2) @ T_true for q in range(4)]
    found = set()
    for m in s.matches:
        errs = [lie.pose_error(m.T, U) for U in symmetric]
        q = int(np.argmin([e[0] for e in errs]))
        assert errs[q][0] <= 2 * s.resolution and math.radians(errs[q][1]) <= 2 * s.angular_step, errs[q]
        found.add(q)
    assert found == {0, 1, 2, 3}
    headings = sorted(heading(m.T) % (2 * math.pi) for m in s.matches)
    np.testing.assert_allclose(np.diff(headings), math.pi / 2, atol=2 * s.angular_step)


# ----------------------------------------------------------------------------- 5. translation only
def test_translation_only_search():
    rng = np.random.default_rng(11)
    target = room_2d(0.03)
    center = lie.from_xytheta(0.0, 0.0, 0.3)
    T_true = lie.from_xytheta(0.83, -0.61, 0.3)  # the centre's heading is the true one
    source = lie.transform_points(lie.inverse(T_true), room_2d(0.08)) + rng.normal(0, 0.005, (len(room_2d(0.08)), 2))
    s = correlative_search(source, target, center, max_translation=1.0, max_rotation=0.0, resolution=0.05)
    assert s.n_poses == 41**2
    T = s.matches[0].T
    np.testing.assert_allclose(T[:2, :2], center[:2, :2], atol=1e-12)
    assert np.abs(T[:2, 2] - T_true[:2, 2]).max() <= 1.5 * s.resolution
    S, _ = brute_force(source, target, center, s, 1.0)
    assert s.matches[0].score == pytest.approx(S.max(), abs=1e-12)


def test_rotation_window_is_a_full_circle_from_pi_on():
    rng = np.random.default_rng(5)
    target = rng.uniform(-2, 2, (50, 2))
    source = lie.transform_points(lie.from_xytheta(0.1, 0.0, 2.5), target)
    a, b = (correlative_search(source, target, max_translation=0.3, max_rotation=m, resolution=0.1)
            for m in (math.pi, math.inf))
    assert a.n_poses == b.n_poses and a.matches[0].score == b.matches[0].score
    np.testing.assert_array_equal(a.matches[0].T, b.matches[0].T)


# ----------------------------------------------------------------------------- 4. bad input
GOOD = dict(max_translation=1.0, max_rotation=0.5, resolution=0.1)
PTS = np.random.default_rng(0).uniform(-2, 2, (30, 2))


@pytest.mark.parametrize("source,target,kwargs,match", [
    (PTS[:2], PTS, {}, "source has 2 finite points"),
    (np.vstack([PTS[:2], [[np.nan, 0.0], [np.inf, 1.0]]]), PTS, {}, "source has 2 finite points"),
    (PTS, np.empty((0, 2)), {}, "target has 0 finite points"),
    (PTS, np.zeros((10, 3)), {}, "target must be an"),
    (np.array([["a", "b"]] * 5), PTS, {}, "source must be"),
    (PTS, PTS, {"max_translation": 0.0}, "max_translation must be positive"),
    (PTS, PTS, {"max_translation": -1.0}, "max_translation must be positive"),
    (PTS, PTS, {"max_translation": np.nan}, "max_translation must be positive"),
    (PTS, PTS, {"max_translation": np.inf}, "max_translation must be positive"),
    (PTS, PTS, {"resolution": 0.0}, "resolution must be positive"),
    (PTS, PTS, {"resolution": -0.1}, "resolution must be positive"),
    (PTS, PTS, {"resolution": np.nan}, "resolution must be positive"),
    (PTS, PTS, {"resolution": "fine"}, "resolution must be a number"),
    (PTS, PTS, {"max_rotation": -0.1}, "max_rotation must be >= 0"),
    (PTS, PTS, {"max_rotation": np.nan}, "max_rotation must be >= 0"),
    (PTS, PTS, {"sigma": 0.0}, "sigma must be positive"),
    (PTS, PTS, {"keep": 0.0}, "keep must be"),
    (PTS, PTS, {"keep": 1.5}, "keep must be"),
    (PTS, PTS, {"max_hypotheses": 0}, "max_hypotheses must be"),
    (PTS, PTS, {"levels": 0}, "levels must be"),
    (PTS, PTS, {"levels": 2.5}, "levels must be"),
    (PTS, PTS, {"max_points": 2}, "max_points must be"),
    (PTS, PTS, {"separation": (-1.0, 0.1)}, "separation must be"),
    (PTS, PTS, {"separation": (0.5,)}, "separation must be"),
    (PTS, PTS, {"separation": "far"}, "separation must be"),
    (PTS, PTS, {"center": np.diag([2.0, 2.0, 1.0])}, "center must be a rigid"),
    (PTS, PTS, {"center": np.eye(4)}, "center must be a rigid"),
    (PTS, PTS, {"max_translation": 500.0, "resolution": 0.01}, r"grid of [\d,]+ cells"),
])
def test_bad_input_raises_registration_error(source, target, kwargs, match):
    args = {**GOOD, **kwargs}
    center = args.pop("center", None)
    with pytest.raises(RegistrationError, match=match) as exc:
        correlative_search(source, target, center, **args)
    assert "\n" not in str(exc.value)


def test_max_points_that_leaves_too_few_cells_raises():
    src = np.array([[1.0, 1.0], [1.01, 1.01], [1.02, 1.0], [1.0, 1.02]])  # one 5 cm cell
    with pytest.raises(RegistrationError, match="grid cells"):
        correlative_search(src, PTS, max_points=3, **{**GOOD, "resolution": 0.05})
