"""What inspecting a registration costs: the null inspector against none, and ``RerunInspector`` for scale.

Run: ``cd /work/main && .venv/bin/python scripts/bench_inspector_overhead.py`` (about a minute on 2
cores; ``--quick`` for a ~10 s smoke run; ``--help`` for the options). Nothing is kept on disk (the
Rerun recording goes to a temporary directory); everything is printed (``--json PATH`` also saves it).

Workloads
---------
(a) ``aces-180``: real ACES scan pairs (``registration/resources/data/carmen-2d``) built as ``registration.evaluation``
    builds them: relations with ``t2 - t1 <= 5 s``, an evenly spaced subset of ``--pairs`` of them; the
    scan at t2 is the source, the scan at t1 the target, the initial guess the odometry
    ``inv(T_world_laser(t1)) @ T_world_laser(t2)``. Config: ``--variant`` (default point_to_line,
    its recommended defaults).
(b) ``lidar-pair``: the bundled 3D pair (``registration/resources/data/lidar-pair``, ``registration.io.load_cloud``),
    config ``point_to_plane`` (coarse to fine, 1 / 0.5 / 0.25 m voxels), identity initial guess.

Methods
-------
* ``none``: ``ICP(cfg).register(src, tgt, init)``; no inspector (the loop skips every hook).
* ``null``: the same with ``inspector=NullInspector()``. ``ICP`` recognises the null inspector and
  drops it, so the loop builds no ``IterationState`` for it (the model below then counts 0 us).
* ``rerun`` (information only): ``RerunInspector`` logging into one recording written to a temporary
  ``.rrd`` (a fresh inspector per registration, all on the same timelines, built outside the timer).

The ``ICP`` objects and clouds are built outside the timer; the timer covers one ``register`` call.
Every repeat visits every pair and runs the methods in a rotated order (``interleaved``), after one
untimed warm-up run of each method on each pair.

How to read the tables
----------------------
* ``ms``: median over repeats of one registration (for aces-180: median over pairs of the per-pair
  medians); ``iters``: iterations (median over pairs).
* ``ratio``: the method's time over ``none``'s, computed within each repeat (the two runs are
  adjacent in time, so slow phases of the machine cancel), then the median over repeats and pairs.
  ``sum ratio``: the sum over pairs of the per-pair medians, over the same sum for ``none``.
  ``min ratio``: per pair, the fastest run over ``none``'s fastest (least sensitive to a loaded
  machine), median over pairs.
* ``us/iter``: ``(median - none median) / iterations``, the cost per loop iteration.
* Target: null-inspector overhead (``ratio - 1``) <= 2 % on both workloads (PASS / MISS; the exit
  code is 1 on a MISS of the measured ratio).
* The second table models the null overhead without timing noise: the loop's per-iteration inspector
  statements (uncentred pose, ``IterationState``, the call) timed alone (``hook us``, best of 5),
  times the iterations, over ``none``'s median time, per pair. On a loaded machine the measured
  ratios scatter by several per cent; the model tells whether a MISS is real.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np
from _bench_common import Output, environment, interleaved, med, pct, verdict

from registration import ICP, lie, resolve_config
from registration.icp.hooks import IterationState, NullInspector
from registration.io import load_cloud, read_carmen, read_relations, scan_to_cloud
from registration.preprocess import translation as _translation

REPO = Path(__file__).resolve().parents[1]
ACES_LOG = REPO / "registration/resources/data/carmen-2d/aces.clf.bz2"
ACES_REL = REPO / "registration/resources/data/carmen-2d/aces.relations"
LIDAR = REPO / "registration/resources/data/lidar-pair"
TARGET_OVERHEAD = 0.02


def aces_pairs(n_pairs: int, max_dt: float = 5.0) -> list[tuple]:
    """(source, target, init) for an evenly spaced subset of the ACES relations (as ``evaluation``)."""
    scans = read_carmen(ACES_LOG)
    by_ts = {round(s.timestamp, 6): s for s in scans}
    rels = [r for r in read_relations(ACES_REL) if r.t2 - r.t1 <= max_dt]
    rels = [r for r in rels if round(r.t1, 6) in by_ts and round(r.t2, 6) in by_ts]
    pick = np.unique(np.linspace(0, len(rels) - 1, min(n_pairs, len(rels))).round().astype(int))
    out = []
    for i in pick:
        s1, s2 = by_ts[round(rels[i].t1, 6)], by_ts[round(rels[i].t2, 6)]
        T_odo = lie.inverse(s1.T_world_laser) @ s2.T_world_laser
        out.append((scan_to_cloud(s2, max_range=50.0), scan_to_cloud(s1, max_range=50.0), T_odo))
    return out


def lidar_pair() -> list[tuple]:
    return [(load_cloud(LIDAR / "source.ply"), load_cloud(LIDAR / "target.ply"), None)]


class _RerunFactory:
    """Fresh ``RerunInspector`` per registration, all in one recording in a temporary directory."""

    def __init__(self, tmp: Path) -> None:
        import rerun as rr

        from registration.viz.rerun_inspector import RerunInspector

        self._cls = RerunInspector
        self.rec = rr.RecordingStream("bench_inspector_overhead")
        self.rec.save(str(tmp / "bench.rrd"))
        self.n = 0

    def __call__(self):
        self.n += 1
        # the same timelines for every run (runs overwrite each other's steps): rerun-sdk's memory
        # grows faster than the data with the number of distinct timelines
        return self._cls(recording=self.rec, blueprint=False)

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


def hook_seconds(dim: int, k: int = 200, number: int = 20_000) -> float:
    """Seconds of the loop's per-iteration inspector work with a null inspector, measured alone.

    The two statements that ``ICP._run_level`` runs when an inspector is set (the uncentred pose, the
    ``IterationState`` and the hook call), on arrays of the usual sizes; best of 5 timings.
    """
    T = np.eye(dim + 1)
    c_t, from_c = np.full(dim, 1.5), _translation(np.full(dim, -0.5))
    sel, w = np.arange(k), np.ones(k)
    insp = NullInspector()

    def hook():
        T_world = _translation(c_t) @ T @ lie.inverse(from_c)
        insp.on_iteration(IterationState(0, 1, T_world, sel, sel, w, w, 0.1, None, 0.1, 0.1))

    return min(timeit.repeat(hook, number=number, repeat=5)) / number


def run_workload(name: str, pairs: list[tuple], cfg, repeats: int, methods: list[str], rerun_factory) -> dict:
    """Time every method on every pair, interleaved; returns per-pair medians, ratios and iterations."""
    icp_none, icp_null = ICP(cfg), ICP(cfg, inspector=NullInspector())
    times = {m: np.full((len(pairs), repeats), np.nan) for m in methods}
    iters = np.zeros(len(pairs), dtype=int)

    def once(method: str, pair: tuple) -> tuple[float, int]:
        src, tgt, init = pair
        if method == "none":
            icp = icp_none
        elif method == "null":
            icp = icp_null
        else:
            icp = ICP(cfg, inspector=rerun_factory())
        t0 = time.perf_counter()
        res = icp.register(src, tgt, init=init)
        return time.perf_counter() - t0, res.iterations

    for p, pair in enumerate(pairs):  # warm-up (caches, lazy imports, the Rerun batcher thread)
        for m in methods:
            _, iters[p] = once(m, pair)
    for rep in range(repeats):
        for p, pair in enumerate(pairs):
            for m in interleaved(methods, rep, salt=p):
                times[m][p, rep], n_it = once(m, pair)
                if m == "none":
                    iters[p] = n_it
    medians = {m: np.median(t, axis=1) for m, t in times.items()}
    # ICP drops a NullInspector at construction, so the loop then does no per-iteration hook work
    hook = 0.0 if ICP(cfg, inspector=NullInspector()).inspector is None else hook_seconds(pairs[0][0].dim)
    out = {"workload": name, "pairs": len(pairs), "repeats": repeats, "iterations": iters.tolist(), "methods": {},
           "hook_us": hook * 1e6, "modelled_null_ratio": 1.0 + med(hook * iters / medians["none"])}
    for m in methods:
        paired = times[m] / times["none"]  # within-repeat ratios
        out["methods"][m] = {
            "ms_median": med(medians[m]) * 1e3,
            "ms_sum": float(medians[m].sum() * 1e3),
            "ratio_paired_median": med(paired),
            "ratio_paired_p10": pct(paired, 10),
            "ratio_paired_p90": pct(paired, 90),
            "ratio_sum": float(medians[m].sum() / medians["none"].sum()),
            "ratio_min": float(np.median(np.min(times[m], axis=1) / np.min(times["none"], axis=1))),
            "us_per_iteration": med((medians[m] - medians["none"]) / np.maximum(iters, 1)) * 1e6,
        }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pairs", type=int, default=40, help="ACES pairs (default 40)")
    ap.add_argument("--repeats-2d", type=int, default=15, help="repeats of every ACES pair (default 15)")
    ap.add_argument("--repeats-3d", type=int, default=15, help="repeats of the lidar pair (default 15)")
    ap.add_argument("--variant", default="point_to_line", help="2D variant (default point_to_line)")
    ap.add_argument("--no-rerun", action="store_true", help="skip the RerunInspector runs")
    ap.add_argument("--quick", action="store_true", help="8 pairs, 5 / 5 repeats")
    ap.add_argument("--plain", action="store_true", help="plain-text tables (no rich)")
    ap.add_argument("--json", type=Path, help="also write the figures as JSON here")
    args = ap.parse_args(argv)
    if args.quick:
        args.pairs, args.repeats_2d, args.repeats_3d = 8, 5, 5

    out = Output(plain=args.plain)
    out.header("inspector overhead: environment", environment())
    methods = ["none", "null"]
    factory = None
    tmp = tempfile.TemporaryDirectory()
    if not args.no_rerun:
        try:
            factory = _RerunFactory(Path(tmp.name))
            methods.append("rerun")
        except ImportError:
            out.note("rerun-sdk not importable: RerunInspector runs skipped")
    workloads = [
        ("aces-180", aces_pairs(args.pairs), resolve_config(variant=args.variant), args.repeats_2d),
        ("lidar-pair", lidar_pair(), resolve_config(config="point_to_plane"), args.repeats_3d),
    ]
    results = []
    try:
        for name, pairs, cfg, reps in workloads:
            results.append(run_workload(name, pairs, cfg, reps, methods, factory))
    finally:
        if factory is not None:
            factory.close()
        tmp.cleanup()

    rows, ok, model_rows = [], True, []
    for r in results:
        model_rows.append([r["workload"], "null", f"{r['hook_us']:.2f}", f"{int(np.median(r['iterations']))}",
                           f"{r['methods']['none']['ms_median']:.3f}", f"{r['modelled_null_ratio']:.4f}",
                           verdict(r["modelled_null_ratio"] - 1.0, TARGET_OVERHEAD)])
        for m in methods:
            s = r["methods"][m]
            over = s["ratio_paired_median"] - 1.0
            check = ""
            if m == "null":
                check = verdict(over, TARGET_OVERHEAD)
                ok &= check == "PASS"
            rows.append([
                r["workload"], m, f"{r['pairs']} x {r['repeats']}", f"{int(np.median(r['iterations']))}",
                f"{s['ms_median']:.3f}", f"{s['ratio_paired_median']:.4f}",
                f"{s['ratio_paired_p10']:.3f} .. {s['ratio_paired_p90']:.3f}", f"{s['ratio_sum']:.4f}",
                f"{s['ratio_min']:.4f}",
                "" if m == "none" else f"{s['us_per_iteration']:.1f}", check,
            ])
    out.table("inspector overhead (time of one register call)",
              ["workload", "inspector", "pairs x reps", "iters", "ms", "ratio", "p10 .. p90", "sum ratio",
               "min ratio", "us/iter", f"null <= {TARGET_OVERHEAD:.0%}"], rows,
              caption="ratio: within-repeat time / none's time, median over repeats and pairs; rerun is for "
                      "information (it serialises every cloud and correspondence of every iteration).")
    out.table("null inspector, modelled: the loop's per-iteration hook work timed alone (noise-free)",
              ["workload", "inspector", "hook us", "iters", "none ms", "ratio", f"<= {TARGET_OVERHEAD:.0%}"],
              model_rows, caption="ratio: 1 + hook us x iterations / none ms per pair, median over pairs.")
    if args.json is not None:
        args.json.write_text(json.dumps({"environment": dict(environment()), "results": results}, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
