"""The compiled projective matchers (``_core.BeamMatcher`` / ``_core.RangeImageMatcher``) against the numpy code.

Each case builds the Python matcher twice, with the compiled core and with ``REGISTRATION_PURE_PYTHON=1``
(``core`` None: exactly the numpy code), and requires the same ``(dist, idx)``: indices exactly,
distances to 1e-12 (they agree bit for bit where numpy's arctan2 / arcsin loops are handed over).
"""

from __future__ import annotations

import numpy as np
import pytest

from registration import Cloud, compiled, lie
from registration.correspondences import ProjectiveMatcher, SphericalProjectiveMatcher
from registration.io.scans2d import odometry_T_target_source, parse_log, scan_to_cloud
from registration.simulate import lidar_pair, simulate_lidar_scan

_CORE = compiled.core()
pytestmark = pytest.mark.skipif(_CORE is None or not hasattr(_CORE, "BeamMatcher"),
                                reason="the compiled core (projective part) is not built")


def _pair(monkeypatch, cls, target: Cloud, **kw):
    """The matcher with the compiled core, and the numpy one (built under REGISTRATION_PURE_PYTHON=1)."""
    fast = cls(target, **kw)
    with monkeypatch.context() as mp:
        mp.setenv(compiled.PURE_ENV, "1")
        ref = cls(target, **kw)
    assert fast.core is not None and ref.core is None
    return fast, ref


def _same(fast, ref, q: np.ndarray, gate) -> tuple[np.ndarray, np.ndarray]:
    d1, i1 = fast.match(q, gate)
    with np.errstate(invalid="ignore"):  # NaN queries: numpy's float -> int cast warns
        d0, i0 = ref.match(q, gate)
    assert i1.dtype == np.int64 and d1.dtype == np.float64 and i1.shape == d1.shape == (len(q),)
    np.testing.assert_array_equal(i1, i0)
    np.testing.assert_allclose(d1, d0, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.isinf(d1), np.isinf(d0))
    return d1, i1


def _odd_queries_2d() -> np.ndarray:
    """Queries the numpy code must handle too: at the sensor, far away, NaN, infinite."""
    return np.array([[0.0, 0.0], [1e-300, -1e-300], [1e6, -3e5], [-1e9, 1e-9], [np.nan, 1.0], [2.0, np.nan],
                     [np.inf, 0.5], [-np.inf, -np.inf], [0.0, np.inf]])


# ==================================================================================================== 2D


@pytest.fixture(scope="module")
def aces(data_dir):
    """Two consecutive scans of the bundled ACES log (180 beams of 1 deg, +-90 deg), source in the target frame."""
    log = parse_log(data_dir / "carmen-2d" / "aces.clf.bz2")
    tgt, src = scan_to_cloud(log.scan(300)), scan_to_cloud(log.scan(302))
    T = odometry_T_target_source(log.scan(302), log.scan(300))
    return tgt, src.transformed(T).points


def _fan(angle_min: float, inc: float, n: int, seed: int, origin=(0.0, 0.0)) -> Cloud:
    """An ordered scan of a wavy room: ``n`` beams from ``angle_min`` by ``inc``, 10% without return."""
    rng = np.random.default_rng(seed)
    beams = np.flatnonzero(rng.uniform(size=n) > 0.1)
    beams = np.union1d(beams, [0, n - 1])
    th = angle_min + inc * beams
    r = 4.0 + 0.8 * np.sin(2 * th + 0.3) + 0.3 * np.cos(5 * th)
    pts = np.column_stack([r * np.cos(th), r * np.sin(th)]) + np.asarray(origin)
    return Cloud(pts, ordered=True, beam_index=beams, angle_min=angle_min, angle_increment=inc)


def _around(points: np.ndarray, rng, n_far: int = 300) -> np.ndarray:
    """Near the scan (noise at several scales) and anywhere around it, incl. behind the sensor."""
    near = [points + rng.normal(0.0, s, points.shape) for s in (0.0, 0.01, 0.1, 0.5)]
    far = rng.uniform(-12.0, 12.0, (n_far, points.shape[1]))
    return np.vstack([*near, far])


@pytest.mark.parametrize("window", [0, 1, 4])
@pytest.mark.parametrize("gate", [None, 0.3, 0.0])
def test_beam_matcher_equals_numpy_on_aces(monkeypatch, aces, window, gate):
    tgt, src = aces
    fast, ref = _pair(monkeypatch, ProjectiveMatcher, tgt, window=window)
    rng = np.random.default_rng(window)
    q = np.vstack([_around(src, rng), _around(tgt.points, rng), _odd_queries_2d()])
    d, i = _same(fast, ref, q, gate)
    behind = np.array([[-3.0, 0.2], [-1.0, -0.4]])  # outside the +-90 deg fan: no beam there
    assert np.all(fast.match(behind, None)[1] == -1)
    if gate == 0.0:
        assert np.all(d[i >= 0] == 0.0)  # the gate keeps dist <= max_distance


