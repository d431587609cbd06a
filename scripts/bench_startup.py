"""The CLI's cost: import plus first registration in a fresh process, compiled core vs numpy loop (vs a checkout).

Run: ``cd /work/main && .venv/bin/python scripts/bench_startup.py`` (about 1 min on 2 cores with the
default 6 runs; ``--quick``: 2 runs; ``--against PATH`` adds a second checkout; ``--help`` for the
options). Nothing is written; everything is printed.

What is timed
-------------
One command line in a fresh process, wall clock (``time.perf_counter`` around ``subprocess.run``):
interpreter start, ``import registration`` and the CLI, reading the files, the first (and only)
registration, the summary (``-q``: errors only, so no terminal output is timed), exit.

* ``aces #10 -> #12``: ``registration align aces.clf.bz2#10 aces.clf.bz2#12 -q`` (two scans of the
  bundled 180-beam CARMEN log, ``registration/resources/data/carmen-2d``; the log's odometry is the
  initial guess, the 2D default variant point_to_line).
* ``lidar pair 0.25 m``: ``registration align source.ply target.ply --voxel 0.25 -q`` (the bundled
  LiDAR pair, ``registration/resources/data/lidar-pair``; the 3D default variant point_to_plane).
* ``start-up only``: ``registration --version`` (interpreter, imports, the core's status line),
  for scale.

Sides, alternated in one run (every run visits every workload, the sides in a rotated order, so
that a slow phase of the machine hits them alike; one untimed warm-up of every command first, for
the page cache and the ``.pyc`` files):

* ``core``: this checkout's CLI (``.venv/bin/registration`` next to this interpreter, or ``--cli``) with
  ``REGISTRATION_PURE_PYTHON`` removed from its environment: the compiled core when it is built.
  When ``registration --version`` does not say "compiled core", these rows are printed as
  "not built" and not run.
* ``numpy``: the same CLI with ``REGISTRATION_PURE_PYTHON=1``: the numpy loop.
* ``before`` (with ``--against PATH``): another checkout's CLI, ``PATH/.venv/bin/registration`` (or
  ``PATH/bin/registration``, or PATH itself when it is the executable), in its default mode
  (``REGISTRATION_PURE_PYTHON`` removed), on the same input files. E.g. an older commit:
  ``git worktree add /tmp/before <commit> && make -C /tmp/before install``.

Every other variable of this process's environment is passed on unchanged (``REGISTRATION_CORE_PATH``
included). A command that exits non-zero stops the benchmark with its stderr.

The table gives per workload and side the median, min and max over runs, and the ratio of the
medians to the ``core`` side; with ``--against``, the issue's target "no slower than today":
``core / before <= 1.0`` per ``align`` workload, PASS / MISS with the figure.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from _bench_common import Output, environment, interleaved, med, verdict

REPO = Path(__file__).resolve().parents[1]
ACES = REPO / "registration/resources/data/carmen-2d/aces.clf.bz2"
PAIR = REPO / "registration/resources/data/lidar-pair"
PURE_ENV = "REGISTRATION_PURE_PYTHON"
SCALE_ONLY = "start-up only"  # for scale: not a target row
WORKLOADS = {
    "aces #10 -> #12": ["align", f"{ACES}#10", f"{ACES}#12", "-q"],
    "lidar pair 0.25 m": ["align", str(PAIR / "source.ply"), str(PAIR / "target.ply"), "--voxel", "0.25", "-q"],
    SCALE_ONLY: ["--version"],
}
NOT_BUILT = "not built"
TARGET = 1.0  # core / before


@dataclass
class Side:
    """One CLI in one mode: its executable, its environment, the seconds of its runs per workload."""

    name: str
    cli: Path
    env: dict
    version: str = ""
    seconds: dict = field(default_factory=dict)


def cli_of(path: Path) -> Path:
    """The ``registration`` executable of a checkout, a venv, or ``path`` itself."""
    for c in (path / ".venv" / "bin" / "registration", path / "bin" / "registration", path):
        if c.is_file() and os.access(c, os.X_OK):
            return c.resolve()
    raise SystemExit(f"bench_startup: no registration CLI at {path} (looked for .venv/bin/registration, "
                     "bin/registration, or the executable itself); give it a venv with the package installed")


def side_env(pure: bool) -> dict:
    """This process's environment with ``REGISTRATION_PURE_PYTHON`` set to 1 (``pure``) or removed."""
    env = dict(os.environ)
    env.pop(PURE_ENV, None)
    if pure:
        env[PURE_ENV] = "1"
    return env


def run_once(side: Side, args: list[str]) -> float:
    """Seconds of one fresh-process run of ``side.cli *args``; exits on a non-zero status."""
    t0 = time.perf_counter()
    p = subprocess.run([str(side.cli), *args], env=side.env, cwd=REPO, stdout=subprocess.DEVNULL,
                       stderr=subprocess.PIPE, text=True, check=False)
    dt = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"bench_startup: {side.name}: {side.cli} {' '.join(args)} exited {p.returncode}:\n"
                         f"{p.stderr.strip()}")
    return dt


