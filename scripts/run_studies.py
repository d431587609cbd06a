"""Run the bundled studies (``registration/resources/studies/``) at full size; reports to ``docs/studies/<name>/``.

Usage::

    .venv/bin/python scripts/run_studies.py                 # every study, full size
    .venv/bin/python scripts/run_studies.py --limit 2       # the reduced (CI) size
    .venv/bin/python scripts/run_studies.py --only aces_2d --workers 2
    .venv/bin/python scripts/run_studies.py --scheduler tcp://127.0.0.1:8786

Each study resumes from its ``runs.jsonl``: an interrupted run of this script continues where it
stopped. ``docs/studies/README.md`` indexes the reports with the wall time of each study.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from registration.io import write_atomic  # noqa: E402
from registration.studies import load_study, run_study  # noqa: E402

STUDIES = ("aces_2d", "pairs_3d", "sequences", "verification", "verification_thorough", "global_2d", "global_3d")


def _kept_rows(index: Path, run: list[str]) -> dict[str, str]:
    """The index rows of the studies not run now (``--only`` a few of them keeps the others' rows)."""
    if not index.is_file():
        return {}
    rows = {}
    for line in index.read_text().splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if line.startswith("| ") and cells and cells[0] in STUDIES and cells[0] not in run:
            rows[cells[0]] = line
    return rows


def main(argv: list[str] | None = None) -> int:
    """Run the studies named on the command line (default: all) and write the index."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=list(STUDIES), help="study names (studies/<name>.yaml)")
    ap.add_argument("--limit", type=int, default=None, help="reduced size (pairs and samples, or frames)")
    ap.add_argument("--workers", type=int, default=None, help="local worker processes (default: CPU count)")
    ap.add_argument("--scheduler", default=None, help="Dask scheduler address")
    ap.add_argument("--output", type=Path, default=ROOT / "docs" / "studies", help="root of the reports")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    index = ["# Comparison studies", "",
             "Written by `scripts/run_studies.py` from the study files in `registration/resources/studies/` "
             f"({'full size' if args.limit is None else f'reduced: limit {args.limit}'}).", "",
             "| study | kind | runs | executed now | wall time (s) | report |", "|---|---|---:|---:|---:|---|"]
    kept = _kept_rows(args.output / "README.md", args.only)
    for name in args.only:
        path = ROOT / "registration" / "resources" / "studies" / f"{name}.yaml"
        study = load_study(path)
        out = args.output / study.name
        t0 = time.perf_counter()
        df = run_study(path, out, limit=args.limit, workers=args.workers, scheduler=args.scheduler,
                       progress=not args.no_progress)
        dt = time.perf_counter() - t0
        print(f"{study.name}: {len(df)} runs ({df.attrs.get('executed', 0)} executed) in {dt:.1f} s -> {out}")
        index.append(f"| {study.name} | {study.kind} | {len(df)} | {df.attrs.get('executed', 0)} | {dt:.1f} | "
                     f"[summary]({study.name}/summary.md) |")
    index += [kept[name] for name in STUDIES if name in kept]
    write_atomic(args.output / "README.md", "\n".join(index) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
