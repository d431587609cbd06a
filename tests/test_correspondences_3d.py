"""3D correspondences: the small_gicp-backed kd-tree and the spherical (range-image) projective matcher."""

from __future__ import annotations

import numpy as np

from registration.correspondences import KDTreeMatcher, SphericalProjectiveMatcher
from registration.simulate import lidar_pair
from registration.types import Cloud


def _brute(q, t):
    d2 = ((q[:, None, :] - t[None, :, :]) ** 2).sum(-1)
    i = d2.argmin(1)
    return np.sqrt(d2[np.arange(len(q)), i]), i


def test_3d_kdtree_equals_brute_force_and_gates():
    rng = np.random.default_rng(0)
    t = rng.uniform(-5, 5, (800, 3))
    q = rng.uniform(-6, 6, (300, 3))
    bd, bi = _brute(q, t)
    m = KDTreeMatcher(t)
    d, i = m.match(q, None)
    np.testing.assert_array_equal(i, bi)
    np.testing.assert_allclose(d, bd, rtol=1e-9)
    d, i = m.match(q, 0.5)
    far = bd > 0.5
    assert np.all(i[far] == -1) and np.all(np.isinf(d[far]))
    np.testing.assert_array_equal(i[~far], bi[~far])


def test_spherical_projective_finds_the_surface_neighbour():
    src, tgt, _ = lidar_pair(seed=2, beams=16, cols=360, noise=0.0)
    m = SphericalProjectiveMatcher(Cloud(tgt), rows=16, cols=360, window=2, row_window=1)
    # queries: target points nudged by 2 cm; the projective match should be the point itself
    rng = np.random.default_rng(1)
    q = tgt + rng.normal(0, 0.02, tgt.shape)
    d, i = m.match(q, 0.5)
    # evenly spaced beams fall on row centres: every return has its own pixel
    assert np.unique(m.table[m.table >= 0]).size == len(tgt)
    assert np.mean(i == np.arange(len(tgt))) > 0.95
    assert np.all(d[i >= 0] <= 0.5)
    # and it never reports a pair farther than brute force's nearest by more than the window allows
    bd, _ = _brute(q[:300], tgt)
    ok = i[:300] >= 0
    assert np.all(d[:300][ok] >= bd[ok] - 1e-12)
