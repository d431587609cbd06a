"""2D speed benchmark of ``registration``'s ICP: compiled core vs numpy loop vs Open3D, loop overhead, targets.

Run: ``cd /work/main && .venv/bin/python scripts/bench_2d.py`` (about 60-90 s on 2 cores; ``--quick``
for a ~15 s smoke run: 8 pairs, 3 repeats; ``--help`` for the options). Nothing is written;
everything is printed. The header says what the "core" rows run (``registration.compiled.status()``
with ``REGISTRATION_PURE_PYTHON`` cleared); when the compiled core is not available its rows are
printed as "not built" and its targets as MISS.

Workloads
---------
(a) ``aces-180``: real 180-beam SICK scan pairs of the ACES log (``registration/resources/data/carmen-2d``). The
    relations with ``t2 - t1 <= 5 s``; a fixed, evenly spaced subset of ``--pairs`` of them. As in
    ``registration.evaluation``: the scan at t2 is the source, the scan at t1 the target, the
    initial guess is the odometry ``inv(T_world_laser(t1)) @ T_world_laser(t2)``, and the error is
    that of ``inv(T_ref) @ T_est`` (translation norm, rotation angle).
(b) ``synthetic-1081``: one simulated Hokuyo UTM-30LX-like pair (1081 beams, -135 deg .. +135 deg,
    0.25 deg apart, 30 m max range) ray-cast exactly in a polygonal room + corridor with a few
    boxes, from two poses 0.30 m / 5 deg apart, range noise sigma 0.01 m (fixed seed). The true
    relative pose is the ground truth; the initial guess is the identity (``--init perturbed``:
    the truth times a 5 cm / 1.5 deg error).

Methods (all interleaved: every repeat visits every pair and runs the methods in a rotated order)
-------------------------------------------------------------------------------------------------
* ours, ``core`` and ``numpy``: ``registration.ICP(resolve_config(variant=v)).register(src, tgt, init)``
  with the variant's recommended defaults (``VARIANT_DEFAULTS``), for v = point_to_point and
  point_to_line; ``core`` with ``REGISTRATION_PURE_PYTHON`` removed from the environment,
  ``numpy`` with it set to 1 (``_bench_common.implementation``, entered outside the timer; the
  variable is read at every registration). The same ICP object and input ``Cloud``s serve both,
  built outside the timer (as ``evaluate_relations`` does); the timer covers everything
  ``register`` does: preparation (centring, normals), the kd-tree build, the loop, and the final
  diagnostic association + Hessian/covariance/gates. The warm-up runs of the two give the pose
  difference core vs numpy (the numpy loop is the reference: it should be at rounding level).
* Open3D lifted: Open3D's legacy ``registration_icp`` with ``TransformationEstimationPointToPlane``
  on the scans lifted to z = 0 (``open3d_lifted``), the same gate as our point_to_line default
  (``max_correspondence_distance``, 0.5 m) and the same iteration cap (50), Open3D's default
  relative fitness / rmse (1e-6), no robust kernel (ours: Cauchy, the variant default), from the
  same initial guess lifted to 3D. Its timer covers the preparation of its inputs as ours does:
  the lift, both ``PointCloud``s and the target normals. Normals: **ours, lifted** (the normals
  ``registration.preprocess.scan_normals`` gives from neighbouring beams, the ones our
  point_to_line uses, with z = 0). Open3D's own ``estimate_normals(KNN)`` cannot be used on a
  planar cloud: every neighbourhood has exactly zero variance along z, so every normal comes out
  as (0, 0, +-1) and forcing it into the plane leaves a zero vector (measured: all 1081 normals of
  the synthetic target, in-plane norm 0). With in-plane normals the 6-DoF point-to-plane system
  is singular in z, roll and pitch and Open3D's LDLT solve leaves those at zero: the pose stays
  planar, which the table checks (``O3D max off-plane``). Open3D runs with
  ``open3d.utility.set_max_threads(--o3d-threads)``, default 1: our 2D loop is single-threaded,
  and Open3D's OpenMP workers spin ~200 ms after a parallel call (``bench_3d.py``), which would
  slow the next method's run on this 2-core machine. Legacy Open3D reports no iteration count.
* textbook: the textbook ICP (Besl & McKay 1992) written straightforwardly in Python/numpy: for every source
  point, in a Python loop, a numpy row of squared distances to *all* target points and its argmin
  (O(N*M) per iteration); then the closed-form SVD fit (point_to_point, Arun et al.) or one
  Gauss-Newton step on ``n^T (R p + t - q)`` with target normals from neighbouring beams
  (point_to_line). No gates, no weights. Run twice: ``fixed`` = exactly as many iterations as ours
  (core) took on that pair; ``conv`` = its own convergence, ``|mse_prev - mse| < 1e-8``, capped at 50
  iterations like ours (point_to_line with nearest-neighbour pairs can end in a 2-cycle of
  associations that this test never catches: such runs are reported as capped). It is 5-150x
  slower than ours, so by default it runs in the first repeat only (``--textbook-repeats``;
  all 7 would add 2-3 min); ``--no-textbook`` drops it.
* kd query: one ``cKDTree.query(src, k=1, workers=1, distance_upper_bound=max_correspondence_distance)``
  of the full source cloud (placed at our final pose) against a tree of the target built as the
  numpy matcher builds it (scipy): the irreducible cost of one association in the numpy loop,
  and the yardstick of the loop overhead for both implementations.

How to read the tables
----------------------
* ``ms``: median over repeats of one registration; for aces-180, the median over pairs of those
  per-pair medians. ``iters``: iterations of the loop (median over pairs).
* ``core / numpy``: ratio of the medians (below 1: the core is faster); per-pair median alongside.
* ``ratio`` (textbook): per pair ``textbook ms / our ms``, then the median over pairs. Above 1
  means we are faster.
* ``overhead`` = ``our ms / (iters x kd-query ms)`` per pair, median over pairs (p90 alongside).
  1.0 would mean the registration costs as much as its iterations' scipy queries; everything
  above is bookkeeping, the solve, the per-registration fixed costs (kd-tree build, normals, the
  final diagnostic association, which is counted in ``our ms`` but not in ``iters``); below 1 the
  core's own searches are cheaper than scipy's. Target (the issue's, for the core) <= 0.5; the
  numpy rows are for reference (its earlier target was 2.0).
* errors: translation (m) / rotation (deg) against the relation or the ground truth, median and
  max over pairs. ``init err`` is the median error of the initial guess, for scale.
* the kd query, Open3D and the textbook use the clouds as given; ours centres them first (a
  translation, which changes neither the search cost nor the result).

Targets (the issue's; ratios of medians in this run, PASS / MISS with the figure)
-------------------------------------------------------------------------------
* point_to_line, ours (core) <= 0.5x Open3D lifted, on synthetic-1081 and on aces-180, at equal or
  better accuracy (our median errors <= Open3D's + 1 mm / 0.01 deg);
* aces-180 point_to_line: the core's loop overhead <= 0.5;
* the core / numpy ratio of every workload and variant, for the record (no target).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from _bench_common import (
    IMPLS,
    Output,
    core_rows,
    core_status,
    environment,
    implementation,
    interleaved,
    kd_matcher_tree,
    kd_query_seconds,
    med,
    pct,
    timed,
    verdict,
)

from registration import ICP, lie, resolve_config
from registration.evaluation import pose_error
from registration.io import read_carmen, read_relations, scan_to_cloud
from registration.io.scans2d import LaserScan
from registration.preprocess import scan_normals
from registration.types import Cloud

REPO = Path(__file__).resolve().parents[1]
ACES_LOG = REPO / "registration/resources/data/carmen-2d/aces.clf.bz2"
ACES_REL = REPO / "registration/resources/data/carmen-2d/aces.relations"
VARIANTS = ("point_to_point", "point_to_line")
OVERHEAD_TARGET = 0.5  # the issue's, for the compiled core (the numpy loop's earlier target was 2.0)
O3D_TARGET = 0.5  # ours (core) point_to_line / Open3D point-to-plane on the lifted scan
ACC_TOL_T, ACC_TOL_R = 0.001, 0.01  # m, deg: "equal or better accuracy" allowance (as bench_3d.py)
NOT_BUILT = "not built"
TEXTBOOK_TOL = 1e-8
TEXTBOOK_CAP = 50  # = our max_iterations default: both get the same budget


@dataclass
class Case:
    """One scan pair: source onto target, with its initial guess and reference pose."""

    workload: str
    source: Cloud
    target: Cloud
    init: np.ndarray
    T_ref: np.ndarray


# ============================================================================= workloads
def aces_cases(n_pairs: int, max_dt: float) -> tuple[list[Case], int]:
    """An evenly spaced, fixed subset of the ACES relations with ``t2 - t1 <= max_dt``."""
    scans = read_carmen(ACES_LOG)
    by_ts = {round(s.timestamp, 6): s for s in scans}
    rels = [r for r in read_relations(ACES_REL) if r.t2 - r.t1 <= max_dt]
    rels = [r for r in rels if round(r.t1, 6) in by_ts and round(r.t2, 6) in by_ts]
    n = min(n_pairs, len(rels))
    pick = np.unique(np.linspace(0, len(rels) - 1, n).round().astype(int))
    cases = []
    for i in pick:
        r = rels[i]
        s1, s2 = by_ts[round(r.t1, 6)], by_ts[round(r.t2, 6)]
        T_odo = lie.inverse(s1.T_world_laser) @ s2.T_world_laser
        cases.append(Case("aces-180", scan_to_cloud(s2, max_range=50.0), scan_to_cloud(s1, max_range=50.0),
                          T_odo, r.T_t1_t2))
    return cases, len(rels)


def _box(cx: float, cy: float, w: float, h: float, yaw_deg: float) -> np.ndarray:
    c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
    corners = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2.0
    return corners @ np.array([[c, s], [-s, c]]) + [cx, cy]


def scene_segments() -> np.ndarray:
    """(S, 2, 2) wall segments: an 8 x 6 m room with a pillar, a 2 m corridor to x = 20 m, four boxes."""
    walls = np.array([
        [0.0, 0.0], [5.0, 0.0], [5.0, 0.35], [5.4, 0.35], [5.4, 0.0], [8.0, 0.0],  # pillar notch
        [8.0, 2.0], [20.0, 2.0], [20.0, 4.2], [8.0, 4.2],  # corridor
        [8.0, 6.0], [2.5, 6.0], [0.0, 4.5],  # a slanted corner
    ])
    polys = [walls, _box(2.0, 1.4, 0.8, 0.6, 20.0), _box(5.6, 4.6, 1.0, 0.5, -10.0),
             _box(3.3, 3.6, 0.4, 0.4, 0.0), _box(13.0, 3.85, 0.9, 0.35, 0.0)]
    segs = [np.stack([p, np.roll(p, -1, axis=0)], axis=1) for p in polys]
    return np.concatenate(segs, axis=0)


def ray_cast(pose: np.ndarray, angles: np.ndarray, segs: np.ndarray, max_range: float) -> np.ndarray:
    """Exact ranges of the beams at ``angles`` (sensor frame) from ``pose`` (x, y, theta); no hit -> max_range."""
    o = pose[:2]
    ang = pose[2] + angles
    u = np.column_stack([np.cos(ang), np.sin(ang)])  # (K, 2)
    a, e = segs[:, 0], segs[:, 1] - segs[:, 0]  # (S, 2)
    ao = a - o

    def cross(p, q):
        return p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]

    den = cross(u[:, None, :], e[None, :, :])  # (K, S)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = cross(ao[None, :, :], e[None, :, :]) / den
        s = cross(ao[None, :, :], u[:, None, :]) / den
    hit = (np.abs(den) > 1e-12) & (t > 1e-9) & (s >= 0.0) & (s <= 1.0)
    r = np.where(hit, t, np.inf).min(axis=1)
    return np.where(np.isfinite(r), np.minimum(r, max_range), max_range)


def synthetic_case(seed: int, init_mode: str) -> Case:
    """The 1081-beam pair: target seen from pose A, source from pose B = A (+) (0.30 m, 5 deg)."""
    n, amin, inc, rmax = 1081, np.deg2rad(-135.0), np.deg2rad(0.25), 30.0
    angles = amin + inc * np.arange(n)
    segs = scene_segments()
    pose_a = np.array([3.6, 2.6, np.deg2rad(12.0)])
    T_a = lie.from_xytheta(*pose_a)
    T_ab = lie.from_xytheta(0.3 * np.cos(np.deg2rad(30.0)), 0.3 * np.sin(np.deg2rad(30.0)), np.deg2rad(5.0))
    T_b = T_a @ T_ab
    pose_b = np.array([T_b[0, 2], T_b[1, 2], np.arctan2(T_b[1, 0], T_b[0, 0])])
    rng = np.random.default_rng(seed)
    clouds = []
    for i, pose in enumerate((pose_a, pose_b)):
        r = ray_cast(pose, angles, segs, rmax)
        ret = r < rmax
        r = np.where(ret, r + rng.normal(0.0, 0.01, n), rmax)
        scan = LaserScan(ranges=r, angle_min=float(amin), angle_increment=float(inc), laser_pose=pose,
                         odom_pose=pose, timestamp=float(i), index=i)
        clouds.append(scan_to_cloud(scan, max_range=rmax))
    tgt, src = clouds
    init = np.eye(3) if init_mode == "identity" else T_ab @ lie.from_xytheta(0.05, -0.03, np.deg2rad(1.5))
    return Case("synthetic-1081", src, tgt, init, T_ab)


# ============================================================================= the textbook ICP
def _polyline_normals(q: np.ndarray) -> np.ndarray:
    """Normals of an ordered scan from its neighbouring beams (central differences, one-sided at the ends)."""
    tang = np.empty_like(q)
    tang[1:-1] = q[2:] - q[:-2]
    tang[0], tang[-1] = q[1] - q[0], q[-1] - q[-2]
    nrm = np.column_stack([-tang[:, 1], tang[:, 0]])
    return nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)


def textbook_icp(src: np.ndarray, tgt: np.ndarray, init: np.ndarray, metric: str, max_iter: int,
                 tol: float | None) -> tuple[np.ndarray, int]:
    """A textbook ICP with brute-force association: returns ``(T_target_source, iterations)``.

    ``tol=None`` runs exactly ``max_iter`` iterations; otherwise it stops once the mean squared
    error changes by less than ``tol``.
    """
    T = np.array(init, dtype=float)
    p = src @ T[:2, :2].T + T[:2, 2]
    normals = _polyline_normals(tgt) if metric == "point_to_line" else None
    n = p.shape[0]
    prev = np.inf
    it = 0
    while it < max_iter:
        it += 1
        # associate: brute force, one Python iteration per source point
        idx = np.empty(n, dtype=np.int64)
        for i in range(n):
            d2 = np.sum((tgt - p[i]) ** 2, axis=1)
            idx[i] = np.argmin(d2)
        q = tgt[idx]
        if metric == "point_to_point":
            mse = float(np.mean(np.sum((p - q) ** 2, axis=1)))
            pc, qc = p.mean(axis=0), q.mean(axis=0)
            H = (p - pc).T @ (q - qc)
            U, _, Vt = np.linalg.svd(H)
            R = Vt.T @ U.T
            if np.linalg.det(R) < 0:
                Vt[-1] *= -1.0
                R = Vt.T @ U.T
            t = qc - R @ pc
        else:
            nq = normals[idx]
            r = np.sum((p - q) * nq, axis=1)
            mse = float(np.mean(r * r))
            A = np.column_stack([nq, p[:, 0] * nq[:, 1] - p[:, 1] * nq[:, 0]])
            x = np.linalg.solve(A.T @ A, -A.T @ r)
            c, s = np.cos(x[2]), np.sin(x[2])
            R = np.array([[c, -s], [s, c]])
            t = x[:2]
        dT = np.eye(3)
        dT[:2, :2], dT[:2, 2] = R, t
        T = dT @ T
        p = p @ R.T + t
        if tol is not None and abs(prev - mse) < tol:
            break
        prev = mse
    return T, it


# ============================================================================= Open3D on the lifted scan
def lift_points(p: np.ndarray) -> np.ndarray:
    """(N, 2) -> (N, 3) with z = 0, C-contiguous float64 (what ``Vector3dVector`` copies fastest)."""
    out = np.zeros((p.shape[0], 3))
    out[:, :2] = p
    return out


def lift_pose(T: np.ndarray) -> np.ndarray:
    """A 2D pose (3 x 3) as the 3D pose (4 x 4) that moves the plane z = 0 within itself."""
    out = np.eye(4)
    out[:2, :2], out[:2, 3] = T[:2, :2], T[:2, 2]
    return out


def planar_pose(T: np.ndarray) -> tuple[np.ndarray, float]:
    """The 2D pose of a 4 x 4 pose, and how far it left the plane: max |entry| of its z row / column - identity."""
    out = np.eye(3)
    out[:2, :2], out[:2, 2] = T[:2, :2], T[:2, 3]
    dev = max(np.abs(T[2, :3] - [0.0, 0.0, 1.0]).max(), np.abs(T[:2, 2]).max(), abs(T[2, 3]))
    return out, float(dev)


def open3d_lifted(source: Cloud, target: Cloud, init: np.ndarray, gate: float, max_iter: int):
    """Open3D's legacy point-to-plane ICP on the scans lifted to z = 0, from the clouds as given.

    Everything is inside (and timed with) this call: the lift, the ``PointCloud`` construction, the
    target normals (``registration.preprocess.scan_normals``, our 2D preparation's, lifted with z = 0;
    see the module docstring for why not Open3D's own) and ``registration_icp`` with
    ``TransformationEstimationPointToPlane``, ``max_correspondence_distance = gate`` and
    ``ICPConvergenceCriteria(max_iteration=max_iter)`` (its default relative fitness / rmse 1e-6).

    Returns
    -------
    T : (3, 3) array
        ``T_target_source``, the planar part of Open3D's result.
    deviation : float
        How far Open3D's pose left the plane (0 when the solve stayed planar).
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    V3 = o3d.utility.Vector3dVector
    a = o3d.geometry.PointCloud(V3(lift_points(source.points)))
    b = o3d.geometry.PointCloud(V3(lift_points(target.points)))
    normals, _ = scan_normals(target)
    b.normals = V3(lift_points(normals))
    r = reg.registration_icp(a, b, gate, lift_pose(init), reg.TransformationEstimationPointToPlane(),
                             reg.ICPConvergenceCriteria(max_iteration=max_iter))
    return planar_pose(np.asarray(r.transformation))


# ============================================================================= the measurement
def _per_case(n: int, impls: tuple[str, ...] | None = None, fill=None):
    """Per-case slots: ``[fill] * n`` (a fresh list per case for ``fill="list"``), or a dict of them per impl."""
    def one():
        return [[] for _ in range(n)] if fill == "list" else [fill] * n

    return one() if impls is None else {i: one() for i in impls}


@dataclass
class Stats:
    """Per-case measurements of one (workload, variant); ``ours_s[impl][case]`` etc. for impl in ``impls``."""

    ours_s: dict  # impl -> per case: list of seconds over repeats
    iters: dict  # impl -> per case
    err: dict  # impl -> per case (m, deg)
    converged: dict  # impl -> per case
    poses: dict  # impl -> per case T_target_source (warm-up run)
    tb_fixed_s: list
    tb_conv_s: list
    kdq_s: list
    tb_iters: list
    tb_err: list
    init_err: list

    @classmethod
    def empty(cls, n: int, impls: tuple[str, ...]) -> Stats:
        return cls(_per_case(n, impls, "list"), _per_case(n, impls, 0), _per_case(n, impls), _per_case(n, impls, False),
                   _per_case(n, impls), _per_case(n, fill="list"), _per_case(n, fill="list"),
                   _per_case(n, fill="list"), _per_case(n, fill=0), _per_case(n), _per_case(n))


@dataclass
class Peer:
    """Per-case measurements of Open3D's point-to-plane on the lifted scans."""

    seconds: list
    err: list
    deviation: list

    @classmethod
    def empty(cls, n: int) -> Peer:
        return cls(_per_case(n, fill="list"), _per_case(n), _per_case(n, fill=0.0))


class Bench:
    """The measurement of one workload: every method on every case, interleaved.

    ``impls`` are the implementations of ours to run (``("core", "numpy")``, or ``("numpy",)`` when
    the core is not built); the first is the "primary" one, whose iterations fix the textbook's
    ``fixed`` run and whose final pose is where the kd-tree query is timed.
    """

    def __init__(self, cases: list[Case], impls: tuple[str, ...], tb_repeats: int, textbook: bool) -> None:
        self.cases, self.impls, self.tb_repeats, self.textbook = cases, impls, tb_repeats, textbook
        self.icps = {v: ICP(resolve_config(variant=v)) for v in VARIANTS}
        self.st = {v: Stats.empty(len(cases), impls) for v in VARIANTS}
        self.peer = Peer.empty(len(cases))
        p2l = self.icps["point_to_line"].cfg
        self.gate, self.cap = float(p2l.max_correspondence_distance), int(p2l.max_iterations)
        self.trees: dict = {}
        self.qpts: dict = {}

    def warm_up(self) -> None:
        """One untimed run of ours (every impl) and of Open3D per case: iterations, poses, errors, the kd trees."""
        for ci, c in enumerate(self.cases):
            self.trees[ci] = kd_matcher_tree(c.target.points)
            for v in VARIANTS:
                s = self.st[v]
                s.init_err[ci] = pose_error(c.init, c.T_ref)
                for impl in self.impls:
                    with implementation(impl):
                        res = self.icps[v].register(c.source, c.target, init=c.init)
                    s.iters[impl][ci] = res.iterations
                    s.converged[impl][ci] = bool(res.converged)
                    s.err[impl][ci] = pose_error(res.T_target_source, c.T_ref)
                    s.poses[impl][ci] = res.T_target_source
                self.qpts[ci, v] = lie.transform_points(s.poses[self.impls[0]][ci], c.source.points)
            T, dev = open3d_lifted(c.source, c.target, c.init, self.gate, self.cap)
            self.peer.err[ci], self.peer.deviation[ci] = pose_error(T, c.T_ref), dev

    def jobs(self) -> list[tuple[str, str | None]]:
        out = [(m, v) for v in VARIANTS for m in (*self.impls, "kdq")]
        if self.textbook:
            out += [(m, v) for v in VARIANTS for m in ("tb_fixed", "tb_conv")]
        return out + [("open3d", None)]

    def run(self, repeats: int) -> None:
        self.warm_up()
        jobs = self.jobs()
        for rep in range(repeats):
            for ci in range(len(self.cases)):
                for m, v in interleaved(jobs, rep, ci):
                    self.job(m, v, ci, rep)

    def job(self, m: str, v: str | None, ci: int, rep: int) -> None:
        c = self.cases[ci]
        if m in IMPLS:
            s = self.st[v]
            with implementation(m):  # outside the timer
                dt, res = timed(self.icps[v].register, c.source, c.target, init=c.init)
            s.ours_s[m][ci].append(dt)
            if res.iterations != s.iters[m][ci]:  # the loop is deterministic; flag it if not
                print(f"warning: {c.workload} case {ci} {v} {m}: iterations {res.iterations} != "
                      f"{s.iters[m][ci]}", file=sys.stderr)
        elif m == "kdq":
            self.st[v].kdq_s[ci].append(kd_query_seconds(self.trees[ci], self.qpts[ci, v], self.gate_of(v)))
        elif m == "open3d":
            dt, _ = timed(open3d_lifted, c.source, c.target, c.init, self.gate, self.cap)
            self.peer.seconds[ci].append(dt)
        elif rep < self.tb_repeats:
            self.textbook_job(m == "tb_fixed", v, ci)

    def gate_of(self, v: str) -> float:
        return float(self.icps[v].cfg.max_correspondence_distance)

    def textbook_job(self, fixed: bool, v: str, ci: int) -> None:
        c, s = self.cases[ci], self.st[v]
        n_iter = s.iters[self.impls[0]][ci] if fixed else TEXTBOOK_CAP
        dt, (T, it) = timed(textbook_icp, c.source.points, c.target.points, c.init, v, n_iter,
                            None if fixed else TEXTBOOK_TOL)
        (s.tb_fixed_s if fixed else s.tb_conv_s)[ci].append(dt)
        if not fixed:
            s.tb_iters[ci] = it
            s.tb_err[ci] = pose_error(T, c.T_ref)


@dataclass
class Result:
    """One workload's measurements, as the report reads them."""

    workload: str
    n: int
    st: dict  # variant -> Stats
    peer: Peer
    impls: tuple[str, ...]


# ============================================================================= the report
def _ms(x: float) -> str:
    if not np.isfinite(x):
        return "-"
    return f"{x * 1e3:.2f}" if x < 0.1 else f"{x * 1e3:.0f}"


def _err(errs, j: int, unit_fmt: str) -> str:
    a = np.array([e[j] for e in errs if e is not None])
    if a.size == 0:
        return "-"
    if a.size == 1:
        return format(a[0], unit_fmt)
    return f"{format(np.median(a), unit_fmt)} / {format(a.max(), unit_fmt)}"


def _medians(per_case: list) -> list[float]:
    return [med(x) for x in per_case]


def _ours_rows(r: Result) -> list[list[str]]:
    rows = []
    for v, s in r.st.items():
        init = f"{med([e[0] for e in s.init_err]):.4f} / {med([e[1] for e in s.init_err]):.3f}"
        for impl in IMPLS:
            if impl not in r.impls:
                rows.append([r.workload, v, impl, str(r.n), NOT_BUILT] + ["-"] * 5 + [init])
                continue
            ours, it = _medians(s.ours_s[impl]), s.iters[impl]
            rows.append([r.workload, v, impl, str(r.n), _ms(med(ours)), _ms(pct(ours, 90)),
                         f"{med(it):.0f} ({min(it)}-{max(it)})", _err(s.err[impl], 0, ".4f"),
                         _err(s.err[impl], 1, ".3f"), f"{sum(s.converged[impl])}/{r.n}", init])
    return rows


def _core_numpy_rows(r: Result) -> list[list[str]]:
    rows = []
    for v, s in r.st.items():
        if "core" not in r.impls:
            rows.append([r.workload, v, NOT_BUILT, _ms(med(_medians(s.ours_s["numpy"])))] + ["-"] * 4)
            continue
        core, num = _medians(s.ours_s["core"]), _medians(s.ours_s["numpy"])
        per_pair = [a / b for a, b in zip(core, num, strict=True)]
        dts = [pose_error(a, b) for a, b in zip(s.poses["core"], s.poses["numpy"], strict=True)]
        same_it = sum(a == b for a, b in zip(s.iters["core"], s.iters["numpy"], strict=True))
        rows.append([r.workload, v, _ms(med(core)), _ms(med(num)), f"{med(core) / med(num):.2f}",
                     f"{med(per_pair):.2f}", f"{same_it}/{r.n}",
                     f"{max(d[0] for d in dts):.1e} m / {max(d[1] for d in dts):.1e} deg"])
    return rows


def _textbook_rows(r: Result) -> list[list[str]]:
    rows = []
    for v, s in r.st.items():
        ours = _medians(s.ours_s[r.impls[0]])
        fx, cv = _medians(s.tb_fixed_s), _medians(s.tb_conv_s)
        r_fx = [a / b for a, b in zip(fx, ours, strict=True)]
        r_cv = [a / b for a, b in zip(cv, ours, strict=True)]
        capped = sum(it >= TEXTBOOK_CAP for it in s.tb_iters)
        rows.append([r.workload, v, f"{_ms(med(ours))} ({r.impls[0]})", _ms(med(fx)), f"{med(r_fx):.1f}",
                     _ms(med(cv)), f"{med(s.tb_iters):.0f}" + (f" ({capped} capped)" if capped else ""),
                     f"{med(r_cv):.1f}", _err(s.tb_err, 0, ".4f"), _err(s.tb_err, 1, ".3f")])
    return rows


def overhead(s: Stats, impl: str) -> list[float]:
    """Per case: our ms / (our iterations x one kd-tree query)."""
    return [t / (max(it, 1) * q) for t, it, q in zip(_medians(s.ours_s[impl]), s.iters[impl], _medians(s.kdq_s),
                                                     strict=True)]


def _overhead_rows(r: Result) -> list[list[str]]:
    rows = []
    for v, s in r.st.items():
        kdq = _medians(s.kdq_s)
        for impl in IMPLS:
            if impl not in r.impls:
                rows.append([r.workload, v, impl, NOT_BUILT] + ["-"] * 6)
                continue
            ovh, it = overhead(s, impl), s.iters[impl]
            target = f"<= {OVERHEAD_TARGET:.1f}" if impl == "core" else "(reference)"
            verd = f"{verdict(med(ovh), OVERHEAD_TARGET)} ({med(ovh):.2f})" if impl == "core" else "-"
            rows.append([r.workload, v, impl, _ms(med(_medians(s.ours_s[impl]))), f"{med(it):.0f}",
                         f"{med(kdq) * 1e6:.1f}", _ms(med([i * q for i, q in zip(it, kdq, strict=True)])),
                         f"{med(ovh):.2f} (p90 {pct(ovh, 90):.2f})", target, verd])
    return rows


def _open3d_rows(r: Result) -> list[list[str]]:
    o3d_ms = _medians(r.peer.seconds)
    s = r.st["point_to_line"]
    rows = []
    for impl in IMPLS:
        if impl not in r.impls:
            rows.append([r.workload, f"ours {impl}", NOT_BUILT] + ["-"] * 5)
            continue
        ours = _medians(s.ours_s[impl])
        rows.append([r.workload, f"ours {impl} point_to_line", _ms(med(ours)), _ms(med(o3d_ms)),
                     f"{med(ours) / med(o3d_ms):.2f}", f"{_err(s.err[impl], 0, '.4f')} | {_err(r.peer.err, 0, '.4f')}",
                     f"{_err(s.err[impl], 1, '.3f')} | {_err(r.peer.err, 1, '.3f')}",
                     f"{max(r.peer.deviation):.1e}"])
    return rows


def _accuracy_ok(ours_err: list, peer_err: list) -> bool:
    """Equal or better accuracy: our median errors <= Open3D's + ``ACC_TOL_T`` / ``ACC_TOL_R``."""
    return bool(med([e[0] for e in ours_err]) <= med([e[0] for e in peer_err]) + ACC_TOL_T
                and med([e[1] for e in ours_err]) <= med([e[1] for e in peer_err]) + ACC_TOL_R)


def _target_rows(r: Result) -> list[list[str]]:
    """The issue's targets on one workload: ours (core) point_to_line vs Open3D lifted, the core's loop overhead
    (ACES), and the core / numpy ratios (no target: for the record)."""
    s = r.st["point_to_line"]
    if "core" not in r.impls:
        rows = [[r.workload, f"point_to_line core / Open3D lifted <= {O3D_TARGET:g}", NOT_BUILT, "-",
                 "MISS (not built)"]]
        if r.workload == "aces-180":
            rows.append([r.workload, f"point_to_line core loop overhead <= {OVERHEAD_TARGET:g}", NOT_BUILT, "-",
                         "MISS (not built)"])
        return rows
    ours, o3d_ms = med(_medians(s.ours_s["core"])), med(_medians(r.peer.seconds))
    ratio, acc = ours / o3d_ms, _accuracy_ok(s.err["core"], r.peer.err)
    v = "PASS" if ratio <= O3D_TARGET and acc else "MISS"
    why = ([] if ratio <= O3D_TARGET else ["time"]) + ([] if acc else ["accuracy"])
    rows = [[r.workload, f"point_to_line core / Open3D lifted <= {O3D_TARGET:g}, equal or better accuracy",
             f"{_ms(ours)} / {_ms(o3d_ms)} ms", f"{ratio:.2f}x",
             f"{v} ({ratio:.2f}x{', ' + ' + '.join(why) if why else ''})"]]
    if r.workload == "aces-180":
        ovh = med(overhead(s, "core"))
        rows.append([r.workload, f"point_to_line core loop overhead <= {OVERHEAD_TARGET:g}",
                     f"{_ms(ours)} ms / {med(s.iters['core']):.0f} it", f"{ovh:.2f}",
                     f"{verdict(ovh, OVERHEAD_TARGET)} ({ovh:.2f})"])
    for v_, s_ in r.st.items():
        c, n = med(_medians(s_.ours_s["core"])), med(_medians(s_.ours_s["numpy"]))
        rows.append([r.workload, f"{v_} core / numpy (no target)", f"{_ms(c)} / {_ms(n)} ms", f"{c / n:.2f}x", "-"])
    return rows


def report(out: Output, results: list[Result], textbook: bool) -> None:
    """Print the tables: ours (core, numpy), core vs numpy, textbook, loop overhead, Open3D lifted, targets."""
    out.table("Our ICP: registration.ICP(resolve_config(variant=v)).register, variant defaults",
              ["workload", "variant", "impl", "pairs", "ms", "ms p90", "iters (range)", "err t [m] med / max",
               "err r [deg] med / max", "converged", "init err t / r"],
              [row for r in results for row in _ours_rows(r)],
              caption="ms: median over repeats per pair, then median (p90) over pairs. err: vs relations / truth; "
                      "init err: of the initial guess (odometry / identity), median, m / deg.")
    out.table("Compiled core vs numpy loop (the same ICP objects; REGISTRATION_PURE_PYTHON=1 around the numpy calls)",
              ["workload", "variant", "core ms", "numpy ms", "core / numpy", "per-pair median", "same iters",
               "max pose diff core vs numpy"], [row for r in results for row in _core_numpy_rows(r)],
              caption="core / numpy: ratio of the medians; per-pair median: median over pairs of the per-pair ratio. "
                      "The numpy loop is the reference: the pose difference should be ~1e-12 or less.")
    if textbook:
        out.table("Textbook brute-force O(N*M) ICP (Python loop over source points) on the same pairs",
                  ["workload", "variant", "ours ms", "tb fixed ms", "ratio fixed", "tb conv ms", "tb iters",
                   "ratio conv", "tb err t [m]", "tb err r [deg]"], [row for r in results for row in _textbook_rows(r)],
                  caption=f"fixed: as many iterations as ours; conv: |d mse| < {TEXTBOOK_TOL:g} "
                          f"(cap {TEXTBOOK_CAP}). ratio = textbook ms / our ms, per pair, median over pairs.")
    out.table("Loop overhead: our ms / (iters x one kd-tree query of the full source cloud)",
              ["workload", "variant", "impl", "ours ms", "iters", "kd query us", "iters x query ms", "overhead",
               "target", "verdict"], [row for r in results for row in _overhead_rows(r)],
              caption="kd query: scipy cKDTree.query(k=1, workers=1, distance_upper_bound as our matcher) at our "
                      "final pose; median over pairs. our ms includes prepare, tree build and the final "
                      "diagnostic association. Below 1.0: the whole registration costs less than its "
                      "iterations' scipy queries would.")
    out.table("Open3D legacy point-to-plane on the scans lifted to z = 0 (target normals: our scan normals, lifted)",
              ["workload", "ours", "ours ms", "Open3D ms", "ours / Open3D", "err t [m] ours | O3D (med / max)",
               "err r [deg] ours | O3D (med / max)", "O3D max off-plane"], [row for r in results for row in
                                                                            _open3d_rows(r)],
              caption="Open3D ms includes the lift, PointCloud construction and the target normals. O3D max "
                      "off-plane: largest |z row / column - identity| of its pose over pairs (0: the solve stayed "
                      "planar).")
    rows = [row for r in results for row in _target_rows(r)]
    out.table("The issue's 2D targets (ratios of medians in this run)", ["workload", "target", "measured", "figure",
                                                                         "verdict"], rows,
              caption=f"equal or better accuracy: our median errors <= Open3D's + {ACC_TOL_T * 1e3:g} mm / "
                      f"{ACC_TOL_R:g} deg.")
    verdicts = [row[-1] for row in rows if row[-1] != "-"]
    n_pass = sum(v.startswith("PASS") for v in verdicts)
    out.note(f"2D targets: {n_pass}/{len(verdicts)} PASS -> {'PASS' if n_pass == len(verdicts) else 'MISS'}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", type=int, default=100, help="ACES pairs (fixed, evenly spaced subset; default 100)")
    ap.add_argument("--repeats", type=int, default=7, help="timed repeats of every method (default 7)")
    ap.add_argument("--textbook-repeats", type=int, default=1,
                    help="repeats of the (slow) textbook runs, the first ones of --repeats (default 1)")
    ap.add_argument("--no-textbook", action="store_true", help="skip the textbook comparison")
    ap.add_argument("--o3d-threads", type=int, default=1,
                    help="open3d.utility.set_max_threads (default 1, as our single-threaded 2D loop)")
    ap.add_argument("--max-dt", type=float, default=5.0, help="relations with t2 - t1 <= this (s)")
    ap.add_argument("--init", choices=("identity", "perturbed"), default="identity",
                    help="initial guess of the synthetic pair")
    ap.add_argument("--seed", type=int, default=7, help="range-noise seed of the synthetic pair")
    ap.add_argument("--quick", action="store_true",
                    help="8 ACES pairs, 3 repeats (about 15 s)")
    ap.add_argument("--plain", action="store_true", help="plain-text tables even when rich is installed")
    args = ap.parse_args(argv)
    if args.quick:
        args.pairs, args.repeats = min(args.pairs, 8), min(args.repeats, 3)
    # the textbook is 5-150x slower than ours: one run is precise enough for its ratio, and all
    # repeats of it would take 2-3 min of the default run
    tb_repeats = max(1, min(args.textbook_repeats, args.repeats))
    textbook = not args.no_textbook

    import open3d as o3d

    o3d.utility.set_max_threads(args.o3d_threads)
    out = Output(plain=args.plain)
    t_start = time.perf_counter()
    has_core, core_text = core_status()
    impls = IMPLS if has_core else ("numpy",)
    aces, n_rel = aces_cases(args.pairs, args.max_dt)
    synth = synthetic_case(args.seed, args.init)
    env = environment() + core_rows(has_core, core_text) + [
        ("open3d", f"{o3d.__version__}, {o3d.utility.get_max_threads()} thread(s)"),
        ("repeats", f"{args.repeats} (textbook {tb_repeats if textbook else 0}), interleaved"),
        ("aces-180", f"{len(aces)} of {n_rel} relations with t2-t1 <= {args.max_dt:g} s, "
                     f"~{med([len(c.source) for c in aces]):.0f} points/scan, init = odometry"),
        ("synthetic-1081", f"{len(synth.source)} / {len(synth.target)} points, 0.30 m / 5 deg apart, "
                           f"sigma 0.01 m, init = {args.init}"),
    ]
    out.header("bench_2d: registration 2D speed benchmark", env)
    if not has_core:
        out.note(f"NOTE: the compiled core is not available ({core_text}): its rows are printed as "
                 f"'{NOT_BUILT}' and its targets as MISS; build it (README, 'Compiled core') to measure them.")
    results = []
    for wl, cases in (("aces-180", aces), ("synthetic-1081", [synth])):
        bench = Bench(cases, impls, tb_repeats, textbook)
        bench.run(args.repeats)
        results.append(Result(wl, len(cases), bench.st, bench.peer, impls))
    report(out, results, textbook)
    out.note(f"total wall time {time.perf_counter() - t_start:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
