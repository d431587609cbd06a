"""Unit tests of registration.weighting: kernel weights, MAD scale, trimming, normal gate."""

from __future__ import annotations

import numpy as np
import pytest

from registration.weighting import KERNELS as KERNEL_REGISTRY
from registration.weighting import kernel_weights, mad_scale, normal_gate, trim

KERNELS = [k for k in KERNEL_REGISTRY.names() if k != "none"]

# rho(r) from the table in registration/weighting/kernels.py; the IRLS weight is w = rho'(r) / r
RHO = {
    "huber": lambda r, c: np.where(np.abs(r) <= c, r**2 / 2, c * np.abs(r) - c**2 / 2),
    "cauchy": lambda r, c: c**2 / 2 * np.log1p((r / c) ** 2),
    "geman_mcclure": lambda r, c: (r**2 / 2) / (1 + (r / c) ** 2),
    "tukey": lambda r, c: np.where(np.abs(r) <= c, c**2 / 6 * (1 - (1 - (r / c) ** 2) ** 3), c**2 / 6),
    "welsch": lambda r, c: c**2 / 2 * (1 - np.exp(-((r / c) ** 2))),
    "fair": lambda r, c: c**2 * (np.abs(r) / c - np.log1p(np.abs(r) / c)),
}


# (kernel, r, expected weight) with scale c = 2
EXACT = [
    ("huber", 0.0, 1.0),
    ("huber", 1.0, 1.0),
    ("huber", 2.0, 1.0),  # |r| <= c is quadratic
    ("huber", 4.0, 0.5),  # c / |r|
    ("huber", -8.0, 0.25),
    ("cauchy", 0.0, 1.0),
    ("cauchy", 2.0, 0.5),  # 1 / (1 + 1)
    ("cauchy", -4.0, 0.2),  # 1 / (1 + 4)
    ("cauchy", 1.0, 0.8),  # 1 / (1 + 1/4)
    ("geman_mcclure", 0.0, 1.0),
    ("geman_mcclure", 2.0, 0.25),  # 1 / (1 + 1)^2
    ("geman_mcclure", 4.0, 1.0 / 25.0),
    ("geman_mcclure", -1.0, 0.64),  # 1 / (5/4)^2
    ("tukey", 0.0, 1.0),
    ("tukey", 1.0, 0.5625),  # (1 - 1/4)^2
    ("tukey", -1.0, 0.5625),
    ("tukey", 2.0, 0.0),
    ("tukey", 2.0 + 1e-9, 0.0),
    ("tukey", 50.0, 0.0),
    ("welsch", 0.0, 1.0),
    ("welsch", 2.0, np.exp(-1.0)),
    ("welsch", 4.0, np.exp(-4.0)),
    ("welsch", -1.0, np.exp(-0.25)),
    ("fair", 0.0, 1.0),
    ("fair", 2.0, 0.5),  # 1 / (1 + 1)
    ("fair", -6.0, 0.25),  # 1 / (1 + 3)
]


@pytest.mark.parametrize(("kernel", "r", "expected"), EXACT)
def test_kernel_weight_exact_points(kernel, r, expected):
    w = kernel_weights(np.array([r]), kernel, 2.0)
    assert w.shape == (1,)
    assert w[0] == pytest.approx(expected, rel=1e-14, abs=1e-15)


def test_kernel_none_is_all_ones():
    r = np.array([0.0, -3.0, 1e9, 0.5])
    np.testing.assert_array_equal(kernel_weights(r, "none", 1.0), np.ones(4))


def test_unknown_kernel_raises():
    with pytest.raises(ValueError):
        kernel_weights(np.array([1.0]), "bisquare", 1.0)


@pytest.mark.parametrize("kernel", KERNELS)
def test_weights_in_unit_interval_symmetric_and_non_increasing(kernel):
    rng = np.random.default_rng(5)
    r = np.concatenate([[0.0, 1e-300, 1e30], rng.standard_cauchy(2000) * 0.3, rng.normal(size=200)])
    for c in (1e-3, 0.05, 1.0, 40.0):
        w = kernel_weights(r, kernel, c)
        assert w.shape == r.shape
        assert np.all(np.isfinite(w))
        assert np.all((w >= 0.0) & (w <= 1.0))
        np.testing.assert_array_equal(w, kernel_weights(-r, kernel, c))
        a = np.sort(np.abs(r))
        ws = kernel_weights(a, kernel, c)
        assert np.all(np.diff(ws) <= 0.0), "a larger residual must never get a larger weight"
        assert kernel_weights(np.array([0.0]), kernel, c)[0] == 1.0


@pytest.mark.parametrize("kernel", KERNELS)
def test_weight_is_psi_over_r_of_the_tabled_rho(kernel):
    """w(r) = rho'(r) / r, with rho'(r) by central differences (h = 1e-6: error ~1e-10 relative)."""
    c = 0.7
    r = np.array([-2.5, -0.9, -0.3, 0.05, 0.4, 0.69, 0.71, 1.3, 3.0])
    h = 1e-6
    psi = (RHO[kernel](r + h, c) - RHO[kernel](r - h, c)) / (2 * h)
    np.testing.assert_allclose(kernel_weights(r, kernel, c), psi / r, rtol=1e-7, atol=1e-9)


def test_tukey_zero_beyond_scale():
    c = 0.3
    r = np.linspace(-3.0, 3.0, 6001)
    w = kernel_weights(r, "tukey", c)
    assert np.all(w[np.abs(r) >= c] == 0.0)
    assert np.all(w[np.abs(r) < c * (1 - 1e-9)] > 0.0)


# ---------------------------------------------------------------------------------------------- MAD scale


