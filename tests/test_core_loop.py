"""The compiled level loop (``_core.run_level``, src/core/loop.cpp) gives the numpy loop's numbers.

Every configuration runs twice on the same inputs through the public API, once with the compiled
core and once with ``REGISTRATION_PURE_PYTHON=1`` (the numpy loop, the reference): the poses agree
to 1e-9, the histories have the same length, stop reasons and inlier counts, and their costs,
steps and kernel scales agree to 1e-9 relative. The core run must actually have gone through
``_core.run_level`` (counted).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import registration as reg
from registration import compiled, lie
from registration.config import resolve_config
from registration.icp import ICP
from registration.simulate import degenerate_offset, degenerate_scene
from registration.weighting import KERNELS

CORE = compiled.core()
pytestmark = pytest.mark.skipif(CORE is None or not hasattr(CORE, "run_level"),
                                reason="the compiled core (with its loop) is not built")

KERNEL_NAMES = ("none", "huber", "cauchy", "geman_mcclure", "tukey", "welsch", "fair")


# ----------------------------------------------------------------------------- helpers
def _close(a: float | None, b: float | None, rtol: float = 1e-9, atol: float = 1e-13) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return math.isclose(a, b, rel_tol=rtol, abs_tol=atol)


def assert_same(a: reg.Result, b: reg.Result) -> None:
    """``a`` (core) and ``b`` (numpy) agree: pose to 1e-9, history exactly in counts, 1e-9 in values."""
    dp = float(np.abs(a.T_target_source - b.T_target_source).max())
    assert dp <= 1e-9, dp
    assert a.stop_reason == b.stop_reason
    assert a.iterations == b.iterations
    assert len(a.history) == len(b.history)
    for i, (ra, rb) in enumerate(zip(a.history, b.history, strict=True)):
        assert ra.level == rb.level, i
        assert ra.n_inliers == rb.n_inliers, (i, ra, rb)
        assert _close(ra.cost, rb.cost), (i, ra.cost, rb.cost)
        assert _close(ra.step_translation, rb.step_translation), (i, ra, rb)
        assert _close(ra.step_rotation, rb.step_rotation), (i, ra, rb)
        assert _close(ra.kernel_scale, rb.kernel_scale), (i, ra.kernel_scale, rb.kernel_scale)


@pytest.fixture
def both(monkeypatch):
    """``both(fn)``: ``fn()`` with the core (counting its ``run_level`` calls) and with the numpy
    loop; asserts they agree and returns the two results."""

    def run(fn):
        calls = []
        real = CORE.run_level

        def counted(*args, **kwargs):
            calls.append(1)
            return real(*args, **kwargs)

        monkeypatch.delenv(compiled.PURE_ENV, raising=False)
        monkeypatch.setattr(CORE, "run_level", counted)
        a = fn()
        monkeypatch.setattr(CORE, "run_level", real)
        assert calls, "the compiled loop did not run"
        monkeypatch.setenv(compiled.PURE_ENV, "1")
        b = fn()
        monkeypatch.delenv(compiled.PURE_ENV)
        assert_same(a, b)
        return a, b

    return run


def jittered_2d(n: int, seed: int) -> np.ndarray:
    """A closed, non-symmetric curve with 3 mm jitter (no exact nearest-neighbour ties)."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, 2.0 * np.pi, n))
    r = 3.0 + 0.5 * np.sin(5.0 * t) + 0.2 * np.cos(2.0 * t)
    return np.column_stack([r * np.cos(t), r * np.sin(t)]) + rng.normal(0.0, 0.003, (n, 2))


