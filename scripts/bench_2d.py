"""2D speed benchmark of ``registration``'s ICP: time per registration, against a textbook ICP, loop overhead.

Run: ``cd /work/main && .venv/bin/python scripts/bench_2d.py`` (about 90 s on 2 cores; ``--quick``
for a ~10 s smoke run: 8 pairs, 3 repeats, 1 textbook repeat; ``--help`` for the options).
Nothing is written; everything is printed.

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
* ours: ``registration.ICP(resolve_config(variant=v)).register(src, tgt, init)`` with the
  variant's recommended defaults (``VARIANT_DEFAULTS``), for v = point_to_point and point_to_line.
  The ICP object and the input ``Cloud``s are built outside the timer (as ``evaluate_relations``
  does); the timer covers everything ``register`` does: preparation (centring, normals), the
  kd-tree build, the loop, and the final diagnostic association + Hessian/covariance/gates.
* textbook: the textbook ICP (Besl & McKay 1992) written straightforwardly in Python/numpy: for every source
  point, in a Python loop, a numpy row of squared distances to *all* target points and its argmin
  (O(N*M) per iteration); then the closed-form SVD fit (point_to_point, Arun et al.) or one
  Gauss-Newton step on ``n^T (R p + t - q)`` with target normals from neighbouring beams
  (point_to_line). No gates, no weights. Run twice: ``fixed`` = exactly as many iterations as ours
  took on that pair; ``conv`` = its own convergence, ``|mse_prev - mse| < 1e-8``, capped at 50
  iterations like ours (point_to_line with nearest-neighbour pairs can end in a 2-cycle of
  associations that this test never catches: such runs are reported as capped).
* kd query: one ``cKDTree.query(src, k=1, workers=1, distance_upper_bound=max_correspondence_distance)``
  of the full source cloud (placed at our final pose) against a tree of the target built as our
  matcher builds it: the irreducible cost of one association.

How to read the tables
----------------------
* ``ms``: median over repeats of one registration; for aces-180, the median over pairs of those
  per-pair medians. ``iters``: iterations of the loop (median over pairs).
* ``ratio`` (textbook): per pair ``textbook ms / our ms``, then the median over pairs. Above 1
  means we are faster.
* ``overhead`` = ``our ms / (iters x kd-query ms)`` per pair, median over pairs (p90 alongside).
  1.0 would mean the loop costs nothing but its searches; everything above is Python/numpy
  bookkeeping, the solve, the per-registration fixed costs (kd-tree build, normals, the final
  diagnostic association, which is counted in ``our ms`` but not in ``iters``). Target <= 2.0,
  PASS/MISS per row.
* errors: translation (m) / rotation (deg) against the relation or the ground truth, median and
  max over pairs. ``init err`` is the median error of the initial guess, for scale.
* the kd query and the textbook use the clouds as given; ours centres them first (a translation,
  which changes neither the search cost nor the result).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from _bench_common import (
    Output,
    environment,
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
from registration.types import Cloud

REPO = Path(__file__).resolve().parents[1]
ACES_LOG = REPO / "registration/resources/data/carmen-2d/aces.clf.bz2"
ACES_REL = REPO / "registration/resources/data/carmen-2d/aces.relations"
VARIANTS = ("point_to_point", "point_to_line")
OVERHEAD_TARGET = 2.0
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


# ============================================================================= the measurement
@dataclass
class Stats:
    """Per-case measurements of one (workload, variant)."""

    ours_s: list  # per case: list of seconds over repeats
    tb_fixed_s: list
    tb_conv_s: list
    kdq_s: list
    iters: list  # per case
    tb_iters: list
    err: list  # per case (m, deg)
    tb_err: list
    init_err: list
    converged: list


def measure(cases: list[Case], repeats: int, tb_repeats: int, textbook: bool) -> dict[str, Stats]:
    icps = {v: ICP(resolve_config(variant=v)) for v in VARIANTS}
    nc = len(cases)
    st = {v: Stats([[] for _ in range(nc)], [[] for _ in range(nc)], [[] for _ in range(nc)],
                   [[] for _ in range(nc)], [0] * nc, [0] * nc, [None] * nc, [None] * nc, [None] * nc, [False] * nc)
          for v in VARIANTS}
    trees, qpts, bounds = {}, {}, {v: icps[v].cfg.max_correspondence_distance for v in VARIANTS}
    # warm-up (not timed): our result gives the iteration count for the fixed textbook run and the
    # final pose at which the kd-tree query is timed
    for ci, c in enumerate(cases):
        trees[ci] = kd_matcher_tree(c.target.points)
        for v in VARIANTS:
            res = icps[v].register(c.source, c.target, init=c.init)
            s = st[v]
            s.iters[ci] = res.iterations
            s.converged[ci] = bool(res.converged)
            s.err[ci] = pose_error(res.T_target_source, c.T_ref)
            s.init_err[ci] = pose_error(c.init, c.T_ref)
            qpts[ci, v] = lie.transform_points(res.T_target_source, c.source.points)

    jobs = [(m, v) for v in VARIANTS for m in ("ours", "tb_fixed", "tb_conv", "kdq")]
    for rep in range(repeats):
        for ci, c in enumerate(cases):
            for m, v in interleaved(jobs, rep, ci):
                s = st[v]
                if m == "ours":
                    dt, res = timed(icps[v].register, c.source, c.target, init=c.init)
                    s.ours_s[ci].append(dt)
                    if res.iterations != s.iters[ci]:  # the loop is deterministic; flag it if not
                        print(f"warning: {c.workload} case {ci} {v}: iterations {res.iterations} != "
                              f"{s.iters[ci]}", file=sys.stderr)
                elif m == "kdq":
                    s.kdq_s[ci].append(kd_query_seconds(trees[ci], qpts[ci, v], bounds[v]))
                elif textbook and rep < tb_repeats:
                    fixed = m == "tb_fixed"
                    dt, (T, it) = timed(textbook_icp, c.source.points, c.target.points, c.init, v,
                                        s.iters[ci] if fixed else TEXTBOOK_CAP, None if fixed else TEXTBOOK_TOL)
                    (s.tb_fixed_s if fixed else s.tb_conv_s)[ci].append(dt)
                    if not fixed:
                        s.tb_iters[ci] = it
                        s.tb_err[ci] = pose_error(T, c.T_ref)
    return st


# ============================================================================= the report
def _ms(x: float) -> str:
    return f"{x * 1e3:.2f}" if x < 0.1 else f"{x * 1e3:.0f}"


def _err(errs, j: int, unit_fmt: str) -> str:
    a = np.array([e[j] for e in errs if e is not None])
    if a.size == 0:
        return "-"
    if a.size == 1:
        return format(a[0], unit_fmt)
    return f"{format(np.median(a), unit_fmt)} / {format(a.max(), unit_fmt)}"


def report(out: Output, results: list[tuple[str, int, dict[str, Stats]]], textbook: bool) -> None:
    rows_a, rows_b, rows_c = [], [], []
    for wl, n, st in results:
        for v, s in st.items():
            ours = [med(x) for x in s.ours_s]
            kdq = [med(x) for x in s.kdq_s]
            init_t = med([e[0] for e in s.init_err])
            init_r = med([e[1] for e in s.init_err])
            rows_a.append([wl, v, str(n), _ms(med(ours)), _ms(pct(ours, 90)),
                           f"{med(s.iters):.0f} ({min(s.iters)}-{max(s.iters)})", _err(s.err, 0, ".4f"),
                           _err(s.err, 1, ".3f"), f"{init_t:.4f} / {init_r:.3f}", f"{sum(s.converged)}/{n}"])
            if textbook:
                fx = [med(x) for x in s.tb_fixed_s]
                cv = [med(x) for x in s.tb_conv_s]
                r_fx = [a / b for a, b in zip(fx, ours, strict=True)]
                r_cv = [a / b for a, b in zip(cv, ours, strict=True)]
                capped = sum(it >= TEXTBOOK_CAP for it in s.tb_iters)
                rows_b.append([wl, v, _ms(med(ours)), _ms(med(fx)), f"{med(r_fx):.1f}", _ms(med(cv)),
                               f"{med(s.tb_iters):.0f}" + (f" ({capped} capped)" if capped else ""),
                               f"{med(r_cv):.1f}", _err(s.tb_err, 0, ".4f"), _err(s.tb_err, 1, ".3f")])
            ovh = [t / (max(it, 1) * q) for t, it, q in zip(ours, s.iters, kdq, strict=True)]
            rows_c.append([wl, v, _ms(med(ours)), f"{med(s.iters):.0f}", f"{med(kdq) * 1e6:.1f}",
                           _ms(med([it * q for it, q in zip(s.iters, kdq, strict=True)])),
                           f"{med(ovh):.2f}", f"{pct(ovh, 90):.2f}", f"<= {OVERHEAD_TARGET:.1f}",
                           f"{verdict(med(ovh), OVERHEAD_TARGET)} ({med(ovh):.2f})"])
    out.table("Our ICP: registration.ICP(resolve_config(variant=v)).register, variant defaults",
              ["workload", "variant", "pairs", "ms", "ms p90", "iters (range)", "err t [m] med / max",
               "err r [deg] med / max", "init err t / r", "converged"], rows_a,
              caption="ms: median over repeats per pair, then median (p90) over pairs. err: vs relations / truth; "
                      "init err: of the initial guess (odometry / identity), median, m / deg.")
    if textbook:
        out.table("Textbook brute-force O(N*M) ICP (Python loop over source points) on the same pairs",
                  ["workload", "variant", "ours ms", "tb fixed ms", "ratio fixed", "tb conv ms", "tb iters",
                   "ratio conv", "tb err t [m]", "tb err r [deg]"], rows_b,
                  caption=f"fixed: as many iterations as ours; conv: |d mse| < {TEXTBOOK_TOL:g} "
                          f"(cap {TEXTBOOK_CAP}). ratio = textbook ms / our ms, per pair, median over pairs.")
    out.table("Loop overhead: our ms / (iters x one kd-tree query of the full source cloud)",
              ["workload", "variant", "ours ms", "iters", "kd query us", "iters x query ms", "overhead",
               "p90", "target", "verdict"], rows_c,
              caption="kd query: cKDTree.query(k=1, workers=1, distance_upper_bound as our matcher) at our "
                      "final pose; median over pairs. our ms includes prepare, tree build and the final "
                      "diagnostic association.")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", type=int, default=100, help="ACES pairs (fixed, evenly spaced subset; default 100)")
    ap.add_argument("--repeats", type=int, default=7, help="timed repeats of every method (default 7)")
    ap.add_argument("--textbook-repeats", type=int, default=None,
                    help="repeats of the (slow) textbook runs, the first ones of --repeats (default: all)")
    ap.add_argument("--no-textbook", action="store_true", help="skip the textbook comparison")
    ap.add_argument("--max-dt", type=float, default=5.0, help="relations with t2 - t1 <= this (s)")
    ap.add_argument("--init", choices=("identity", "perturbed"), default="identity",
                    help="initial guess of the synthetic pair")
    ap.add_argument("--seed", type=int, default=7, help="range-noise seed of the synthetic pair")
    ap.add_argument("--quick", action="store_true",
                    help="8 ACES pairs, 3 repeats, 1 textbook repeat (about 10 s)")
    ap.add_argument("--plain", action="store_true", help="plain-text tables even when rich is installed")
    args = ap.parse_args(argv)
    if args.quick:
        args.pairs, args.repeats = min(args.pairs, 8), min(args.repeats, 3)
        if args.textbook_repeats is None:  # the textbook is 5-150x slower: one run is precise enough
            args.textbook_repeats = 1
    tb_repeats = args.repeats if args.textbook_repeats is None else max(1, min(args.textbook_repeats, args.repeats))
    textbook = not args.no_textbook

    out = Output(plain=args.plain)
    t_start = time.perf_counter()
    aces, n_rel = aces_cases(args.pairs, args.max_dt)
    synth = synthetic_case(args.seed, args.init)
    env = environment() + [
        ("repeats", f"{args.repeats} (textbook {tb_repeats if textbook else 0}), interleaved"),
        ("aces-180", f"{len(aces)} of {n_rel} relations with t2-t1 <= {args.max_dt:g} s, "
                     f"~{med([len(c.source) for c in aces]):.0f} points/scan, init = odometry"),
        ("synthetic-1081", f"{len(synth.source)} / {len(synth.target)} points, 0.30 m / 5 deg apart, "
                           f"sigma 0.01 m, init = {args.init}"),
    ]
    out.header("bench_2d: registration 2D speed benchmark", env)
    results = []
    for wl, cases in (("aces-180", aces), ("synthetic-1081", [synth])):
        results.append((wl, len(cases), measure(cases, args.repeats, tb_repeats, textbook)))
    report(out, results, textbook)
    out.note(f"total wall time {time.perf_counter() - t_start:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