@pytest.mark.parametrize(("angle_min", "inc", "n"), [
    (-0.75 * np.pi, np.radians(0.25), 1081),  # 270 deg, 0.25 deg: a Hokuyo UTM-30LX
    (0.5 * np.pi, -np.pi / 360, 361),         # clockwise sweep
    (-np.pi, 2 * np.pi / 720, 720),           # full circle, seam at +-pi
    (0.0, 2 * np.pi / 500, 500),              # full circle, beam 0 forward
    (-1.0, 0.013, 97),                        # a fov whose circle is not a whole number of beams
])
@pytest.mark.parametrize("gate", [None, 0.25])
def test_beam_matcher_equals_numpy_on_fans(monkeypatch, angle_min, inc, n, gate):
    origin = (0.4, -0.7)
    scan = _fan(angle_min, inc, n, seed=n, origin=origin)
    rng = np.random.default_rng(n)
    for window in (0, 3):
        fast, ref = _pair(monkeypatch, ProjectiveMatcher, scan, window=window, sensor_origin=origin)
        _same(fast, ref, np.vstack([_around(scan.points, rng), _odd_queries_2d()]), gate)


def test_beam_matcher_on_half_beam_bearings(monkeypatch, aces):
    """Queries exactly half-way between two beams: which beam they round to is decided in the last
    bit of arctan2, so the compiled matcher uses numpy's own arctan2 loop."""
    tgt, _ = aces
    fast, ref = _pair(monkeypatch, ProjectiveMatcher, tgt, window=1)
    if not fast.core.numpy_trig:
        pytest.skip("numpy's arctan2 loop is not available (ufunc._get_strided_loop): C library's in use")
    rng = np.random.default_rng(7)
    k = rng.integers(0, 180, 20000)
    th = tgt.angle_min + (k + 0.5) * tgt.angle_increment
    r = rng.uniform(0.5, 20.0, k.size)
    _same(fast, ref, np.column_stack([r * np.cos(th), r * np.sin(th)]), None)


# ==================================================================================================== 3D


@pytest.fixture(scope="module")
def lidar():
    """A simulated 32 x 512 spinning-LiDAR pair, the source in the target frame."""
    src, tgt, T = lidar_pair(seed=3, beams=32, cols=512)
    return Cloud(tgt), src @ T[:3, :3].T + T[:3, 3]


def _odd_queries_3d() -> np.ndarray:
    """At the sensor, straight up / down (off the image's rows), far, NaN, infinite."""
    return np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 5.0], [0.0, 0.0, -5.0], [1.0, 0.0, 40.0], [3.0, 2.0, -30.0],
                     [1e7, -2e7, 1e3], [np.nan, 0.0, 1.0], [1.0, 1.0, np.nan], [np.inf, 0.0, 0.0],
                     [0.0, -np.inf, np.inf], [1e-300, 0.0, -1e-300]])


@pytest.mark.parametrize(("rows", "cols", "window", "row_window"), [
    (32, 512, 2, 1),   # the sensor's own grid
    (32, 512, 0, 0),
    (24, 400, 3, 2),   # coarser than the sensor: several returns per pixel, the nearest kept
    (48, 900, 1, 1),
])
@pytest.mark.parametrize("gate", [None, 0.5])
def test_range_image_matcher_equals_numpy(monkeypatch, lidar, rows, cols, window, row_window, gate):
    tgt, src = lidar
    fast, ref = _pair(monkeypatch, SphericalProjectiveMatcher, tgt, rows=rows, cols=cols, window=window,
                      row_window=row_window)
    np.testing.assert_array_equal(fast.table, ref.table)
    rng = np.random.default_rng(rows + cols)
    some = tgt.points[::7]
    q = np.vstack([src + rng.normal(0.0, 0.05, src.shape), some + rng.normal(0.0, 0.3, some.shape),
                   rng.uniform(-60.0, 60.0, (2000, 3)), _odd_queries_3d()])
    _same(fast, ref, q, gate)
    # above the highest beam / below the lowest: rows off the image hold no candidate
    off = np.array([[5.0, 0.0, 20.0], [-4.0, 3.0, 30.0], [2.0, 1.0, -60.0]])
    assert np.all(fast.match(off, None)[1] == -1)


