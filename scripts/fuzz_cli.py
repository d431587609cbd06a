"""Random command lines for ``registration align``: flags with hostile values, on 2D, 3D and mixed pairs.

Each run must keep the CLI's contract: exit 0 / 3 / 4 with the JSON written and nothing on stderr
but ``note:`` / ``warning:`` lines, or exit 2 with exactly one ``error:`` line and no output; never
exit 1, a traceback, a signal or a timeout. Distinct failures are printed; exit 1 if there is any.
Numpy's floating-point warnings are kept (``REGISTRATION_SHOW_WARNINGS=1``) so that they count.

Usage::

    python scripts/fuzz_cli.py [--seed 0] [--cases 200] [--jobs 2]
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

R = Path(__file__).resolve().parents[1]
GOOD = str(R/'tests/bad_inputs/good.xyz')
LOG = str(R/'tests/data/intel/intel_4970_5000.clf')
BUN = str(R/'registration/resources/data/bunny-pcl/bun0.pcd')
vals = [
    "0", "-1", "1e-12", "1e12", "nan", "inf", "abc", "", ",", "1,2", "1,,2", "0.5", "3", "1e308", "-0",
    "1,2,3", "1,2,3,4,5,6", "0,0,0", "global", "/dev/null", "/tmp", "x" * 300,
]
flags = ["--variant", "--config", "--init", "--search", "--global-method", "--backend", "--voxel", "--max-distance",
         "--max-points", "--verify"]
names = {"--variant": ["point_to_point", "point_to_line", "point_to_plane", "gicp", "auto"],
         "--backend": ["native", "open3d", "open3d_tensor", "small_gicp"], "--verify": ["off", "cheap", "thorough"],
         "--global-method": ["auto", "correlative", "tls", "ransac", "fgr", "kiss_matcher"],
         "--config": ["scan2d_robust", "gicp", "lidar_fast", "point_to_plane", "lesson_2d", "partial_overlap_3d"]}
pairs = [(GOOD, GOOD), (f"{LOG}#1", f"{LOG}#0"), (BUN, BUN), (GOOD, f"{LOG}#0")]

def case(rng):
    src, tgt = rng.choice(pairs)
    args = []
    for f in rng.sample(flags, rng.randint(1, 4)):
        v = rng.choice(names[f]) if f in names and rng.random() < 0.7 else rng.choice(vals)
        args += [f, v]
    return [src, tgt, *args]
def run(args):
    out = Path(tempfile.mkdtemp(prefix="fuzz-cli-"))
    cmd = [sys.executable, "-m", "registration", "align", *args, "--output", str(out/"r.json")]
    env = {**os.environ, "REGISTRATION_SHOW_WARNINGS": "1", "REGISTRATION_MAX_POINTS": "2000000"}
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    except subprocess.TimeoutExpired:
        return ("TIMEOUT", args, "")
    err = [l for l in p.stderr.splitlines() if l.strip()]
    files = list(out.iterdir())
    shutil.rmtree(out, ignore_errors=True)
    bad = None
    if "Traceback" in p.stderr or p.returncode == 1 or p.returncode < 0:
        bad = f"rc {p.returncode}"
    elif p.returncode == 2 and (len(err) != 1 or not err[0].startswith("error:") or files):
        bad = "contract"
    elif p.returncode in (0, 3, 4) and (any(not l.startswith(("note:", "warning:")) for l in err) or not files):
        bad = f"rc {p.returncode} with stderr/no output"
    return (bad, args, p.stderr[-400:]) if bad else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    cases = [case(rng) for _ in range(args.cases)]
    with ThreadPoolExecutor(args.jobs) as ex:
        res = [r for r in ex.map(run, cases) if r]
    seen = set()
    for bad, argv, err in res:
        key = (bad, err.strip().splitlines()[-1][:80] if err.strip() else "")
        if key in seen:
            continue
        seen.add(key)
        print(bad, argv[2:], "|", err.strip().replace("\n", " / ")[:300])
    print(len(cases), "cases,", len(res), "bad")
    return 1 if res else 0


if __name__ == "__main__":
    sys.exit(main())