@pytest.mark.parametrize("kernel", KERNELS)
def test_mad_scale_recovers_gaussian_sigma(kernel):
    # median(|r|) of N(0, sigma) is 0.6745 sigma; with N = 1e5 its standard error is
    # 1 / (2 sqrt(N) f(m)) = 0.0018 sigma (f = density of |r| at the median), i.e. 0.26 % of the
    # median: a 2 % tolerance is ~8 standard errors.
    rng = np.random.default_rng(11)
    sigma = 0.037
    r = rng.normal(0.0, sigma, 100_000)
    assert mad_scale(r, kernel) == pytest.approx(KERNEL_REGISTRY.get(kernel).tuning * sigma, rel=0.02)


def test_mad_scale_exact_small_case():
    # |r| = 1, 2, 3, 4, 5 -> median 3 -> sigma = 1.4826 * 3; huber scale = 1.345 * sigma
    r = np.array([-5.0, 1.0, -2.0, 4.0, 3.0])
    assert mad_scale(r, "huber") == pytest.approx(1.345 * 1.482602218505602 * 3.0, rel=1e-12)
    # signs do not matter (zero-centred MAD)
    assert mad_scale(np.abs(r), "cauchy") == mad_scale(r, "cauchy")


def test_mad_scale_ignores_a_minority_of_outliers():
    rng = np.random.default_rng(12)
    r = rng.normal(0.0, 0.01, 10_000)
    clean = mad_scale(r, "huber")
    r[:2000] = 100.0  # 20 % gross outliers move the median only modestly
    assert mad_scale(r, "huber") < 1.5 * clean


def test_mad_scale_floor_respected():
    r = np.full(100, 1e-6)
    assert mad_scale(r, "huber", floor=0.005) == 0.005
    assert mad_scale(r, "huber", floor=0.0) == pytest.approx(1.345 * 1.482602218505602e-6, rel=1e-12)
    # a scale above the floor is returned as is
    big = np.full(100, 1.0)
    assert mad_scale(big, "tukey", floor=0.005) == pytest.approx(4.6851 * 1.482602218505602, rel=1e-12)


def test_mad_scale_degenerate_inputs_stay_positive():
    assert mad_scale(np.zeros(10), "huber") > 0.0
    assert mad_scale(np.array([]), "huber") > 0.0
    assert mad_scale(np.array([]), "huber", floor=0.2) == 0.2


# ---------------------------------------------------------------------------------------------- trim


@pytest.mark.parametrize(("K", "ratio"), [(100, 0.9), (100, 0.5), (11, 0.55), (37, 0.75), (1000, 0.25), (8, 0.5)])
def test_trim_keeps_exactly_floor_ratio_k_smallest(K, ratio):
    rng = np.random.default_rng(K)
    candidates = np.sort(rng.choice(10 * K, size=K, replace=False))  # source indices, not 0..K-1
    distances = rng.uniform(0.0, 1.0, K)
    kept = trim(candidates, distances, ratio)
    k = int(np.floor(ratio * K))
    assert kept.size == k
    np.testing.assert_array_equal(kept, np.sort(candidates[np.argsort(distances)[:k]]))
    assert np.all(np.diff(kept) > 0), "returned in increasing order"


def test_trim_keeps_everything_at_ratio_one_or_few_pairs():
    c = np.array([3, 5, 9, 12])
    d = np.array([0.4, 0.1, 0.3, 0.2])
    np.testing.assert_array_equal(trim(c, d, 1.0), c)
    np.testing.assert_array_equal(trim(c[:3], d[:3], 0.1), c[:3])  # K <= min_keep


def test_trim_min_keep():
    c = np.arange(10) * 2
    d = np.arange(10, 0, -1).astype(float)  # largest distance first
    kept = trim(c, d, 0.1)  # floor(1.0) = 1 < min_keep = 3
    np.testing.assert_array_equal(kept, [14, 16, 18])
    np.testing.assert_array_equal(trim(c, d, 0.1, min_keep=1), [18])


# ---------------------------------------------------------------------------------------------- normal gate


def _unit_angle(deg):
    a = np.deg2rad(np.asarray(deg, dtype=float))
    return np.column_stack([np.cos(a), np.sin(a)])


def test_normal_gate_2d_angles():
    ref = np.tile([1.0, 0.0], (6, 1))
    tgt = _unit_angle([0.0, 29.9, 30.1, 45.0, 89.0, -29.9])
    np.testing.assert_array_equal(normal_gate(ref, tgt, 30.0), [True, True, False, False, False, True])


def test_normal_gate_accepts_flipped_normals():
    ref = np.tile([1.0, 0.0], (4, 1))
    # 180 deg (a flipped normal), 180 - 29.9 deg (29.9 deg unoriented), 180 - 30.1 deg, and 180 + 20 deg
    tgt = _unit_angle([180.0, 150.1, 149.9, 200.0])
    np.testing.assert_array_equal(normal_gate(ref, tgt, 30.0), [True, True, False, True])
    np.testing.assert_array_equal(normal_gate(-ref, tgt, 30.0), [True, True, False, True])


def test_normal_gate_3d():
    rng = np.random.default_rng(3)
    n = rng.normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    # rotate each normal by a known angle about a perpendicular axis
    ang = rng.uniform(0.0, 180.0, 200)
    perp = np.cross(n, rng.normal(size=(200, 3)))
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    a = np.deg2rad(ang)[:, None]
    m = np.cos(a) * n + np.sin(a) * perp
    unoriented = np.minimum(ang, 180.0 - ang)
    far = np.abs(unoriented - 20.0) > 1e-6  # stay clear of the boundary itself
    got = normal_gate(n, m, 20.0)
    np.testing.assert_array_equal(got[far], (unoriented <= 20.0)[far])
    assert got.any() and not got.all()