def test_range_image_matcher_64x1024_with_sensor_origin(monkeypatch):
    """A full-size 64 x 1024 scan, the target shifted (the sensor not at the origin of the points);
    the queries: the scan itself moved by 0.5 m and 2 deg, with noise."""
    tgt = simulate_lidar_scan(np.eye(4), beams=64, cols=1024, seed=5)
    shift = np.array([0.3, -1.2, 0.5])
    fast, ref = _pair(monkeypatch, SphericalProjectiveMatcher, Cloud(tgt + shift), rows=64, cols=1024,
                      sensor_origin=shift)
    T = lie.exp(np.array([0.5, 0.1, 0.0, 0.0, 0.0, np.radians(2.0)]))
    q = tgt @ T[:3, :3].T + T[:3, 3] + shift + np.random.default_rng(5).normal(0.0, 0.02, tgt.shape)
    for gate in (None, 1.0):
        _same(fast, ref, q, gate)


# ============================================================================================== contract


def test_core_objects_and_contract(monkeypatch, aces, lidar):
    tgt2, src2 = aces
    tgt3, src3 = lidar
    m2 = ProjectiveMatcher(tgt2)
    m3 = SphericalProjectiveMatcher(tgt3, rows=32, cols=512)
    for m, d, src in ((m2, 2, src2), (m3, 3, src3)):
        assert isinstance(m.core, _CORE.Matcher)
        assert m.core.dim == d and len(m.core) == len(m.points)
        dist, idx = m.core.match(np.zeros((0, d)), None)
        assert dist.shape == idx.shape == (0,) and idx.dtype == np.int64
        with pytest.raises(ValueError):
            m.core.match(np.zeros((3, 5 - d)), None)
        # float32, non-contiguous and list queries go through the same float64 conversion as numpy's
        q = np.asfortranarray(src[:50])
        np.testing.assert_array_equal(m.match(q, 0.5)[1], m.match(np.ascontiguousarray(q), 0.5)[1])
        np.testing.assert_array_equal(m.match(q.astype(np.float32), 0.5)[1],
                                      m.match(q.astype(np.float32).astype(float), 0.5)[1])
        # thread count never changes the answer (enough queries for a team)
        big = np.resize(src, (5000, d)) + np.random.default_rng(d).normal(0, 0.05, (5000, d))
        for a, b in zip(m.core.match(big, 0.5, 1), m.core.match(big, 0.5, 2), strict=True):
            np.testing.assert_array_equal(a, b)
    monkeypatch.setenv(compiled.PURE_ENV, "1")
    assert ProjectiveMatcher(tgt2).core is None and SphericalProjectiveMatcher(tgt3).core is None


def test_c_library_trigonometry_fallback(aces, lidar):
    """Without numpy's loops (``numpy_trig=False``) the C library's trigonometry: the same matches on
    ordinary queries (the two differ in the last bit only, which rarely moves a beam)."""
    tgt2, src2 = aces
    tgt3, src3 = lidar
    m2 = ProjectiveMatcher(tgt2, window=4)
    libm2 = _CORE.BeamMatcher(m2.points, m2.origin, m2.angle_min, m2.sign, m2.inc, m2.table, m2.offsets,
                              numpy_trig=False)
    m3 = SphericalProjectiveMatcher(tgt3, rows=32, cols=512)
    libm3 = _CORE.RangeImageMatcher(m3.points, m3.origin, m3.table, m3.el_min, m3.el_scale, m3.dr, m3.dc,
                                    numpy_trig=False)
    assert not libm2.numpy_trig and not libm3.numpy_trig
    assert m2.core.numpy_trig == m3.core.numpy_trig == hasattr(np.arctan2, "_get_strided_loop")
    rng = np.random.default_rng(11)
    for m, libm, src in ((m2, libm2, src2), (m3, libm3, src3)):
        q = src + rng.normal(0.0, 0.05, src.shape)
        for a, b in zip(libm.match(q, 0.5), m.core.match(q, 0.5), strict=True):
            np.testing.assert_array_equal(a, b)


def test_constructor_checks():
    pts = np.array([[1.0, 0.0], [0.0, 1.0]])
    table = np.array([0, 1, -1, -1], dtype=np.int64)
    off = np.arange(-1, 2)
    _CORE.BeamMatcher(pts, np.zeros(2), 0.0, 1.0, np.pi / 2, table, off)
    for bad in (dict(table=np.array([0, 2], dtype=np.int64)), dict(inc=0.0), dict(sign=0.5),
                dict(offsets=np.zeros(0, np.int64)), dict(points=np.zeros((0, 2))), dict(origin=np.zeros(3))):
        kw = dict(points=pts, origin=np.zeros(2), angle_min=0.0, sign=1.0, inc=np.pi / 2, table=table, offsets=off)
        kw.update(bad)
        with pytest.raises(ValueError):
            _CORE.BeamMatcher(**kw)
    with pytest.raises(ValueError):
        _CORE.RangeImageMatcher(np.ones((2, 3)), np.zeros(3), np.zeros((2, 2), np.int64), 0.0, 1.0,
                                np.zeros(2, np.int64), np.zeros(3, np.int64))
