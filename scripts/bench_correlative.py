"""Speed and accuracy of the correlative branch-and-bound search on real ACES scan pairs.

For ``--pairs`` relations evenly spaced over the ACES relations file (Kümmerle et al. 2009), the
guess is the relation composed with a random offset (uniform over a disc of ``--offset`` metres,
any heading; fixed ``--seed``), and ``correlative_search`` looks over +-3 m and the full circle at
5 cm. Prints, per pair and overall: the time (median of ``--repeats`` runs per pair; median and
p90 over pairs), the best pose's error against the relation, success (within 0.15 m and 2 deg:
the correlative answer comes before any ICP refinement), and the work, ``n_evaluated`` against
the lattice size ``n_poses`` (what brute force would evaluate). Timing: ``time.perf_counter``,
one warm-up search first; machines are noisy, so read the load average in the header.

    python scripts/bench_correlative.py [--pairs 40] [--repeats 3] [--seed 0] [--max-points N] [--keep 0.75]
                                        [--hypotheses 24] [--quiet]

The defaults of ``--keep`` and ``--hypotheses`` are what ``align(..., search=...)`` asks of the
search (``global_alignment.min_relative_score``, and ``hypotheses`` times the candidates the
correlative method rescores by free space).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from _bench_common import environment, med, pct

from registration import lie, resources
from registration.globalreg.correlative import correlative_search
from registration.io.scans2d import read_carmen, read_relations, scan_to_cloud

WINDOW_M, WINDOW_RAD, RESOLUTION = 3.0, math.pi, 0.05
SUCCESS_M, SUCCESS_DEG = 0.15, 2.0
TARGET_MS = 50.0


def _pairs(n: int, seed: int, offset: float) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """(relation index, target points, source points, T relation, guess) for ``n`` relations."""
    scans = {s.timestamp: s for s in read_carmen(resources.data("carmen-2d/aces.clf.bz2"))}
    rels = read_relations(resources.data("carmen-2d/aces.relations"))
    rng = np.random.default_rng(seed)
    out = []
    for i in np.linspace(0, len(rels) - 1, n).round().astype(int):
        r = rels[i]
        rad, d = offset * math.sqrt(rng.uniform()), rng.uniform(0.0, 2.0 * math.pi)
        E = lie.from_xytheta(rad * math.cos(d), rad * math.sin(d), rng.uniform(-math.pi, math.pi))
        out.append((int(i), scan_to_cloud(scans[r.t1]).points, scan_to_cloud(scans[r.t2]).points, r.T_t1_t2,
                    r.T_t1_t2 @ E))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=40, help="ACES relations (evenly spaced)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per pair (median taken)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the guess offsets")
    ap.add_argument("--offset", type=float, default=2.0, help="largest guess offset (m); any heading")
    ap.add_argument("--max-points", type=int, default=None, help="subsample the source (default: all points)")
    ap.add_argument("--quiet", action="store_true", help="no per-pair lines")
    ap.add_argument("--keep", type=float, default=0.75,
                    help="hypotheses down to this share of the best (global_alignment.min_relative_score)")
    ap.add_argument("--hypotheses", type=int, default=24,
                    help="at most this many (global_alignment.hypotheses x the candidates the method rescores)")
    args = ap.parse_args(argv)

    for key, value in environment():
        print(f"{key:28s} {value}")
    print(f"search: +-{WINDOW_M} m, +-{math.degrees(WINDOW_RAD):.0f} deg, resolution {RESOLUTION} m, "
          f"max_points {args.max_points}; guess = relation x offset <= {args.offset} m, any heading, seed {args.seed}")
    pairs = _pairs(args.pairs, args.seed, args.offset)
    kw = dict(max_translation=WINDOW_M, max_rotation=WINDOW_RAD, resolution=RESOLUTION, max_points=args.max_points,
              keep=args.keep, max_hypotheses=args.hypotheses)
    _, tgt, src, _, guess = pairs[0]
    correlative_search(src, tgt, guess, **kw)  # warm-up: imports, first allocations

    rows = []
    if not args.quiet:
        print(f"\n{'rel':>4s} {'pts':>4s} {'ms':>7s} {'err m':>7s} {'err deg':>8s} {'score':>6s} {'hyp':>3s} "
              f"{'step deg':>8s} {'n_evaluated':>11s} {'n_poses':>11s} {'ratio':>8s}  ok")
    for index, tgt, src, T, guess in pairs:
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            s = correlative_search(src, tgt, guess, **kw)
            times.append(time.perf_counter() - t0)
        et, er = lie.pose_error(s.matches[0].T, T)
        ok = et <= SUCCESS_M and er <= SUCCESS_DEG
        any_ok = any(e[0] <= SUCCESS_M and e[1] <= SUCCESS_DEG for e in (lie.pose_error(m.T, T) for m in s.matches))
        rows.append((med(times) * 1e3, et, er, ok, any_ok, s.n_evaluated, s.n_poses))
        if not args.quiet:
            print(f"{index:4d} {len(src):4d} {rows[-1][0]:7.1f} {et:7.3f} {er:8.2f} {s.matches[0].score:6.3f} "
                  f"{len(s.matches):3d} {math.degrees(s.angular_step):8.4f} {s.n_evaluated:11,d} {s.n_poses:11,d} "
                  f"{s.n_evaluated / s.n_poses:8.2e}  {'yes' if ok else 'NO'}")

    ms, et, er, ok, any_ok, n_eval, n_poses = (np.array(c) for c in zip(*rows, strict=True))
    print(f"\npairs {len(rows)}, {args.repeats} timed runs each")
    print(f"time per search: median {med(ms):.1f} ms, p90 {pct(ms, 90):.1f} ms, max {ms.max():.1f} ms "
          f"(target: median <= {TARGET_MS:.0f} ms: {'PASS' if med(ms) <= TARGET_MS else 'MISS'})")
    print(f"best pose within {SUCCESS_M} m / {SUCCESS_DEG} deg of the relation: {ok.sum()}/{len(ok)} "
          f"({100 * ok.mean():.0f} %); some hypothesis within: {any_ok.sum()}/{len(ok)}")
    print(f"best pose error: translation median {med(et):.3f} m, p90 {pct(et, 90):.3f} m; "
          f"rotation median {med(er):.2f} deg, p90 {pct(er, 90):.2f} deg")
    print(f"work: n_evaluated median {med(n_eval):,.0f} of n_poses median {med(n_poses):,.0f} "
          f"(median ratio {med(n_eval / n_poses):.2e}, max {np.max(n_eval / n_poses):.2e})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
