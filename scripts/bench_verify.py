"""Cost of the verification: registration time with ``verify.mode`` off, cheap and thorough, side by side.

Interleaved runs of the same registrations (ACES 2D pairs from odometry, the LiDAR pair under the
gicp and point_to_plane presets and at full resolution, a bunny pair under partial_overlap_3d);
prints the median time of each mode and the median of the per-pair ratio ``(cheap - off) / off``
(issue 11's target: at most 20 % for the cheap default). Machines are noisy: read the ratios, not the absolute times.

    python scripts/bench_verify.py [--repeats 5] [--aces 40]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import registration as reg
from registration import lie, resources
from registration.io import read_carmen, read_relations, scan_to_cloud


def _cases(n_aces: int):
    log = read_carmen(resources.data("carmen-2d/aces.clf.bz2"))
    by_ts = {round(s.timestamp, 6): s for s in log}
    rels = [r for r in read_relations(resources.data("carmen-2d/aces.relations")) if r.t2 - r.t1 <= 5.0]
    aces = []
    for r in rels[:: max(len(rels) // n_aces, 1)][:n_aces]:
        s1, s2 = by_ts[round(r.t1, 6)], by_ts[round(r.t2, 6)]
        aces.append((scan_to_cloud(s2), scan_to_cloud(s1), lie.inverse(s1.T_world_laser) @ s2.T_world_laser))
    yield "aces 2D (scan2d_robust)", "scan2d_robust", aces
    src = reg.io.load_cloud(resources.data("lidar-pair/source.ply"))
    tgt = reg.io.load_cloud(resources.data("lidar-pair/target.ply"))
    T = np.loadtxt(resources.data("lidar-pair/T_target_source.txt"))
    yield "lidar pair (gicp)", "gicp", [(src, tgt, T)]
    yield "lidar pair (point_to_plane)", "point_to_plane", [(src, tgt, T)]
    yield "lidar pair, full resolution (point_to_plane)", None, [(src, tgt, T)]
    b0 = reg.io.load_cloud(resources.data("bunny-scans/bun045.ply.xz"))
    b1 = reg.io.load_cloud(resources.data("bunny-scans/bun000.ply.xz"))
    yield "bunny 045->000 (partial_overlap_3d)", "partial_overlap_3d", [(b0, b1, np.eye(4))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--aces", type=int, default=40, help="ACES pairs")
    args = ap.parse_args()
    modes = ("off", "cheap", "thorough")
    head = ("case", "off ms", "cheap ms", "thorough ms", "cheap/off-1", "thorough/off")
    print(f"{head[0]:38s} {head[1]:>9s} {head[2]:>9s} {head[3]:>12s} {head[4]:>12s} {head[5]:>13s}")
    for name, preset, pairs in _cases(args.aces):
        times = {m: [] for m in modes}
        ratios, ratios_t = [], []
        for src, tgt, init in pairs:
            kw = {"config": preset} if preset else {"variant": "point_to_plane"}
            reg.align(src, tgt, init=init, **kw)  # warm-up (imports, caches)
            per = {m: [] for m in modes}
            for _ in range(args.repeats):
                for m in modes:  # interleaved: drifts in machine load hit every mode alike
                    t0 = time.perf_counter()
                    reg.align(src, tgt, init=init, verify={"mode": m}, **kw)
                    per[m].append(time.perf_counter() - t0)
            med = {m: float(np.median(v)) for m, v in per.items()}
            for m in modes:
                times[m].append(med[m])
            ratios.append(med["cheap"] / med["off"] - 1.0)
            ratios_t.append(med["thorough"] / med["off"])
        print(f"{name:38s} {1e3 * np.median(times['off']):9.2f} {1e3 * np.median(times['cheap']):9.2f} "
              f"{1e3 * np.median(times['thorough']):12.2f} {100 * np.median(ratios):11.1f}% "
              f"{np.median(ratios_t):12.2f}x")


if __name__ == "__main__":
    main()