def version_of(side: Side) -> str:
    p = subprocess.run([str(side.cli), "--version"], env=side.env, cwd=REPO, capture_output=True, text=True,
                       check=False)
    return (p.stdout.strip() or p.stderr.strip() or f"exit {p.returncode}").splitlines()[0]


def measure(sides: list[Side], runs: int, out: Output) -> None:
    """One untimed warm-up of every command, then ``runs`` alternated runs: sides rotated per run and workload."""
    for s in sides:
        for wl, a in WORKLOADS.items():
            run_once(s, a)
            s.seconds[wl] = []
    t0 = time.perf_counter()
    for r in range(runs):
        for wi, (wl, a) in enumerate(WORKLOADS.items()):
            for s in interleaved(sides, r, wi):
                s.seconds[wl].append(run_once(s, a))
        if r == 0:
            out.note(f"run 1 of {runs} took {time.perf_counter() - t0:.1f} s")


def report(out: Output, sides: list[Side], has_core: bool) -> None:
    """The table of medians and ratios to ``core``, and the "no slower than before" rows."""
    by = {s.name: s for s in sides}
    rows, target_rows = [], []
    for wl in WORKLOADS:
        ref = med(by["core"].seconds[wl]) if has_core else float("nan")
        if not has_core:
            rows.append([wl, "core", NOT_BUILT, "-", "-", "-", "-"])
        for s in sides:
            x = s.seconds[wl]
            rows.append([wl, s.name, f"{med(x):.3f}", f"{min(x):.3f}", f"{max(x):.3f}", str(len(x)),
                         f"{med(x) / ref:.2f}" if has_core else "-"])
        if "before" in by and wl != SCALE_ONLY:
            if not has_core:
                target_rows.append([wl, NOT_BUILT, f"{med(by['before'].seconds[wl]):.3f}", "-", "MISS (not built)"])
                continue
            ratio = ref / med(by["before"].seconds[wl])
            target_rows.append([wl, f"{ref:.3f}", f"{med(by['before'].seconds[wl]):.3f}", f"{ratio:.2f}",
                                f"{verdict(ratio, TARGET)} ({ratio:.2f}x)"])
    out.table("Import + first registration in a fresh process (s, wall clock)",
              ["workload", "side", "median s", "min s", "max s", "runs", "median / core"], rows,
              caption="median / core: ratio of this side's median to the core side's (numpy / core > 1: the "
                      "core saves that much of the CLI's cost).")
    if target_rows:
        out.table(f"The issue's target: the CLI no slower than before (core / before <= {TARGET:.1f})",
                  ["workload", "core median s", "before median s", "core / before", "verdict"], target_rows)
    else:
        out.note("no --against: give a checkout of the older commit to measure 'no slower than before' side by side")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=6, help="alternated runs of every side and workload (default 6)")
    ap.add_argument("--against", type=Path, default=None,
                    help="a second checkout (its .venv/bin/registration), a venv, or a registration executable")
    ap.add_argument("--cli", type=Path, default=None,
                    help="this side's CLI instead of the one next to this interpreter (same forms as --against)")
    ap.add_argument("--quick", action="store_true", help="2 runs")
    ap.add_argument("--plain", action="store_true", help="plain-text tables even when rich is installed")
    args = ap.parse_args(argv)
    runs = min(args.runs, 2) if args.quick else max(1, args.runs)
    cli = cli_of(args.cli if args.cli is not None else Path(sys.executable).parent.parent)
    core = Side("core", cli, side_env(False))
    sides = [core, Side("numpy", cli, side_env(True))]
    if args.against is not None:
        sides.append(Side("before", cli_of(args.against), side_env(False)))
    for s in sides:
        s.version = version_of(s)
    has_core = core.version.endswith("(compiled core)")  # status() says exactly "compiled core" then
    if not has_core:
        sides.remove(core)

    out = Output(plain=args.plain)
    t_start = time.perf_counter()
    env = environment() + [(f'"{s.name}" CLI', f"{s.cli}: {s.version}")
                           for s in [core, *(s for s in sides if s is not core)]]
    env += [("runs", f"{runs}, alternated, after 1 untimed warm-up of every command"),
            ("workloads", "; ".join(f"{k}: registration {' '.join(Path(a).name if '/' in a else a for a in v)}"
                                    for k, v in WORKLOADS.items()))]
    out.header("bench_startup: the CLI's cost, import + first registration in a fresh process", env)
    if not has_core:
        out.note(f"NOTE: the compiled core is not available ({core.version}): the core rows are printed as "
                 f"'{NOT_BUILT}'; build it (README, 'Compiled core') to measure them.")
    measure(sides, runs, out)
    report(out, sides, has_core)
    out.note(f"total wall time {time.perf_counter() - t_start:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
