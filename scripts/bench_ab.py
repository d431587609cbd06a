"""Before / after: the workloads and configurations of ``bench_2d.py`` and ``bench_3d.py`` on two checkouts, in one run.

Run: ``.venv/bin/python scripts/bench_ab.py --a /path/to/old/checkout [--b /path/to/new] [--rounds 6]``
(``--quick`` for a smoke run). Nothing is written except the per-round JSON files in a temporary
folder; the table is printed.

How it measures
---------------
Each round runs, per checkout, one worker process for the 2D workloads and one for the 3D ones, as
the two benchmark scripts run (``PYTHONPATH=<checkout>``, the same interpreter and the same thread
settings: ``OMP_NUM_THREADS`` etc. = ``--threads``), alternating which checkout goes first (A B,
B A, ...): OpenMP threads left spinning by a 3D library call slow a 2D registration that follows.
A worker imports ``registration`` from its checkout and this folder's ``bench_2d`` / ``bench_3d``
for their workload builders (``aces_cases``, ``synthetic_case``,
``build_workloads``, ``our_configs``), which use only the public API, so both sides run the very
same workloads and configurations; it times ``ICP(cfg).register(source, target, init)`` (the ICP
object and the clouds built outside the timer, one untimed warm-up), ``--repeats`` times per
configuration, the configurations interleaved, a ``--settle`` pause before each 3D run (OpenMP
threads of the previous call spin for a while; see ``bench_3d.py``), and reports the median. 2D
workloads are timed as the sum over their pairs (ACES: ``--pairs`` pairs). The table gives, per
workload and configuration, the median over rounds of each side's medians and the ratio B / A;
the summary line the median and the spread of the ratios. Poses of A and B are compared too
(max difference of ``T_target_source`` entries): a refactor should not move them.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent


# ----------------------------------------------------------------------------- worker
def _cases(args) -> list[tuple[str, str, object, list]]:
    """(workload, configuration label, ICPConfig, [(source, target, init), ...]) of one benchmark (``--bench``)."""
    sys.path.insert(0, str(HERE))
    from registration import resolve_config

    out = []
    if args.bench == "2d":
        import bench_2d

        aces, _ = bench_2d.aces_cases(args.pairs, 5.0)
        synth = [bench_2d.synthetic_case(args.seed, "identity")]
        for name, cases in (("aces-180", aces), ("synthetic-1081", synth)):
            for v in bench_2d.VARIANTS:
                out.append((name, v, resolve_config(variant=v), [(c.source, c.target, c.init) for c in cases]))
        return out
    import bench_3d

    ns = argparse.Namespace(workloads=args.workloads_3d, seed=args.seed, sim_voxel=0.25, inits=["identity"])
    wls, _ = bench_3d.build_workloads(ns)
    for wl in wls:
        for key, _label, cfg in bench_3d.our_configs(wl, args.threads, 1.0, 0.25):
            if wl.voxel is None and not key.endswith(("native/point_to_plane", "open3d/point_to_plane",
                                                      "small_gicp/gicp")):
                continue  # full resolution: a few configurations only (seconds each)
            out.append((f"{wl.name}", key.removeprefix("ours/"), cfg, [(wl.src_cloud, wl.tgt_cloud, wl.init)]))
    return out


def worker(args) -> int:
    from registration import ICP

    cases = _cases(args)
    icps = [ICP(cfg) for _, _, cfg, _ in cases]
    poses, times = [], [[] for _ in cases]
    for icp, (_, _, _, pairs) in zip(icps, cases, strict=True):  # warm-up, and the poses
        poses.append([icp.register(s, t, init=T0).T_target_source.tolist() for s, t, T0 in pairs])
    for rep in range(args.repeats):
        order = list(range(len(cases)))
        k = rep % len(order)
        for i in order[k:] + order[:k]:
            workload, _, _, pairs = cases[i]
            if not workload.startswith(("aces", "synthetic")):
                time.sleep(args.settle)
            t0 = time.perf_counter()
            for s, t, T0 in pairs:
                icps[i].register(s, t, init=T0)
            times[i].append(time.perf_counter() - t0)
    rows = {f"{w}|{c}": {"ms": 1e3 * float(np.median(ts)), "poses": p}
            for (w, c, _, _), ts, p in zip(cases, times, poses, strict=True)}
    Path(args.out).write_text(json.dumps(rows))
    return 0


# ----------------------------------------------------------------------------- driver
def _run_side(checkout: Path, args, out: Path, bench: str) -> None:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(checkout)
    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[k] = str(args.threads)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--bench", bench, "--out", str(out), "--repeats",
           str(args.repeats), "--pairs", str(args.pairs), "--threads", str(args.threads), "--settle",
           str(args.settle), "--workloads-3d", *args.workloads_3d]
    subprocess.run(cmd, env=env, check=True, cwd=str(checkout))


def _pose_diff(a: list, b: list) -> float:
    return max(float(np.max(np.abs(np.asarray(x) - np.asarray(y)))) for x, y in zip(a, b, strict=True))


def driver(args) -> int:
    a, b = Path(args.a).resolve(), Path(args.b).resolve()
    results: dict[str, list[dict]] = {"A": [], "B": []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for side in (("A", "B") if r % 2 == 0 else ("B", "A")):
                rows: dict = {}
                for bench in ("2d", "3d"):  # one process each, as the two benchmark scripts run
                    out = Path(tmp) / f"{side}{r}{bench}.json"
                    _run_side(a if side == "A" else b, args, out, bench)
                    rows.update(json.loads(out.read_text()))
                results[side].append(rows)
            print(f"round {r + 1}/{args.rounds} done", file=sys.stderr)
    keys = list(results["A"][0])
    print(f"A = {a}\nB = {b}\n{args.rounds} rounds x {args.repeats} repeats, {args.threads} threads, "
          f"ACES {args.pairs} pairs (times: sum over the workload's pairs)\n")
    print(f"{'workload':<16} {'configuration':<42} {'A ms':>9} {'B ms':>9} {'B/A':>7} {'max |dT|':>9}")
    ratios = []
    for k in keys:
        ta = float(np.median([res[k]["ms"] for res in results["A"]]))
        tb = float(np.median([res[k]["ms"] for res in results["B"]]))
        dT = _pose_diff(results["A"][0][k]["poses"], results["B"][0][k]["poses"])
        ratios.append(tb / ta)
        w, c = k.split("|")
        print(f"{w:<16} {c:<42} {ta:9.2f} {tb:9.2f} {tb / ta:7.3f} {dT:9.1e}")
    q = np.percentile(ratios, [0, 25, 50, 75, 100])
    print(f"\nB/A over {len(ratios)} rows: median {q[2]:.3f}, quartiles {q[1]:.3f} / {q[3]:.3f}, "
          f"range {q[0]:.3f} .. {q[4]:.3f}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", help="the 'before' checkout (its root folder)")
    ap.add_argument("--b", default=str(REPO), help="the 'after' checkout (default: this one)")
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--pairs", type=int, default=100, help="ACES pairs")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--settle", type=float, default=0.1, help="pause before each 3D run (s)")
    ap.add_argument("--workloads-3d", nargs="*", default=["lidar-0.25", "lidar-0.5", "lidar-full", "sim-0.25"])
    ap.add_argument("--quick", action="store_true", help="2 rounds x 2 repeats, 20 pairs, lidar-0.25 only")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--bench", choices=("2d", "3d"), default="2d", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.quick:
        args.rounds, args.repeats, args.pairs, args.workloads_3d = 2, 2, 20, ["lidar-0.25"]
    if args.worker:
        return worker(args)
    if not args.a:
        ap.error("--a (the 'before' checkout) is required")
    return driver(args)


if __name__ == "__main__":
    sys.exit(main())
