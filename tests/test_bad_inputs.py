"""The bad-input corpus (tests/bad_inputs/): exit code 2, one line naming the file and the problem,
no traceback, no output file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_cli import run

BAD = Path(__file__).parent / "bad_inputs"
GOOD = BAD / "good.xyz"

CASES = [
    # (source, target, extra args, words expected in the message)
    ("missing.xyz", GOOD, [], "no such file"),
    (BAD, GOOD, [], "is a directory"),
    ("empty.xyz", GOOD, [], "empty file"),
    ("header_only.pcd", GOOD, [], "header_only.pcd"),
    ("truncated_binary.pcd", GOOD, [], "truncated_binary.pcd"),
    ("truncated_binary.ply", GOOD, [], "truncated_binary.ply"),
    ("non_numeric.xyz", GOOD, [], "non-numeric"),
    ("mostly_nan.xyz", GOOD, [], "valid points"),
    ("two_points.xyz", GOOD, [], "valid points"),
    ("planar_2d.xyz", GOOD, [], "2D but"),
    ("no_extension", GOOD, [], "unsupported file type"),
    ("wrong_extension.docx", GOOD, [], "unsupported file type"),
    # found by scripts/fuzz_readers.py
    ("huge_beam_count.clf#0", GOOD, [], "beam count 99999999999999999999 for a line of"),
    ("corrupt_header.npy", GOOD, [], "not a readable .npy file"),
    (GOOD, GOOD, ["--config", BAD / "typo.yaml"], "max_iteratons: unknown key"),
    (GOOD, GOOD, ["--config", BAD / "out_of_range.yaml"], "trim_ratio"),
    (GOOD, GOOD, ["--init", BAD / "not_rigid.txt"], "rigid"),
    (GOOD, GOOD, ["--variant", "point_to_lnie"], "variant"),
]


@pytest.mark.parametrize("src, tgt, extra, needle", CASES, ids=[str(c[0]).split("/")[-1] + "-" + c[3] for c in CASES])
def test_bad_input(tmp_path, src, tgt, extra, needle):
    src = src if isinstance(src, Path) else BAD / src
    out = tmp_path / "result.json"
    aligned = tmp_path / "aligned.xyz"
    p = run("align", src, tgt, *extra, "--output", out, "--save-aligned", aligned)
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr + p.stdout
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), p.stderr
    assert needle in lines[0], lines[0]
    assert not out.exists() and not aligned.exists()
    assert not list(tmp_path.iterdir())


def test_some_nan_rows_are_dropped_with_a_warning(tmp_path):
    out = tmp_path / "r.json"
    p = run("align", BAD / "some_nan.xyz", GOOD, "--variant", "point_to_point", "--output", out)
    assert p.returncode in (0, 4), p.stderr
    assert "warning:" in p.stderr and "15 rows with NaN/inf" in p.stderr
    assert out.exists()


def test_corpus_files_exist():
    names = {c[0].split("#")[0] for c in CASES if isinstance(c[0], str)} - {"missing.xyz"}
    for n in names:
        assert (BAD / n).exists(), n
    assert np.loadtxt(GOOD).shape == (200, 3)


def test_reduced_reader_fuzzing_finds_nothing(tmp_path):
    """scripts/fuzz_readers.py, reduced: 1,500 random corruptions of every format keep the contract."""
    import subprocess
    import sys

    script = Path(__file__).resolve().parents[1] / "scripts" / "fuzz_readers.py"
    p = subprocess.run([sys.executable, str(script), "--cases", "1500", "--seed", "11", "--keep", str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "0 distinct failures" in p.stdout
