"""3D speed benchmark of ``registration`` against Open3D, small_gicp and KISS-ICP, with the issue's target ratios.

Run: ``cd /work/main && .venv/bin/python scripts/bench_3d.py`` (about 6-10 min on 2 cores;
``--quick`` for a 1-2 min smoke run: lidar-0.25 and sim-0.25 only, 2 repeats, numpy twins of
trim + Huber and GICP only; ``--help`` for options). Nothing is written; everything is printed.
The header says what the "core" rows run (``registration.compiled.status()`` with
``REGISTRATION_PURE_PYTHON`` cleared); when the compiled core is not available our native (core)
rows are printed as "not built" and the targets on them as MISS.

The script re-executes itself once with ``OMP_NUM_THREADS`` / ``OPENBLAS_NUM_THREADS`` /
``MKL_NUM_THREADS`` = ``--threads`` (BLAS reads them at import), sets
``open3d.utility.set_max_threads(--threads)`` (Open3D ignores ``OMP_NUM_THREADS``), and passes the
same count to small_gicp (``num_threads``), KISS-ICP (``max_num_threads``) and our configs
(``threads``). Default: 2 threads for everyone.

Workloads (x_target = T x_source; errors are those of ``T_ref^-1 T_est``: translation norm in m,
rotation angle in degrees)
-----------------------------------------------------------------------------------------------
* ``lidar-0.25`` / ``lidar-0.5`` / ``lidar-full``: the bundled real pair (``registration/resources/data/lidar-pair``,
  read with ``registration.io.load_cloud``), reference ``T_target_source.txt``, voxel 0.25 m,
  0.5 m, or no downsampling. The 5,107 / 5,032 (0, 0, 0) "no return" points of source / target
  stay in the clouds we hand to ``ICP.register`` (its preparation drops them, inside our prepare
  time); for the peers called directly the same test (``|p|^2 > 0`` and finite) runs inside their
  timed prepare. NB: this reference is itself uncertain: it differs from the pair's
  ``fast_gicp_relative.txt`` by 19 mm / 0.23 deg, and every method lands 0.1-0.4 deg from it, so
  errors below that level do not rank methods on the real pair.
* ``sim-0.25``: ``registration.simulate.lidar_pair(seed, beams=64, cols=1800)``: a simulated
  HDL-64-like pair (~113k points each, 1 cm range noise) 1.0 m / 0.2 m / 2 deg apart with an
  *exact* ground truth, voxel ``--sim-voxel`` (0.25 m). Accuracy comparisons mean most here.
* init ``identity`` (default) and/or ``perturbed`` (``--init``): ``T_ref @ exp(xi)`` with
  xi = (5, -3, 2 cm, 0.5, -0.3, 1.0 deg).

Methods (the ICP objects, loaded clouds and any converted inputs are built outside the timers)
----------------------------------------------------------------------------------------------
* ``ours native (core)|open3d|open3d_tensor|small_gicp``: ``ICP(resolve_config(variant=v, voxel_size=...,
  threads=n, backend=b)).register(source, target, init)`` with the variant's (backend's)
  recommended defaults, for point_to_point / point_to_plane / gicp (open3d_tensor: no gicp, and
  only at voxels >= ``--tensor-min-voxel``); small_gicp gicp with ``vgicp_resolution=--vgicp-voxel``
  (VGICP); native point_to_plane with
  ``trim_ratio=0.9, kernel="huber"``; the presets ``point_to_plane`` and
  ``gicp`` (voxels 1 / 0.5 / 0.25 m; on the 0.5 m workload scaled to 2 / 1 / 0.5 m;
  not run at full resolution, which a voxel list cannot express). The call is timed as a whole
  (``total``); a subclass of ``ICP`` defined here (no library change, no behaviour change) times
  the three public steps ``register`` is made of: ``ICP.prepare`` (drop invalid points, crop,
  centre) with every pyramid level built up front (voxel downsampling, normals, covariances, a
  backend's own features: small_gicp's normals / covariances, point clouds, tree and VGICP voxel
  map) is ``prep``; ``reg = total - prep``: the kd-tree build, the iterations and the final
  diagnostics. Of ``reg``, ``loop`` is the backend's ``run`` (our loop, or the library call plus
  its conversions and checks), ``diag`` is ``ICP.result`` (one association or the backend's own
  final system, Hessian, covariance, degeneracy, quality gates at the final pose), which the peers
  do not compute. All of these run with ``REGISTRATION_PURE_PYTHON`` removed from the environment
  (the compiled core's preparation serves the other backends too).
* ``ours native (numpy)``: the numpy-loop twin of every native configuration above (``--quick``:
  of trim + Huber and GICP only; ``--no-numpy``: none), the same configuration and inputs with
  ``REGISTRATION_PURE_PYTHON=1`` set around the timed call (``_bench_common.implementation``,
  outside the timer; the variable is read at every registration). The "core vs numpy" table gives
  the ratios and the pose difference of the warm-up runs (the numpy loop is the reference).
* ``direct, our inputs`` (for target 2): exactly the library calls our Open3D / small_gicp
  backend makes, with the same parameters, on the same prepared (centred, downsampled) points,
  normals and covariances our preparation produced (prepared outside the timer; Open3D's GICP gets
  the normals our backend derives from our covariances, its Huber point-to-plane the kernel scale
  our backend would estimate, outside the timer): Open3D ``PointCloud`` construction +
  ``registration_icp`` / ``registration_generalized_icp``; Open3D tensor ``PointCloud`` +
  ``multi_scale_icp`` with one scale (single-level workloads only); small_gicp ``align`` on the
  very objects our backend's ``prepare`` made during our preparation (so, like the backend's
  ``reg``, it excludes them). ``dT`` in the wrapper table checks it is the same work:
  the pose difference to our backend's result.
* ``Open3D`` (legacy pipelines, called as a user would, from the raw points): prepare =
  ``PointCloud`` + ``voxel_down_sample`` + ``estimate_normals(KNN(--peer-k))`` (target only for
  point-to-plane; both for GICP, whose covariances Open3D builds from the normals; none for
  point-to-point); register = ``registration_icp`` point-to-point (gate 0.5 m) / point-to-plane
  (1.0 m) and ``registration_generalized_icp`` (1.0 m), ``ICPConvergenceCriteria`` defaults
  (1e-6 / 1e-6) with ``max_iteration=--max-iter``. Legacy results report no iteration count.
  ``Open3D tensor``: ``o3d.t`` voxel_down_sample + estimate_normals (prepare), ``multi_scale_icp``
  with one scale at -1 ("as given") point-to-plane (register); only at voxels >= ``--tensor-min-voxel``
  (its radius search is pathological on dense clouds).
* ``small_gicp`` (called directly): prepare = ``voxelgrid_sampling`` + ``KdTree`` (+ target
  ``estimate_normals`` for PLANE_ICP) or ``preprocess_points`` (downsampling, normals and
  covariances, kd-tree; GICP, VGICP) with ``--peer-k`` neighbours (at full resolution
  ``PointCloud`` + ``KdTree`` + ``estimate_normals_covariances``); VGICP also builds its
  ``GaussianVoxelMap(--vgicp-voxel)`` in prepare. register = ``align`` ICP (gate 0.5 m) /
  PLANE_ICP / GICP (1.0 m) / VGICP (no gate: VGICP ignores it), small_gicp's default epsilons,
  ``max_iterations=--max-iter``. ``iters`` = ``iterations + 1`` (its field is the 0-based index of
  the last iteration), as our backend reports it.
* ``KISS-ICP``: ``KissICP(load_config(None))`` with ``mapping.voxel_size`` = the workload voxel
  (full resolution: its default 1.0 m), deskewing off, ``max_num_threads=--threads``; the target
  is registered first (untimed; it seeds the map), then the source (timed); empty timestamps.
  Its pose convention: ``last_pose`` after f0 = target, f1 = source is the pose of f1 in f0's
  frame = ``T_target_source``. A perturbed init is given as ``last_delta`` (its initial guess is
  ``last_pose @ last_delta``). ``prep`` = the invalid-point drop + its ``preprocess`` + ``voxelize``
  of the source, timed separately right after; ``reg`` = the ``register_frame`` call minus that.
  It reports no iteration count.

Timing: ``time.perf_counter``; one untimed warm-up run of every method, then ``--repeats``
repeats (>= 7 for a real measurement); every repeat visits every workload and runs its methods in
a rotated order (``interleaved``). Tables show medians. ``pts``: source / target points registered.
Before every timed run the script sleeps ``--settle`` (0.25 s): Open3D's statically linked OpenMP
runtime keeps its worker threads spinning for ~200 ms after each parallel call, and small_gicp's
libgomp threads (our kd-tree queries included) starting inside that window ran up to 10x slower
(measured: small_gicp ICP on lidar-0.25, 12 ms alone, 200 ms right after an Open3D call). The pause
removes that interference *between* methods; inside one method it stays (our preparation calls
Open3D for voxels and normals right before our loop's small_gicp kd-tree queries) because a user
pays it too. On a machine loaded by other processes, 2-thread OpenMP timings scatter widely; the
target tables also give best-run ratios (fastest run over fastest run). On this VM the pause has a
cost of its own that varies from run to run: the first 2-thread kd-tree query of the 6k-point lidar
level after 0.1-1 s idle took 0.7-6 ms (0.6-0.7 ms back to back), and a short busy "wake-up" before
each run did not remove it reliably, so ratios of methods of a few milliseconds are the least
trustworthy figures here.

Targets (measured in this run, one row per workload, PASS / MISS with the figure; "ours trim + Huber" is
our native point_to_plane with ``trim_ratio=0.9, kernel="huber"`` on the compiled core; "equal or
better accuracy" = both errors <= the peer's + 1 mm / 0.01 deg). The issue's targets are counted
on the workloads it names (``TARGET_SCOPE``), the other rows are printed for the record:
(4) end to end from the raw clouds, preparation included (``prep + reg``): ours trim + Huber
    <= 0.8x Open3D's plain ``registration_icp`` point-to-plane and <= 0.8x small_gicp PLANE_ICP,
    at equal or better accuracy; lidar-0.25.
(1) registration alone (``reg``): ours trim + Huber <= 0.6x Open3D's plain point-to-plane, at equal
    or better accuracy; lidar-0.25 and sim-0.25. (An earlier issue's target was 1.0x.)
(3) the fastest of our configurations (any backend, variant, preset, on the core; ``prep + reg``)
    whose errors are GICP-class (both <= the worse of small_gicp GICP's and VGICP's on that
    workload + 1 mm / 0.01 deg) within 1.0x small_gicp VGICP's ``prep + reg``; lidar-0.25 and
    sim-0.25. (Earlier: 1.2x.) The numpy twins are not candidates.
(2) (an earlier issue's, kept) ``reg`` of each Open3D / Open3D tensor / small_gicp backend
    configuration <= 1.10x the ``direct, our inputs`` call (wrapper overhead, diagnostics included).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from _bench_common import (
    Output,
    core_rows,
    core_status,
    environment,
    fmt_ms,
    implementation,
    interleaved,
    med,
    package_versions,
    pin_thread_env,
    timed,
    usable_cores,
    verdict,
)

REPO = Path(__file__).resolve().parents[1]
PAIR_DIR = REPO / "registration/resources/data/lidar-pair"
VARIANTS = ("point_to_point", "point_to_plane", "gicp")
PEER_GATE = {"point_to_point": 0.5, "point_to_plane": 1.0, "gicp": 1.0}
PERTURB = np.array([0.05, -0.03, 0.02, *np.radians([0.5, -0.3, 1.0])])
ACC_TOL_T, ACC_TOL_R = 0.001, 0.01  # m, deg: "equal accuracy" allowance in targets (1), (3) and (4)
# the issue's: (1) reg alone <= 0.6x Open3D, (3) GICP-class <= 1.0x VGICP, (4) end to end <= 0.8x Open3D and
# small_gicp PLANE_ICP; (2), the wrapper overhead, is an earlier issue's (its (1) and (3) were 1.0x and 1.2x)
TARGET_1, TARGET_2, TARGET_3, TARGET_4 = 0.6, 1.10, 1.0, 0.8
#: the workloads each target's overall verdict counts (the issue's "at 0.25 m", "LiDAR pair, 0.25 m")
TARGET_SCOPE = {"(1)": ("lidar-0.25", "sim-0.25"), "(2)": None, "(3)": ("lidar-0.25", "sim-0.25"),
                "(4)": ("lidar-0.25",)}
TRIM_HUBER = "ours/native/point_to_plane+trim+huber"
NOT_BUILT = "not built"
NUMPY_QUICK = (TRIM_HUBER, "ours/native/gicp")  # the numpy twins a --quick run measures


# ============================================================================= data
@dataclass
class Workload:
    """One registration problem: raw clouds (as loaded / simulated), reference pose, voxel, init."""

    name: str
    src_raw: np.ndarray  # (N, 3), may hold (0, 0, 0) no-returns
    tgt_raw: np.ndarray
    T_ref: np.ndarray
    voxel: float | None
    init_name: str
    init: np.ndarray
    src_cloud: object = None  # registration.Cloud of the raw points
    tgt_cloud: object = None


def valid_points(p: np.ndarray) -> np.ndarray:
    """The points our ``drop_invalid`` keeps (finite, not at the origin), as a fresh writeable array."""
    s2 = np.einsum("ij,ij->i", p, p)
    return p[np.isfinite(s2) & (s2 > 0.0)]


def _orthonormal(T: np.ndarray) -> np.ndarray:
    """``T`` with its rotation projected onto SO(3) (the 6-digit reference file is orthogonal to ~4e-8 only,
    which KISS-ICP's Sophus rejects by aborting the process)."""
    U, _, Vt = np.linalg.svd(T[:3, :3])
    out = T.copy()
    out[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return out


def build_workloads(args) -> tuple[list[Workload], list[tuple[str, str]]]:
    from registration import Cloud, lie
    from registration.io import load_cloud
    from registration.simulate import lidar_pair

    names = args.workloads
    rows = []
    raw = {}
    if any(n.startswith("lidar") for n in names):
        s = load_cloud(PAIR_DIR / "source.ply")
        t = load_cloud(PAIR_DIR / "target.ply")
        T = np.loadtxt(PAIR_DIR / "T_target_source.txt")
        raw["lidar"] = (s, t, T)
        zs, zt = len(s) - len(valid_points(s.points)), len(t) - len(valid_points(t.points))
        rows.append(("lidar pair", f"{len(s)} / {len(t)} points (source / target), of which {zs} / {zt} at (0,0,0)"))
    if any(n.startswith("sim") for n in names):
        t0 = time.perf_counter()
        s, t, T = lidar_pair(args.seed, beams=64, cols=1800)
        raw["sim"] = (Cloud(s), Cloud(t), T)
        rows.append(("sim pair", f"lidar_pair(seed={args.seed}, beams=64, cols=1800): {len(s)} / {len(t)} points, "
                                 f"truth 1.0 m / 0.2 m / 2 deg ({time.perf_counter() - t0:.1f} s to simulate)"))
    wls = []
    for n in names:
        kind, _, vox = n.partition("-")
        voxel = None if vox == "full" else float(args.sim_voxel if kind == "sim" else vox)
        s, t, T = raw[kind]
        for init_name in args.inits:
            init = np.eye(4) if init_name == "identity" else _orthonormal(T @ lie.exp(PERTURB))
            name = n if kind != "sim" else f"sim-{voxel:g}"
            wls.append(Workload(name, s.points, t.points, T, voxel, init_name, init, s, t))
    return wls, rows


# ============================================================================= measurement records
@dataclass
class Sample:
    prep: float
    reg: float
    T: np.ndarray
    iters: int | None = None
    n_src: int | None = None
    n_tgt: int | None = None
    loop: float | None = None
    diag: float | None = None
    note: str = ""


@dataclass
class Method:
    key: str
    group: str
    label: str
    run: Callable[[], Sample]
    samples: list = field(default_factory=list)
    failed: str | None = None
    first: Sample | None = None  # the warm-up run: pose, iterations, points (deterministic up to threads)

    def med(self, attr: str) -> float:
        vals = [getattr(s, attr) for s in self.samples if getattr(s, attr) is not None]
        return med(vals) if vals else float("nan")

    def total(self) -> float:
        return med([s.prep + s.reg for s in self.samples]) if self.samples else float("nan")

    def best(self, attr: str = "total") -> float:
        """The fastest run (least sensitive to a loaded machine)."""
        if not self.samples:
            return float("nan")
        if attr == "total":
            return min(s.prep + s.reg for s in self.samples)
        return min(getattr(s, attr) for s in self.samples)


# ============================================================================= ours
def _timed_icp_class():
    """A subclass of ``registration.ICP`` that only adds timers around its three public steps.

    ``register`` is ``prepare`` -> ``backend.run`` -> ``result``: the preparation (cleaning, centring,
    and here every pyramid level built up front: voxels, normals, covariances, a backend's own
    features) is ``prep``, the backend's ``run`` is ``loop``, ``result`` (our diagnostics) is ``diag``.
    """
    from registration import ICP

    class TimedICP(ICP):
        def __init__(self, config) -> None:
            super().__init__(config)
            self.clock = {"prep": 0.0, "loop": 0.0, "diag": 0.0}
            self.backend = _TimedBackend(self.backend, self.clock)

        def _tick(self, key, fn, *a):
            t0 = time.perf_counter()
            try:
                return fn(*a)
            finally:
                self.clock[key] += time.perf_counter() - t0

        def prepare(self, source, target, init=None):
            def build():
                pair = super(TimedICP, self).prepare(source, target, init)
                pair.pyramid.build()  # the levels' preparation, otherwise done lazily inside run
                return pair

            return self._tick("prep", build)

        def result(self, pair, outcome, *rest):
            return self._tick("diag", super().result, pair, outcome, *rest)

    return TimedICP


class _TimedBackend:
    """Stands in for a backend: times its ``run`` into the ICP's loop clock, forwards everything else."""

    def __init__(self, backend, clock: dict) -> None:
        self._backend = backend
        self.clock = clock

    def __getattr__(self, name):
        return getattr(self._backend, name)

    def run(self, *a, **kw):
        t0 = time.perf_counter()
        try:
            return self._backend.run(*a, **kw)
        finally:
            self.clock["loop"] += time.perf_counter() - t0


def ours_method(key: str, label: str, cfg, wl: Workload, TimedICP, impl: str = "core",
                has_core: bool = True) -> Method:
    """Our ``cfg`` on ``wl`` with the loop's implementation ``impl`` (``"core"`` or ``"numpy"``, set around the
    timed call); a native ``"core"`` method is marked ``not built`` (and never run) when the core is missing."""
    icp = TimedICP(cfg)

    def run() -> Sample:
        for k in icp.clock:
            icp.clock[k] = 0.0
        with implementation(impl):  # outside the timer
            dt, res = timed(icp.register, wl.src_cloud, wl.tgt_cloud, init=wl.init)
        prep = icp.clock["prep"]
        return Sample(prep, dt - prep, res.T_target_source, res.iterations if res.iterations >= 0 else None,
                      res.n_source, res.n_target, icp.clock["loop"], icp.clock["diag"], res.stop_reason)

    if impl == "numpy":
        return Method(numpy_key(key), "ours native (numpy)", label, run)
    m = Method(key, "ours " + cfg.backend + (" (core)" if cfg.backend == "native" else ""), label, run)
    if cfg.backend == "native" and not has_core:
        m.failed = NOT_BUILT
    return m


def numpy_key(key: str) -> str:
    """The key of the numpy-loop twin of our native configuration ``key`` (``ours/native/...``)."""
    return "numpy/" + key.removeprefix("ours/")


def our_configs(wl: Workload, threads: int, vgicp_voxel: float, tensor_min_voxel: float):
    """(key, label, ICPConfig) of every configuration of ours run on ``wl``."""
    from registration import resolve_config

    def cfg(variant, backend="native", **kw):
        return resolve_config(variant=variant, backend=backend, voxel_size=wl.voxel, threads=threads, **kw)

    out = [(f"ours/native/{v}", v, cfg(v)) for v in VARIANTS]
    out.append((TRIM_HUBER, "point_to_plane trim 0.9 + huber", cfg("point_to_plane", trim_ratio=0.9, kernel="huber")))
    if wl.voxel is not None:
        for preset in ("point_to_plane", "gicp"):
            path = REPO / "registration" / "resources" / "presets" / f"{preset}.yaml"
            if math.isclose(wl.voxel, 0.25):
                out.append((f"ours/native/preset:{preset}", f"preset {preset}.yaml",
                            resolve_config(config=path, threads=threads)))
            else:
                out.append((f"ours/native/preset:{preset}", f"preset {preset}.yaml, voxels x{wl.voxel / 0.25:g}",
                            resolve_config(config=path, threads=threads,
                                           voxel_size=[4 * wl.voxel, 2 * wl.voxel, wl.voxel])))
    for backend in ("open3d", "small_gicp"):
        out += [(f"ours/{backend}/{v}", v, cfg(v, backend)) for v in VARIANTS]
    if wl.voxel is not None and wl.voxel >= tensor_min_voxel:  # its radius search: minutes at full resolution
        out += [(f"ours/open3d_tensor/{v}", v, cfg(v, "open3d_tensor")) for v in VARIANTS if v != "gicp"]  # no GICP
    out.append(("ours/small_gicp/vgicp", f"gicp, vgicp_resolution {vgicp_voxel:g} m",
                cfg("gicp", "small_gicp", vgicp_resolution=vgicp_voxel)))
    return out


# ============================================================================= direct calls on our inputs (target 2)
REF_GROUP = "direct, our inputs"


@dataclass
class RefLevel:
    """Our preparation of one workload with a single-level config: what the direct calls are handed."""

    cfg: object  # the ICPConfig
    lc: object  # the prepared level: source / target clouds (normals, covariances) and backend handles
    Tc: np.ndarray  # the initial pose in the centred frame
    original: Callable[[np.ndarray], np.ndarray]  # centred pose -> T_target_source
    level: object  # the level's settings (voxel, gate, iteration cap)
    dmax: float
    threads: int

    @property
    def s_l(self):
        return self.lc.source

    @property
    def t_l(self):
        return self.lc.target

    @property
    def ns(self) -> int:
        return len(self.lc.source)

    @property
    def nt(self) -> int:
        return len(self.lc.target)

    @property
    def key(self) -> str:
        return f"ref/{self.cfg.backend}/{self.cfg.variant}"

    @property
    def label(self) -> str:
        return f"{self.cfg.variant} ({self.cfg.backend} calls as our backend)"


def reference_method(cfg, wl: Workload, threads: int) -> Method | None:
    """The library calls our ``cfg.backend`` makes, on our prepared level clouds, timed alone."""
    from registration import ICP
    from registration.icp.multiscale import build_levels

    icp = ICP(cfg)
    levels = build_levels(cfg)
    if len(levels) != 1:
        return None
    pair = icp.prepare(wl.src_cloud, wl.tgt_cloud, wl.init)
    level = levels[0]
    ref = RefLevel(cfg, pair.pyramid[0], pair.T_centred, pair.frame.original, level,
                   float(level.max_correspondence_distance), threads)
    build = {"open3d": _ref_open3d, "open3d_tensor": _ref_open3d_tensor}.get(cfg.backend, _ref_small_gicp)
    return build(ref)


def _ref_open3d(ref: RefLevel) -> Method | None:
    """Open3D legacy ``PointCloud`` + ``registration_icp`` / ``registration_generalized_icp`` as our open3d backend
    calls them (kernel scale and GICP normals derived outside the timer); ``None`` if GICP has no plane normals."""
    import open3d as o3d

    from registration.backends import open3d_backend as ob

    cfg, s_l, t_l, Tc, dmax, level = ref.cfg, ref.s_l, ref.t_l, ref.Tc, ref.dmax, ref.level
    v = cfg.variant
    reg = o3d.pipelines.registration
    V3 = o3d.utility.Vector3dVector
    sp = np.array(s_l.points, order="C")
    tp = np.array(t_l.points, order="C")
    tn = None if t_l.normals is None else np.array(t_l.normals, order="C")
    scale = None
    if v == "point_to_plane" and cfg.kernel != "none":
        scale = cfg.kernel_scale if cfg.kernel_scale is not None else ob.initial_scale(cfg, s_l, t_l, Tc, dmax)
        kernel = ob._loss(cfg, scale)
    if v == "gicp":
        fs, ft = ob.plane_normals(np.asarray(s_l.covariances)), ob.plane_normals(np.asarray(t_l.covariances))
        if fs is None or ft is None:
            return None
        sn, tgn, eps = np.array(fs[0], order="C"), np.array(ft[0], order="C"), fs[1]

    def run() -> Sample:
        t0 = time.perf_counter()
        crit = reg.ICPConvergenceCriteria(relative_fitness=cfg.cost_tolerance, relative_rmse=cfg.cost_tolerance,
                                          max_iteration=level.max_iterations)
        a = o3d.geometry.PointCloud(V3(sp))
        b = o3d.geometry.PointCloud(V3(tp))
        if v == "point_to_point":
            r = reg.registration_icp(a, b, dmax, Tc, reg.TransformationEstimationPointToPoint(False), crit)
        elif v == "point_to_plane":
            b.normals = V3(tn)
            est = (reg.TransformationEstimationPointToPlane() if scale is None
                   else reg.TransformationEstimationPointToPlane(kernel))
            r = reg.registration_icp(a, b, dmax, Tc, est, crit)
        else:
            a.normals = V3(sn)
            b.normals = V3(tgn)
            r = reg.registration_generalized_icp(a, b, dmax, Tc, reg.TransformationEstimationForGeneralizedICP(eps),
                                                 crit)
        T = np.asarray(r.transformation)
        dt = time.perf_counter() - t0
        return Sample(0.0, dt, ref.original(T), None, ref.ns, ref.nt)

    return Method(ref.key, REF_GROUP, ref.label, run)


def _ref_open3d_tensor(ref: RefLevel) -> Method:
    """Open3D tensor ``PointCloud`` + one-scale ``multi_scale_icp`` as our open3d_tensor backend calls it (oriented
    target normals and kernel scale derived outside the timer)."""
    import open3d as o3d

    from registration.backends import open3d_tensor_backend as tb

    cfg, s_l, t_l, Tc, dmax, level = ref.cfg, ref.s_l, ref.t_l, ref.Tc, ref.dmax, ref.level
    v = cfg.variant
    treg = o3d.t.pipelines.registration
    sp = np.array(s_l.points, order="C")
    tp = np.array(t_l.points, order="C")
    tn = None if t_l.normals is None else np.array(tb._oriented(t_l.normals, t_l.points), order="C")
    est_kernel = None
    if v == "point_to_plane" and cfg.kernel != "none":
        from registration.backends import open3d_backend as ob

        sc = cfg.kernel_scale
        if sc is None:  # as the backend: MAD once at the initial pose, capped at finest voxel / 5
            sc = ob.initial_scale(cfg, s_l, t_l, Tc, dmax)
            if level.voxel_size is not None:
                sc = min(sc, level.voxel_size / 5.0)
        est_kernel = tb.robust_kernel(cfg.kernel, sc)

    def run() -> Sample:
        t0 = time.perf_counter()
        a = o3d.t.geometry.PointCloud(o3d.core.Tensor(sp))
        b = o3d.t.geometry.PointCloud(o3d.core.Tensor(tp))
        if v == "point_to_point":
            est = treg.TransformationEstimationPointToPoint()
        else:
            b.point.normals = o3d.core.Tensor(tn)
            est = (treg.TransformationEstimationPointToPlane() if est_kernel is None
                   else treg.TransformationEstimationPointToPlane(est_kernel))
        crit = [treg.ICPConvergenceCriteria(relative_fitness=cfg.cost_tolerance, relative_rmse=cfg.cost_tolerance,
                                            max_iteration=level.max_iterations)]
        r = treg.multi_scale_icp(a, b, o3d.utility.DoubleVector([-1.0]), crit, o3d.utility.DoubleVector([dmax]),
                                 o3d.core.Tensor(Tc), est)
        T = np.asarray(r.transformation.numpy())
        dt = time.perf_counter() - t0
        return Sample(0.0, dt, ref.original(T), None, ref.ns, ref.nt)

    return Method(ref.key, REF_GROUP, ref.label, run)


def _ref_small_gicp(ref: RefLevel) -> Method:
    """small_gicp ``align`` (ICP / PLANE_ICP / GICP, or VGICP on a voxel map) on the very objects our small_gicp
    backend's ``prepare`` made during our preparation."""
    import small_gicp

    cfg, lc, level = ref.cfg, ref.lc, ref.level
    typ = {"point_to_point": "ICP", "point_to_plane": "PLANE_ICP", "gicp": "GICP"}[cfg.variant]
    # the backend's small_gicp objects, made by its ``prepare`` during our preparation (not timed
    # here, as they are not timed in the backend's reg either)
    hs, ht = lc.source_handle, lc.target_handle
    opts = dict(init_T_target_source=ref.Tc, max_correspondence_distance=ref.dmax, num_threads=ref.threads,
                max_iterations=level.max_iterations, rotation_epsilon=cfg.rotation_tolerance,
                translation_epsilon=cfg.translation_tolerance)
    key, label = ref.key, ref.label
    if cfg.vgicp_resolution is not None:
        key += "-vgicp"
        label = f"gicp, VGICP {cfg.vgicp_resolution:g} m (small_gicp calls as our backend)"

    def run() -> Sample:
        t0 = time.perf_counter()
        if ht["voxelmap"] is not None:
            r = small_gicp.align(ht["voxelmap"], hs["pc"], **opts)
        else:
            r = small_gicp.align(ht["pc"], hs["pc"], ht["tree"], registration_type=typ, **opts)
        T = np.asarray(r.T_target_source)
        dt = time.perf_counter() - t0
        return Sample(0.0, dt, ref.original(T), int(r.iterations) + 1, ref.ns, ref.nt)

    return Method(key, REF_GROUP, label, run)


# ============================================================================= peers called directly
def open3d_methods(wl: Workload, args) -> list[Method]:
    """Open3D's legacy pipelines for every variant, and its tensor point-to-plane at voxels
    >= ``--tensor-min-voxel``."""
    out = _open3d_legacy_methods(wl, args)
    if wl.voxel is not None and wl.voxel >= args.tensor_min_voxel:
        out.append(_open3d_tensor_method(wl, args))
    return out


def _open3d_legacy_methods(wl: Workload, args) -> list[Method]:
    """Open3D legacy ``registration_icp`` point-to-point / point-to-plane and ``registration_generalized_icp``,
    from the raw points (prepare: ``PointCloud``, ``voxel_down_sample``, ``estimate_normals`` where needed)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    V3 = o3d.utility.Vector3dVector
    k, vox = args.peer_k, wl.voxel

    def prepare(normals_src: bool, normals_tgt: bool):
        out = []
        for pts, nrm in ((wl.src_raw, normals_src), (wl.tgt_raw, normals_tgt)):
            pc = o3d.geometry.PointCloud(V3(valid_points(pts)))
            if vox is not None:
                pc = pc.voxel_down_sample(vox)
            if nrm:
                pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k))
            out.append(pc)
        return out

    def legacy(v: str) -> Callable[[], Sample]:
        def run() -> Sample:
            tp, (a, b) = timed(prepare, v == "gicp", v != "point_to_point")
            crit = reg.ICPConvergenceCriteria(max_iteration=args.max_iter)
            t0 = time.perf_counter()
            if v == "point_to_point":
                r = reg.registration_icp(a, b, PEER_GATE[v], wl.init, reg.TransformationEstimationPointToPoint(), crit)
            elif v == "point_to_plane":
                r = reg.registration_icp(a, b, PEER_GATE[v], wl.init, reg.TransformationEstimationPointToPlane(), crit)
            else:
                r = reg.registration_generalized_icp(a, b, PEER_GATE[v], wl.init,
                                                     reg.TransformationEstimationForGeneralizedICP(), crit)
            T = np.asarray(r.transformation)
            dt = time.perf_counter() - t0
            return Sample(tp, dt, T, None, len(a.points), len(b.points), note=f"fitness {r.fitness:.3f}")
        return run

    labels = {"point_to_point": "legacy point-to-point", "point_to_plane": "legacy point-to-plane",
              "gicp": "legacy GICP"}
    return [Method(f"o3d/{v}", "Open3D", labels[v], legacy(v)) for v in VARIANTS]


def _open3d_tensor_method(wl: Workload, args) -> Method:
    """Open3D tensor point-to-plane: ``o3d.t`` voxel_down_sample + target estimate_normals (prepare), then
    ``multi_scale_icp`` with one scale at -1 ("as given")."""
    import open3d as o3d

    treg = o3d.t.pipelines.registration
    k, vox = args.peer_k, wl.voxel

    def tprepare():
        out_t = []
        for i, pts in enumerate((wl.src_raw, wl.tgt_raw)):
            pc = o3d.t.geometry.PointCloud(o3d.core.Tensor(valid_points(pts))).voxel_down_sample(vox)
            if i == 1:
                pc.estimate_normals(max_nn=k)
            out_t.append(pc)
        return out_t

    def trun() -> Sample:
        tp, (a, b) = timed(tprepare)
        t0 = time.perf_counter()
        r = treg.multi_scale_icp(a, b, o3d.utility.DoubleVector([-1.0]),
                                 [treg.ICPConvergenceCriteria(1e-6, 1e-6, args.max_iter)],
                                 o3d.utility.DoubleVector([PEER_GATE["point_to_plane"]]), o3d.core.Tensor(wl.init),
                                 treg.TransformationEstimationPointToPlane())
        T = r.transformation.numpy()
        dt = time.perf_counter() - t0
        return Sample(tp, dt, T, int(r.num_iterations), len(a.point.positions), len(b.point.positions))

    return Method("o3d-t/point_to_plane", "Open3D tensor", "multi_scale_icp point-to-plane", trun)


def small_gicp_methods(wl: Workload, args) -> list[Method]:
    import small_gicp

    n, k, vox = args.threads, args.peer_k, wl.voxel

    def prepare(typ: str):
        pts = [valid_points(wl.src_raw), valid_points(wl.tgt_raw)]
        if typ in ("GICP", "VGICP"):
            if vox is not None:
                (a, ta), (b, tb) = (small_gicp.preprocess_points(p, vox, k, n) for p in pts)
            else:
                a, b = small_gicp.PointCloud(pts[0]), small_gicp.PointCloud(pts[1])
                ta, tb = small_gicp.KdTree(a, n), small_gicp.KdTree(b, n)
                small_gicp.estimate_normals_covariances(a, ta, k, n)
                small_gicp.estimate_normals_covariances(b, tb, k, n)
            if typ == "VGICP":
                vm = small_gicp.GaussianVoxelMap(args.vgicp_voxel)
                vm.insert(b)
                return a, vm, None
            return a, b, tb
        a, b = ((small_gicp.voxelgrid_sampling(p, vox, n) if vox is not None else small_gicp.PointCloud(p))
                for p in pts)
        tb = small_gicp.KdTree(b, n)
        if typ == "PLANE_ICP":
            small_gicp.estimate_normals(b, tb, k, n)
        return a, b, tb

    def make(typ: str, gate: float) -> Callable[[], Sample]:
        def run() -> Sample:
            tp, (a, b, tb) = timed(prepare, typ)
            t0 = time.perf_counter()
            if typ == "VGICP":
                r = small_gicp.align(b, a, init_T_target_source=wl.init, num_threads=n, max_iterations=args.max_iter)
            else:
                r = small_gicp.align(b, a, tb, init_T_target_source=wl.init, registration_type=typ,
                                     max_correspondence_distance=gate, num_threads=n, max_iterations=args.max_iter)
            T = np.asarray(r.T_target_source)
            dt = time.perf_counter() - t0
            nt = None if typ == "VGICP" else b.size()
            return Sample(tp, dt, T, int(r.iterations) + 1, a.size(), nt,
                          note=f"{r.num_inliers} inliers" + ("" if r.converged else ", not converged"))
        return run

    return [
        Method("sg/ICP", "small_gicp", "ICP", make("ICP", PEER_GATE["point_to_point"])),
        Method("sg/PLANE_ICP", "small_gicp", "PLANE_ICP", make("PLANE_ICP", PEER_GATE["point_to_plane"])),
        Method("sg/GICP", "small_gicp", "GICP", make("GICP", PEER_GATE["gicp"])),
        Method("sg/VGICP", "small_gicp", f"VGICP ({args.vgicp_voxel:g} m voxels)", make("VGICP", 0.0)),
    ]


def kiss_method(wl: Workload, args) -> Method:
    from kiss_icp.config import load_config
    from kiss_icp.kiss_icp import KissICP

    cfg = load_config(None)
    cfg.mapping.voxel_size = float(wl.voxel) if wl.voxel is not None else cfg.mapping.voxel_size
    cfg.registration.max_num_threads = args.threads
    cfg.data.deskew = False
    tgt = valid_points(wl.tgt_raw)
    empty = np.empty(0)

    def run() -> Sample:
        kiss = KissICP(cfg)
        kiss.register_frame(tgt, empty)
        if wl.init_name != "identity":
            kiss.last_delta = wl.init.copy()
        t0 = time.perf_counter()
        src = valid_points(wl.src_raw)
        t_drop = time.perf_counter() - t0
        t_rf, (_, used) = timed(kiss.register_frame, src, empty)
        T = np.array(kiss.last_pose)
        t0 = time.perf_counter()
        kiss.voxelize(kiss.preprocessor.preprocess(src, empty, np.eye(4)))
        t_pv = time.perf_counter() - t0
        return Sample(t_drop + t_pv, t_rf - t_pv, T, None, len(used), None,
                      note=f"voxel {cfg.mapping.voxel_size:g} m (map {cfg.mapping.voxel_size / 2:g} m)")

    return Method("kiss", "KISS-ICP", "register_frame (2nd frame)", run)


def build_methods(wl: Workload, args, TimedICP) -> list[Method]:
    ms = []
    for key, label, cfg in our_configs(wl, args.threads, args.vgicp_voxel, args.tensor_min_voxel):
        ms.append(ours_method(key, label, cfg, wl, TimedICP, "core", args.has_core))
        if cfg.backend == "native" and not args.no_numpy and (args.numpy_keys is None or key in args.numpy_keys):
            ms.append(ours_method(key, label, cfg, wl, TimedICP, "numpy"))
        if cfg.backend != "native":
            try:
                ref = reference_method(cfg, wl, args.threads)
            except Exception as exc:  # noqa: BLE001 -- our preparation of its inputs failed: a row, keep measuring
                ref = Method(f"ref/{cfg.backend}/{cfg.variant}", REF_GROUP, f"{cfg.variant} ({cfg.backend} calls)",
                             lambda: None, failed=f"{type(exc).__name__}: {' '.join(str(exc).split())[:120]}")
            if ref is not None:
                ms.append(ref)
    ms += open3d_methods(wl, args)
    ms += small_gicp_methods(wl, args)
    if not args.no_kiss:
        ms.append(kiss_method(wl, args))
    return ms


# ============================================================================= the run
def measure(wls: list[Workload], args, out: Output) -> dict[str, list[Method]]:
    TimedICP = _timed_icp_class()
    methods = {}
    for wl in wls:
        ms = build_methods(wl, args, TimedICP)
        for m in ms:  # warm-up (untimed); a method that fails is reported and skipped
            if m.failed is not None:  # not built
                continue
            try:
                m.first = m.run()
            except Exception as exc:  # noqa: BLE001 -- report any library failure as a row, keep measuring
                m.failed = f"{type(exc).__name__}: {' '.join(str(exc).split())[:120]}"
        methods[f"{wl.name}|{wl.init_name}"] = ms
    t_warm = time.perf_counter()
    for rep in range(args.repeats):
        for wi, wl in enumerate(wls):
            ms = [m for m in methods[f"{wl.name}|{wl.init_name}"] if m.failed is None]
            for m in interleaved(ms, rep, wi):
                if args.settle > 0:
                    time.sleep(args.settle)  # let the previous method's OpenMP threads stop spinning
                m.samples.append(m.run())
        if rep == 0:
            est = (time.perf_counter() - t_warm) * args.repeats
            out.note(f"repeat 1 of {args.repeats} took {time.perf_counter() - t_warm:.1f} s "
                     f"(all repeats: ~{est:.0f} s)")
    return methods


# ============================================================================= the report
def _errors(m: Method, wl: Workload) -> tuple[float, float]:
    from registration.evaluation import pose_error

    if m.first is None or not np.all(np.isfinite(m.first.T)):
        return float("nan"), float("nan")
    return pose_error(m.first.T, wl.T_ref)


def _fe(x: float, nd: int = 4) -> str:
    return "nan" if not np.isfinite(x) else f"{x:.{nd}f}"


def _ok(by: dict[str, Method], k: str) -> bool:
    """Whether method ``k`` ran on this workload and has timed samples."""
    return k in by and by[k].failed is None and bool(by[k].samples)


def _method_row(m: Method, err: tuple[float, float]) -> list[str]:
    """One row of a workload table: medians of the timers, and the warm-up run's iterations, errors and points."""
    if m.failed is not None:
        return [m.group, m.label, "-", "-", "-", "-", "-", "-", "-", "-", "-",
                m.failed if m.failed == NOT_BUILT else "failed: " + m.failed]
    f = m.first
    pts = f"{f.n_src if f.n_src is not None else '-'} / {f.n_tgt if f.n_tgt is not None else '-'}"
    et, er = err
    return [m.group, m.label, fmt_ms(m.med("prep")), fmt_ms(m.med("reg")), fmt_ms(m.med("loop")),
            fmt_ms(m.med("diag")), fmt_ms(m.total()), "-" if f.iters is None else str(f.iters),
            _fe(et), _fe(er), pts, f.note]


def _workload_table(out: Output, wl: Workload, ms: list[Method], err: dict[str, tuple[float, float]]) -> None:
    """The table of every method run on one workload."""
    from registration.evaluation import pose_error

    rows = [_method_row(m, err[m.key]) for m in ms]
    ie = pose_error(wl.init, wl.T_ref)
    out.table(f"{wl.name}, init {wl.init_name} (init error {ie[0]:.3f} m / {ie[1]:.3f} deg)",
              ["group", "method", "prep ms", "reg ms", "loop ms", "diag ms", "total ms", "iters", "err t [m]",
               "err r [deg]", "pts src / tgt", "stop / note"], rows,
              caption="medians over repeats; reg = total - prep; loop and diag are parts of reg (ours only); "
                      "errors and iterations of the warm-up run.")


def _versus(a: Method, b: Method, ea: tuple[float, float], eb: tuple[float, float], target: float,
            attr: str) -> tuple[float, float, str]:
    """``a`` against ``b`` on ``attr`` (``"reg"`` or ``"total"`` = prep + reg): (ratio of medians, best-run ratio,
    verdict "PASS|MISS (ratio[, time][ + accuracy])"); equal or better accuracy is both errors <= ``b``'s +
    ``ACC_TOL_T`` / ``ACC_TOL_R``."""
    ratio = (a.total() / b.total()) if attr == "total" else a.med(attr) / b.med(attr)
    rmin = a.best(attr) / b.best(attr)
    acc = bool(ea[0] <= eb[0] + ACC_TOL_T and ea[1] <= eb[1] + ACC_TOL_R)
    why = (["time"] if ratio > target else []) + ([] if acc else ["accuracy"])
    v = "PASS" if not why else "MISS"
    return ratio, rmin, f"{v} ({ratio:.2f}x{', ' + ' + '.join(why) if why else ''})"


def _not_built_row(tag: str, by: dict[str, Method], width: int) -> list[list[str]] | None:
    """A "not built" row for a target on our native (core) trim + Huber run when the core is missing."""
    if TRIM_HUBER in by and by[TRIM_HUBER].failed == NOT_BUILT:
        return [[tag, "trim+huber (core)"] + ["-"] * (width - 3) + ["MISS (not built)"]]
    return None


def _target1_rows(tag: str, by: dict[str, Method], err: dict[str, tuple[float, float]]) -> list[list[str]]:
    """Target (1) on one workload: our native trim + Huber point_to_plane against Open3D's legacy point-to-plane,
    registration alone."""
    nb = _not_built_row(tag, by, 9)
    if nb is not None:
        return nb
    if not (_ok(by, TRIM_HUBER) and _ok(by, "o3d/point_to_plane")):
        return []
    a, b = by[TRIM_HUBER], by["o3d/point_to_plane"]
    (ta, ra), (tb, rb) = err[TRIM_HUBER], err["o3d/point_to_plane"]
    ratio, rmin, v = _versus(a, b, err[TRIM_HUBER], err["o3d/point_to_plane"], TARGET_1, "reg")
    return [[tag, "trim+huber vs Open3D p2plane", f"{fmt_ms(a.med('reg'))} / {fmt_ms(b.med('reg'))}",
             f"{ratio:.2f}x", f"{rmin:.2f}x", f"{_fe(ta)} / {_fe(tb)}", f"{_fe(ra)} / {_fe(rb)}",
             f"{fmt_ms(a.total())} / {fmt_ms(b.total())}", v]]


def _target4_rows(tag: str, by: dict[str, Method], err: dict[str, tuple[float, float]]) -> list[list[str]]:
    """Target (4) on one workload: end to end from the raw clouds (prep + reg), our native trim + Huber
    point_to_plane against Open3D's legacy point-to-plane and small_gicp PLANE_ICP."""
    nb = _not_built_row(tag, by, 9)
    if nb is not None:
        return nb
    rows = []
    for peer, name in (("o3d/point_to_plane", "Open3D p2plane"), ("sg/PLANE_ICP", "small_gicp PLANE_ICP")):
        if not (_ok(by, TRIM_HUBER) and _ok(by, peer)):
            continue
        a, b = by[TRIM_HUBER], by[peer]
        (ta, ra), (tb, rb) = err[TRIM_HUBER], err[peer]
        ratio, rmin, v = _versus(a, b, err[TRIM_HUBER], err[peer], TARGET_4, "total")
        rows.append([tag, f"trim+huber vs {name}", f"{fmt_ms(a.med('prep'))} + {fmt_ms(a.med('reg'))}",
                     f"{fmt_ms(b.med('prep'))} + {fmt_ms(b.med('reg'))}", f"{ratio:.2f}x", f"{rmin:.2f}x",
                     f"{_fe(ta)} / {_fe(tb)}", f"{_fe(ra)} / {_fe(rb)}", v])
    return rows


def _core_numpy_rows(tag: str, ms: list[Method], by: dict[str, Method]) -> list[list[str]]:
    """Our native configurations, compiled core against the numpy loop (same configuration, same inputs)."""
    from registration.evaluation import pose_error

    rows = []
    for m in ms:
        k = numpy_key(m.key)
        if not m.key.startswith("ours/native/") or k not in by:
            continue
        n = by[k]
        if m.failed is not None or not _ok(by, k):
            rows.append([tag, m.label, m.failed or "-", "-", fmt_ms(n.med("prep")), fmt_ms(n.med("reg")),
                         "-", "-", "-", "-"])
            continue
        dt_, dr_ = pose_error(m.first.T, n.first.T)
        rows.append([tag, m.label, fmt_ms(m.med("prep")), fmt_ms(m.med("reg")), fmt_ms(n.med("prep")),
                     fmt_ms(n.med("reg")), f"{m.med('prep') / n.med('prep'):.2f}",
                     f"{m.med('reg') / n.med('reg'):.2f}", f"{m.total() / n.total():.2f}",
                     f"{m.first.iters} / {n.first.iters}, {dt_:.1e} m / {dr_:.1e} deg"])
    return rows


def _target2_rows(tag: str, by: dict[str, Method]) -> list[list[str]]:
    """Target (2) on one workload: each Open3D / Open3D tensor / small_gicp backend configuration against the
    direct calls on our inputs."""
    from registration.evaluation import pose_error

    pairs2 = [(f"ours/{b_}/{v_}", f"ref/{b_}/{v_}", f"{b_} {v_}")
              for b_ in ("open3d", "open3d_tensor", "small_gicp") for v_ in VARIANTS]
    pairs2.append(("ours/small_gicp/vgicp", "ref/small_gicp/gicp-vgicp", "small_gicp gicp (VGICP)"))
    rows = []
    for ko, kr, name in pairs2:
        if not (_ok(by, ko) and _ok(by, kr)):
            continue
        a, b = by[ko], by[kr]
        ratio = a.med("reg") / b.med("reg")
        rmin = a.best("reg") / b.best("reg")
        dt_, dr_ = pose_error(a.first.T, b.first.T) if np.all(np.isfinite(a.first.T)) else (np.nan, np.nan)
        rows.append([tag, name, fmt_ms(a.med("reg")), fmt_ms(a.med("loop")),
                     fmt_ms(a.med("diag")), fmt_ms(b.med("reg")), f"{ratio:.2f}x", f"{rmin:.2f}x",
                     f"{dt_:.1e} m / {dr_:.1e} deg", f"{verdict(ratio, TARGET_2)} ({ratio:.2f}x)"])
    return rows


def _target3_rows(tag: str, ms: list[Method], by: dict[str, Method],
                  err: dict[str, tuple[float, float]]) -> list[list[str]]:
    """Target (3) on one workload: our fastest GICP-class configuration (any backend, then native only) against
    small_gicp VGICP."""
    if not (_ok(by, "sg/VGICP") and _ok(by, "sg/GICP")):
        return []
    vg = by["sg/VGICP"]
    thr_t = max(err["sg/VGICP"][0], err["sg/GICP"][0]) + ACC_TOL_T
    thr_r = max(err["sg/VGICP"][1], err["sg/GICP"][1]) + ACC_TOL_R
    cands = [m for m in ms if m.key.startswith("ours/") and m.failed is None and m.samples
             and err[m.key][0] <= thr_t and err[m.key][1] <= thr_r]
    rows = []
    for scope, pool in (("any backend", cands), ("native only", [m for m in cands if "/native/" in m.key])):
        if not pool:
            rows.append([tag, scope, f"<= {thr_t:.4f} m / {thr_r:.4f} deg", "none qualifies", "-", "-",
                         fmt_ms(vg.total()), "-", "-", "MISS (no GICP-class configuration)"])
            continue
        best = min(pool, key=lambda m: m.total())
        ratio = best.total() / vg.total()
        et, er = err[best.key]
        rows.append([tag, scope, f"<= {thr_t:.4f} m / {thr_r:.4f} deg",
                     f"{best.group}: {best.label}", f"{_fe(et)} / {_fe(er)}",
                     f"{fmt_ms(best.med('prep'))} + {fmt_ms(best.med('reg'))}",
                     f"{fmt_ms(vg.med('prep'))} + {fmt_ms(vg.med('reg'))}",
                     f"{best.best() / vg.best():.2f}x", f"{best.med('reg') / vg.med('reg'):.2f}x",
                     f"{verdict(ratio, TARGET_3)} ({ratio:.2f}x)"])
    return rows


def _target1_table(out: Output, rows: list[list[str]]) -> None:
    """The table of target (1), one row per workload."""
    out.table(f"Target (1): registration alone: our native point_to_plane (trim 0.9 + Huber, core) reg <= "
              f"{TARGET_1:.1f}x Open3D legacy point-to-plane reg, at equal or better accuracy",
              ["workload", "pair", "reg ms ours / O3D", "ratio", "best-run ratio", "err t [m] ours / O3D",
               "err r [deg] ours / O3D", "prep+reg ms ours / O3D", "verdict"], rows,
              caption=f"equal accuracy: both errors <= Open3D's + {ACC_TOL_T * 1e3:g} mm / {ACC_TOL_R:g} deg. "
                      "On lidar-* the reference pose itself is uncertain by ~0.2 deg (see the docstring). "
                      "Verdicts on the median ratio; best-run ratio = fastest run / fastest run (robust to load).")


def _target2_table(out: Output, rows: list[list[str]]) -> None:
    """The table of target (2), one row per workload and backend configuration."""
    out.table(f"Target (2): backend reg <= {TARGET_2:.2f}x the same library calls made directly on our prepared inputs",
              ["workload", "backend variant", "backend reg ms", "of which run_level", "of which diag",
               "direct ms", "ratio", "best-run ratio", "dT backend vs direct", "verdict"], rows,
              caption="backend reg = ICP.register - our preparation (includes the diagnostics at the final pose); "
                      "direct = the backend's library calls alone (PointCloud construction included).")


def _target3_table(out: Output, rows: list[list[str]]) -> None:
    """The table of target (3), two rows (any backend, native only) per workload."""
    out.table(f"Target (3): fastest GICP-class configuration of ours (prep + reg) <= {TARGET_3:.1f}x small_gicp VGICP",
              ["workload", "scope", "GICP-class (err t / r)", "fastest qualifying", "its err t / r",
               "its prep + reg ms", "VGICP prep + reg ms", "best-run ratio", "reg-only ratio", "verdict"],
              rows,
              caption=f"GICP-class: both errors <= the worse of small_gicp GICP's and VGICP's + "
                      f"{ACC_TOL_T * 1e3:g} mm / {ACC_TOL_R:g} deg on that workload. Verdict on prep + reg "
                      "(VGICP's voxel map is in its prep).")


def _target4_table(out: Output, rows: list[list[str]]) -> None:
    """The table of target (4), two rows (Open3D, small_gicp) per workload."""
    out.table(f"Target (4): end to end from the raw clouds: our native point_to_plane (trim 0.9 + Huber, core) "
              f"prep + reg <= {TARGET_4:.1f}x Open3D legacy point-to-plane and small_gicp PLANE_ICP",
              ["workload", "pair", "ours prep + reg ms", "peer prep + reg ms", "ratio", "best-run ratio",
               "err t [m] ours / peer", "err r [deg] ours / peer", "verdict"], rows,
              caption=f"prep: from the loaded clouds (invalid-point drop, voxels, normals, trees) for everyone. Equal "
                      f"accuracy: both errors <= the peer's + {ACC_TOL_T * 1e3:g} mm / {ACC_TOL_R:g} deg.")


def _core_numpy_table(out: Output, rows: list[list[str]]) -> None:
    """Our native configurations: compiled core against the numpy loop."""
    out.table("Compiled core vs numpy loop: our native configurations (REGISTRATION_PURE_PYTHON=1 around numpy runs)",
              ["workload", "configuration", "core prep ms", "core reg ms", "numpy prep ms", "numpy reg ms",
               "prep core / numpy", "reg core / numpy", "total core / numpy", "iters core / numpy, pose diff"], rows,
              caption="ratios of medians (below 1: the core is faster). The numpy loop is the reference: the pose "
                      "difference should be at rounding level (multi-threaded reductions aside).")


def _target_verdicts(out: Output, tables: dict[str, list]) -> None:
    """One note per target: how many rows of the issue's workloads pass, and the overall verdict (target (3): the
    "any backend" rows)."""
    for title, rows in tables.items():
        scope = TARGET_SCOPE[title]
        if title == "(3)":
            rows = [r for r in rows if r[1] == "any backend"]
        in_scope = [r for r in rows if scope is None or r[0].split()[0] in scope]
        n_pass = sum(r[-1].startswith("PASS") for r in in_scope)
        overall = "PASS" if in_scope and n_pass == len(in_scope) else "MISS"
        where = "all workloads" if scope is None else ", ".join(scope)
        others = len(rows) - len(in_scope)
        out.note(f"target {title}: {n_pass}/{len(in_scope)} rows PASS on {where} -> {overall}"
                 + (f" (and {sum(r[-1].startswith('PASS') for r in rows) - n_pass}/{others} elsewhere, for the record)"
                    if others else ""))


def report(out: Output, wls: list[Workload], methods: dict[str, list[Method]]) -> None:
    """Print one table per workload, core vs numpy, then the four target tables and their overall verdicts."""
    t = {"(1)": [], "(2)": [], "(3)": [], "(4)": []}
    cn_rows = []
    for wl in wls:
        ms = methods[f"{wl.name}|{wl.init_name}"]
        by = {m.key: m for m in ms}
        err = {m.key: _errors(m, wl) for m in ms}
        _workload_table(out, wl, ms, err)
        tag = f"{wl.name} {wl.init_name}"
        cn_rows += _core_numpy_rows(tag, ms, by)
        t["(1)"] += _target1_rows(tag, by, err)
        t["(2)"] += _target2_rows(tag, by)
        t["(3)"] += _target3_rows(tag, ms, by, err)
        t["(4)"] += _target4_rows(tag, by, err)
    if cn_rows:
        _core_numpy_table(out, cn_rows)
    _target4_table(out, t["(4)"])
    _target1_table(out, t["(1)"])
    _target3_table(out, t["(3)"])
    _target2_table(out, t["(2)"])
    _target_verdicts(out, t)


# ============================================================================= main
ALL_WORKLOADS = ("lidar-0.25", "lidar-0.5", "lidar-full", "sim-0.25")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2, help="threads for every library and BLAS (default 2)")
    ap.add_argument("--repeats", type=int, default=7, help="timed, interleaved repeats (default 7; use >= 7)")
    ap.add_argument("--quick", action="store_true",
                    help="1-2 min smoke run: lidar-0.25 and sim only, 2 repeats, 0.2 s pauses, 2 numpy twins")
    ap.add_argument("--workloads", default=",".join(ALL_WORKLOADS),
                    help=f"comma-separated subset of {', '.join(ALL_WORKLOADS)}")
    ap.add_argument("--init", choices=("identity", "perturbed", "both"), default="identity",
                    help="initial guess: identity, the ground truth perturbed, or both")
    ap.add_argument("--sim-voxel", type=float, default=0.25, help="voxel of the simulated pair (m)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the simulated pair")
    ap.add_argument("--peer-k", type=int, default=10, help="neighbours for the peers' normals / covariances")
    ap.add_argument("--max-iter", type=int, default=50, help="iteration cap of the peers (ours: 50 per level)")
    ap.add_argument("--vgicp-voxel", type=float, default=1.0, help="small_gicp VGICP voxel resolution (m)")
    ap.add_argument("--tensor-min-voxel", type=float, default=0.25,
                    help="run Open3D tensor multi_scale_icp only at voxels >= this (m)")
    ap.add_argument("--settle", type=float, default=0.25,
                    help="pause (s) before every timed run, longer than Open3D's OpenMP spin-wait (default 0.25)")
    ap.add_argument("--no-kiss", action="store_true", help="skip KISS-ICP")
    ap.add_argument("--no-numpy", action="store_true", help="skip the numpy-loop twins of our native configurations")
    ap.add_argument("--all-numpy", action="store_true",
                    help="with --quick: numpy twins of every native configuration (default there: trim+huber, gicp)")
    ap.add_argument("--plain", action="store_true", help="plain-text tables even when rich is installed")
    args = ap.parse_args(argv)
    pin_thread_env(args.threads)  # re-executes once with the BLAS thread variables set
    names = [w.strip() for w in args.workloads.split(",") if w.strip()]
    bad = [w for w in names if w not in ALL_WORKLOADS]
    if bad:
        ap.error(f"unknown workload(s) {bad}; choose from {', '.join(ALL_WORKLOADS)}")
    args.numpy_keys = None  # all native configurations
    if args.quick:
        names = [w for w in names if w not in ("lidar-full", "lidar-0.5")]
        args.numpy_keys = None if args.all_numpy else NUMPY_QUICK
        args.repeats = min(args.repeats, 2)
        args.settle = min(args.settle, 0.2)
    args.workloads = names
    args.inits = ["identity", "perturbed"] if args.init == "both" else [args.init]

    import open3d as o3d

    o3d.utility.set_max_threads(args.threads)
    out = Output(plain=args.plain)
    t_start = time.perf_counter()
    args.has_core, core_text = core_status()
    wls, data_rows = build_workloads(args)
    env = [("cores", usable_cores())] + environment() + core_rows(args.has_core, core_text)
    env += package_versions(("open3d", "small_gicp", "kiss-icp"))
    env += [
        ("threads", f"{args.threads} for all (open3d.utility.get_max_threads() = {o3d.utility.get_max_threads()}, "
                    f"OPENBLAS_NUM_THREADS = {os.environ.get('OPENBLAS_NUM_THREADS')})"),
        ("repeats", f"{args.repeats} timed, interleaved, after 1 warm-up; {args.settle:g} s pause before each timed run"
                    + ("" if args.repeats >= 7 else "  (fewer than 7: a smoke run, not a measurement)")),
        ("workloads", ", ".join(f"{w.name}/{w.init_name}" for w in wls)),
        ("peers", f"{args.peer_k} neighbours, gates 0.5 m (point-to-point) / 1.0 m, cap {args.max_iter} iterations, "
                  f"VGICP voxel {args.vgicp_voxel:g} m"),
        *data_rows,
    ]
    out.header("bench_3d: registration 3D speed benchmark", env)
    if not args.has_core:
        out.note(f"NOTE: the compiled core is not available ({core_text}): our native (core) rows are printed as "
                 f"'{NOT_BUILT}' and the targets on them as MISS; build it (README, 'Compiled core') to measure them.")
    methods = measure(wls, args, out)
    report(out, wls, methods)
    out.note(f"total wall time {time.perf_counter() - t_start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