def jittered_3d(n: int, seed: int) -> np.ndarray:
    """A bumpy closed surface with 3 mm jitter."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1)[:, None]
    p *= (1.0 + 0.3 * p[:, :1] ** 2 + 0.2 * np.sin(3.0 * p[:, 1:2]))
    return 2.0 * p + rng.normal(0.0, 0.003, (n, 3))


def random_motion(d: int, rng: np.random.Generator, t: float, deg: float) -> np.ndarray:
    if d == 2:
        return lie.exp(np.r_[rng.uniform(-t, t, 2), np.radians(rng.uniform(-deg, deg))])
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return lie.exp(np.r_[rng.uniform(-t, t, 3), axis * np.radians(rng.uniform(0.0, deg))])


def synthetic_pair(d: int, seed: int, n: int = 500) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(source, target, T)`` with ``target ~ T source``: independent subsets of one jittered cloud."""
    rng = np.random.default_rng(seed + 100)
    full = jittered_2d(2 * n, seed) if d == 2 else jittered_3d(2 * n, seed)
    T = random_motion(d, rng, 0.1, 4.0)
    perm = rng.permutation(len(full))
    tgt = full[perm[:n]]
    src_world = full[perm[n // 2: n // 2 + n]] + rng.normal(0.0, 0.002, (n, d))
    src = (src_world - T[:d, d]) @ T[:d, :d]  # T maps the source frame into the target's
    return src, tgt, T


VARIANTS_2D = ("point_to_point", "point_to_line", "gicp")
VARIANTS_3D = ("point_to_point", "point_to_plane", "gicp")
SCALES = [(k, None) for k in KERNEL_NAMES] + [(k, 0.05) for k in KERNEL_NAMES if k != "none"]


# ----------------------------------------------------------------------------- the grid
@pytest.mark.parametrize(("kernel", "scale"), SCALES)
@pytest.mark.parametrize("variant", VARIANTS_2D)
def test_every_variant_and_kernel_2d(both, variant, kernel, scale):
    src, tgt, _ = synthetic_pair(2, seed=1)
    both(lambda: reg.align(src, tgt, variant=variant, kernel=kernel, kernel_scale=scale))


@pytest.mark.parametrize(("kernel", "scale"), SCALES)
@pytest.mark.parametrize("variant", VARIANTS_3D)
def test_every_variant_and_kernel_3d(both, variant, kernel, scale):
    src, tgt, _ = synthetic_pair(3, seed=2, n=400)
    both(lambda: reg.align(src, tgt, variant=variant, kernel=kernel, kernel_scale=scale))


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("d", [2, 3])
def test_random_motions(both, d, seed):
    """Random SE(2) / SE(3) motions of jittered clouds, each variant on its recommended options."""
    src, tgt, T = synthetic_pair(d, seed=10 + seed, n=400)
    rng = np.random.default_rng(seed)
    init = random_motion(d, rng, 0.05, 2.0) @ T
    for variant in (VARIANTS_2D if d == 2 else VARIANTS_3D):
        a, _ = both(lambda v=variant: reg.align(src, tgt, variant=v, init=init))
        assert a.converged


# ----------------------------------------------------------------------------- gates, trimming
@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("options", [
    {"trim_ratio": 0.7},
    {"normal_gate_deg": 30.0},
    {"mutual": True},
    {"mutual": True, "trim_ratio": 0.8, "normal_gate_deg": 45.0, "max_correspondence_distance": 0.3},
    {"max_correspondence_distance": None, "kernel": "none"},
])
def test_gates_and_trimming(both, d, options):
    src, tgt, _ = synthetic_pair(d, seed=3, n=400)
    variants = VARIANTS_2D if d == 2 else VARIANTS_3D
    for variant in variants:
        both(lambda v=variant: reg.align(src, tgt, variant=v, **options))


# ----------------------------------------------------------------------------- degeneracy, priors
@pytest.mark.parametrize("variant", VARIANTS_2D)
def test_degenerate_corridor(both, variant):
    """The degeneracy-aware step (solution remapping; point-to-point through its geometry Hessian)."""
    src, tgt, T = degenerate_scene("corridor", n=800, seed=0)
    init = degenerate_offset("corridor") @ T
    a, _ = both(lambda: reg.align(src, tgt, variant=variant, init=init))
    assert a.converged
    # and without remapping: the minimum-norm step
    both(lambda: reg.align(src, tgt, variant=variant, init=init, remap_degenerate=False))


@pytest.mark.parametrize("variant", VARIANTS_3D)
def test_degenerate_floor(both, variant):
    src, tgt, T = degenerate_scene("floor", n=2000, seed=1)
    init = degenerate_offset("floor") @ T
    both(lambda: reg.align(src, tgt, variant=variant, init=init))


@pytest.mark.parametrize("d", [2, 3])
def test_tikhonov_and_prior_pose(both, d):
    src, tgt, T = synthetic_pair(d, seed=4, n=400)
    k = lie.dof(d)
    rng = np.random.default_rng(4)
    prior_pose = random_motion(d, rng, 0.02, 1.0) @ T
    info = np.diag(rng.uniform(10.0, 200.0, k))
    for variant in (VARIANTS_2D if d == 2 else VARIANTS_3D):
        both(lambda v=variant: reg.align(src, tgt, variant=v, tikhonov=5.0))
        both(lambda v=variant: reg.align(src, tgt, variant=v, prior_pose=prior_pose, prior_information=info))
        both(lambda v=variant: reg.align(src, tgt, variant=v, tikhonov=2.0, prior_pose=prior_pose,
                                         prior_information=info))
    # the corridor with a Tikhonov term: the truncated solve with the prior's own terms
    csrc, ctgt, cT = degenerate_scene("corridor", n=800, seed=2)
    if d == 2:
        both(lambda: reg.align(csrc, ctgt, variant="point_to_line", init=degenerate_offset("corridor") @ cT,
                               tikhonov=1.0))


# ----------------------------------------------------------------------------- pyramids
def test_voxel_pyramid_3d(both):
    src, tgt, _ = synthetic_pair(3, seed=5, n=3000)
    for variant in VARIANTS_3D:
        both(lambda v=variant: reg.align(src, tgt, variant=v, voxel_size=[0.4, 0.2, 0.1],
                                         max_correspondence_distance=0.3))


def test_stride_pyramid_2d(both):
    src, tgt, _ = synthetic_pair(2, seed=6, n=800)
    pyramid = [{"stride": 4, "max_correspondence_distance": 1.0}, {"stride": 2}]
    for variant in VARIANTS_2D:
        a, _ = both(lambda v=variant: reg.align(src, tgt, variant=v, pyramid=pyramid))
        assert {r.level for r in a.history} == {0, 1, 2}


# ----------------------------------------------------------------------------- real data
@pytest.fixture(scope="module")
def aces_pairs(data_dir):
    from registration.io import read_carmen, scan_to_cloud

    scans = read_carmen(data_dir / "carmen-2d/aces.clf.bz2")
    out = []
    for i in (100, 700, 1500):
        s1, s2 = scans[i], scans[i + 1]
        init = lie.inverse(s1.T_world_laser) @ s2.T_world_laser
        out.append((scan_to_cloud(s2, max_range=50.0), scan_to_cloud(s1, max_range=50.0), init))
    return out


@pytest.mark.parametrize("variant", VARIANTS_2D)
def test_aces_scans(both, aces_pairs, variant):
    for src, tgt, init in aces_pairs:
        both(lambda s=src, t=tgt, i=init: reg.align(s, t, variant=variant, init=i))


def test_lidar_pair_voxelised(both, data_dir):
    from registration.io import load_cloud

    d = data_dir / "lidar-pair"
    src, tgt = load_cloud(d / "source.ply"), load_cloud(d / "target.ply")
    for variant, opts in (("point_to_plane", {"trim_ratio": 0.9, "kernel": "huber"}), ("gicp", {})):
        cfg = resolve_config(variant=variant, voxel_size=0.5, dim=3, **opts)
        both(lambda c=cfg: ICP(c).register(src, tgt))


def test_bunny(both, data_dir):
    from registration.io import load_cloud

    d = data_dir / "bunny-pcl"
    src, tgt = load_cloud(d / "bun0.pcd"), load_cloud(d / "bun4.pcd")
    both(lambda: reg.align(src, tgt, config="partial_overlap_3d"))


# ----------------------------------------------------------------------------- hooks and tables
def test_progress_is_told_the_same_iterations(both):
    src, tgt, _ = synthetic_pair(2, seed=7, n=300)
    seen: list[list[tuple]] = []

    def run():
        calls: list[tuple] = []
        seen.append(calls)
        return reg.align(src, tgt, variant="point_to_line", pyramid=[{"stride": 2}],
                         progress=lambda *a: calls.append(a))

    a, _ = both(run)
    core_calls, numpy_calls = seen
    assert len(core_calls) == len(numpy_calls) == len(a.history)
    assert [c[:2] for c in core_calls] == [c[:2] for c in numpy_calls] == [(r.level, i) for i, r in
                                                                              enumerate(a.history)]
    assert [c[3] for c in core_calls] == [r.n_inliers for r in a.history]
    for c, n in zip(core_calls, numpy_calls, strict=True):
        assert _close(c[2], n[2])


def test_an_error_in_progress_stops_the_level(monkeypatch):
    monkeypatch.delenv(compiled.PURE_ENV, raising=False)
    src, tgt, _ = synthetic_pair(2, seed=8, n=300)

    def boom(*_):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        reg.align(src, tgt, variant="point_to_line", progress=boom)


def test_kernel_tuning_constants_match_the_registry():
    for name, tuning in CORE.KERNEL_TUNING.items():
        assert KERNELS.get(name).tuning == tuning
    assert set(CORE.KERNEL_TUNING) == {k for k in KERNELS.names() if KERNELS.get(k).tuning is not None}


def test_inspector_keeps_the_numpy_loop(monkeypatch):
    """An inspector needs every iteration's state: the numpy loop runs, with the same numbers."""
    class Recorder:  # not a NullInspector, which ICP drops
        def __init__(self):
            self.n = 0

        def on_level(self, *args, **kwargs):
            pass

        def on_iteration(self, state):
            self.n += 1

        def on_result(self, result):
            pass

    calls = []
    real = CORE.run_level
    monkeypatch.setattr(CORE, "run_level", lambda *a, **k: calls.append(1) or real(*a, **k))
    src, tgt, _ = synthetic_pair(2, seed=9, n=300)
    insp = Recorder()
    a = reg.align(src, tgt, variant="point_to_line", inspector=insp)
    assert insp.n == len(a.history) and not calls
    b = reg.align(src, tgt, variant="point_to_line")
    assert calls
    assert_same(b, a)


def test_ctrl_c_interrupts_a_long_level(monkeypatch):
    """SIGINT while the level runs (the GIL released) stops it: the core checks for signals every iteration."""
    import signal
    import threading

    monkeypatch.delenv(compiled.PURE_ENV, raising=False)
    src, tgt, _ = synthetic_pair(3, seed=11, n=3000)

    class Interrupted(Exception):
        pass

    state = {"running": True, "late": False}
    started = threading.Event()

    def handler(signum, frame):
        if state["running"]:
            raise Interrupted
        state["late"] = True  # the level ended before the signal came: nothing was interrupted

    def send():  # right after the first iteration's progress call, while the core runs the next ones
        started.wait(10.0)
        signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)

    old = signal.signal(signal.SIGINT, handler)
    sender = threading.Thread(target=send)
    sender.start()
    try:
        with pytest.raises(Interrupted):
            # tolerances 0: the level runs until its cap or an exactly repeated cost
            reg.align(src, tgt, variant="point_to_plane", max_iterations=10000, translation_tolerance=0.0,
                      rotation_tolerance=0.0, cost_tolerance=0.0, progress=lambda *a: started.set())
    except BaseException:
        state["running"] = False
        sender.join()
        signal.signal(signal.SIGINT, old)
        if state["late"]:
            pytest.skip("the level converged before the signal arrived")
        raise
    state["running"] = False
    sender.join()
    signal.signal(signal.SIGINT, old)


@pytest.mark.skipif(CORE is None or not hasattr(CORE, "BeamMatcher"), reason="no compiled projective matchers")
def test_projective_correspondences(both, aces_pairs):
    for src, tgt, init in aces_pairs[:2]:
        both(lambda s=src, t=tgt, i=init: reg.align(s, t, variant="point_to_line", init=i,
                                                     correspondence="projective"))


@pytest.mark.parametrize("variant", ["point_to_point", "point_to_line", "point_to_plane", "gicp"])
@pytest.mark.parametrize("thr", [None, 1e-3])
def test_solve_step_hook_matches_solver_step(variant, thr):
    """``_core._solve_step`` (the solve alone, no prior) against the numpy ``solver.step`` on random pairs,
    including a corridor's (degenerate along x)."""
    from registration.solvers import VARIANTS, Pairs
    from registration.solvers.base import inv_sym

    d = 3 if variant == "point_to_plane" else (2 if variant == "point_to_line" else None)
    solver = VARIANTS.get(variant).solver()
    for dim in ([d] if d else [2, 3]):
        rng = np.random.default_rng(dim)
        for scene in ("random", "corridor"):
            K = 200
            src = rng.normal(size=(K, dim))
            nrm = rng.normal(size=(K, dim))
            if scene == "corridor":  # every normal along y: nothing constrains x
                src[:, 1] = np.sign(src[:, 1]) * 1.5
                nrm[:] = 0.0
                nrm[:, 1] = 1.0
            nrm /= np.linalg.norm(nrm, axis=1)[:, None]
            tgt = src + rng.normal(0.0, 0.01, (K, dim))
            info = None
            if variant == "gicp":
                A = rng.normal(size=(K, dim, dim))
                info = inv_sym(A @ A.transpose(0, 2, 1) + 0.1 * np.eye(dim))
            w = rng.uniform(0.2, 1.0, K)
            pairs = Pairs(src, tgt, nrm, info)
            ref = solver.step(pairs, w, None, solver.residuals(pairs), thr)
            got = CORE._solve_step(variant, src, tgt, nrm, info, w, thr)
            assert (ref is None) == (got is None)
            if ref is not None:
                assert np.abs(ref - got).max() <= 1e-12, (dim, scene)


@pytest.mark.parametrize("variant", VARIANTS_3D)
def test_large_cloud_parallel_reductions(both, variant):
    """Above 8192 pairs the core's sums run on several threads (a fixed chunk order): same numbers,
    and bit-identical from run to run."""
    src, tgt, _ = synthetic_pair(3, seed=12, n=10000)
    a, _ = both(lambda: reg.align(src, tgt, variant=variant, threads=2, kernel="huber"))
    again = reg.align(src, tgt, variant=variant, threads=2, kernel="huber")
    assert np.array_equal(a.T_target_source, again.T_target_source)
