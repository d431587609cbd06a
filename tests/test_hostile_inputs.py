"""Hostile and unusual inputs (issue: hardening): each keeps the CLI's contract.

Bad input: exit 2, exactly one stderr line ``error: ...`` naming the file (or the flag), no
traceback, no output file. Resource bombs run in a child process under ``RLIMIT_AS`` and a small
point cap, so a regression fails the test instead of taking the machine down. Positive cases
(a byte-order mark, a ``#`` in a real file name, nanometre units) assert the right answer.
"""

from __future__ import annotations

import bz2
import gzip
import json
import lzma
import os
import re
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

BAD = Path(__file__).parent / "bad_inputs"
GOOD = BAD / "good.xyz"
BOMB = BAD / "bomb_10GiB.xyz.bz2"  # 7.5 kB: `head -c 10G /dev/zero | bzip2 -9`
CAP = 1_000_000  # points: a 64 MB byte budget for the resource cases
AS_LIMIT = 4 << 30  # the CLI (numpy, scipy, Open3D, threads) maps ~2 GB of address space before reading


def _limit_memory() -> None:  # preexec_fn of the child
    resource.setrlimit(resource.RLIMIT_AS, (AS_LIMIT, AS_LIMIT))


def cli(*args, cap: int | None = CAP, cwd=None, env_extra=None, timeout=120):
    # a stray warning must show up (and break the one-line contract), not be hidden by the CLI's filter
    env = {**os.environ, "PYTHONWARNINGS": "default", "REGISTRATION_SHOW_WARNINGS": "1"}
    if cap is not None:
        env["REGISTRATION_MAX_POINTS"] = str(cap)
    env.update(env_extra or {})
    cmd = [sys.executable, "-m", "registration", *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, env=env, timeout=timeout,
                          preexec_fn=_limit_memory)


def assert_one_error(p, needle: str, code: int = 2) -> str:
    assert p.returncode == code, (p.returncode, p.stdout[-500:], p.stderr[-2000:])
    assert "Traceback" not in p.stderr + p.stdout
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), p.stderr
    assert needle in lines[0], lines[0]
    assert p.stdout == ""
    return lines[0]


def align_bad(tmp_path: Path, src, tgt=GOOD, *extra, needle: str, cap: int | None = CAP, code: int = 2) -> str:
    """Run ``align`` with every output flag; assert the contract and that no output appeared."""
    out_dir = tmp_path / "out"
    out_dir.mkdir(exist_ok=True)
    outs = [(f, out_dir / n) for f, n in (("--output", "r.json"), ("--save-aligned", "a.xyz"), ("--plot", "p.png"))
            if f not in map(str, extra)]
    p = cli("align", src, tgt, *extra, *(x for pair in outs for x in pair), cap=cap)
    line = assert_one_error(p, needle, code)
    assert not list(out_dir.iterdir()), list(out_dir.iterdir())
    return line


# --------------------------------------------------------------------------------------------
# resources: bombs, huge headers, devices, FIFOs


def _zeros_bomb(path: Path, wrapper: str, nbytes: int) -> Path:
    """A stream of ``nbytes`` of ASCII "0 0 0" rows compressed with ``wrapper`` (built in chunks)."""
    rows = b"0 0 0\n" * (1 << 16)
    comp = {"gz": lambda: gzip.GzipFile(path, "wb", mtime=0), "xz": lambda: lzma.LZMAFile(path, "wb", preset=1),
            "bz2": lambda: bz2.BZ2File(path, "wb")}[wrapper]()
    with comp as fh:
        for _ in range(nbytes // len(rows)):
            fh.write(rows)
    return path


def test_bz2_bomb_10gib_is_refused_within_the_byte_budget(tmp_path):
    assert BOMB.stat().st_size < 10_000
    line = align_bad(tmp_path, BOMB, needle="bomb_10GiB.xyz.bz2")
    assert "decompresses to more than the 64.0 MB limit" in line and "--max-points" in line


@pytest.mark.parametrize("wrapper", ["gz", "xz"])
def test_gz_and_xz_bombs_are_refused(tmp_path, wrapper):
    bomb = _zeros_bomb(tmp_path / f"bomb.xyz.{wrapper}", wrapper, 80 << 20)  # 80 MB > 64 MB budget
    align_bad(tmp_path, bomb, needle=f"bomb.xyz.{wrapper}: .{wrapper} stream decompresses to more than")


@pytest.mark.parametrize("kind", ["bz2-10GiB", "gz", "xz", "npy-header"])
def test_bomb_peak_memory_is_at_most_twice_the_budget(tmp_path, kind):
    """Peak resident memory of reading a bomb, over the process's footprint before the read."""
    if kind == "bz2-10GiB":
        bomb = BOMB
    elif kind == "npy-header":
        bomb = tmp_path / "huge.npy"
        with open(bomb, "wb") as fh:
            np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": (10**9, 3)})
            fh.write(b"\0" * 96)
    else:
        bomb = _zeros_bomb(tmp_path / f"bomb.xyz.{kind}", kind, 200 << 20)  # 200 MB unpacked, 3x the budget
    code = (
        "import resource, sys\n"
        "from registration.io import load_cloud\n"
        "from registration.types import RegistrationError\n"
        "load_cloud(sys.argv[2])\n"  # warm the reader's imports on a small file first
        "base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "try:\n    load_cloud(sys.argv[1])\nexcept RegistrationError as exc:\n    print(exc)\n"
        "print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) * 1024)\n"
    )
    env = {**os.environ, "REGISTRATION_MAX_POINTS": str(CAP)}
    p = subprocess.run([sys.executable, "-c", code, str(bomb), str(GOOD)], capture_output=True, text=True,
                       env=env, timeout=120, preexec_fn=_limit_memory)
    assert p.returncode == 0, p.stderr
    message, grew = p.stdout.splitlines()[-2], int(p.stdout.split()[-1])
    assert bomb.name in message
    budget = CAP * 64
    assert grew <= 2 * budget, f"peak grew {grew / 1e6:.1f} MB for a {budget / 1e6:.0f} MB budget"


def test_plain_file_beyond_the_budget_is_refused_from_its_size(tmp_path):
    big = tmp_path / "big.xyz"
    with open(big, "wb") as fh:  # sparse: 100 MB on paper, nothing on disk
        fh.truncate(100 << 20)
    align_bad(tmp_path, big, needle="big.xyz: holds 104.9 MB, more than the 64.0 MB limit")


def test_point_cap_refuses_a_cloud_with_more_points(tmp_path):
    np.save(tmp_path / "many.npy", np.random.default_rng(0).normal(size=(5000, 3)))  # 120 kB: within the budget
    align_bad(tmp_path, tmp_path / "many.npy", GOOD, "--max-points", "4000",
              needle="5,000 points, above the cap of 4,000", cap=None)


def test_npy_header_claiming_1e12_points_does_not_allocate(tmp_path):
    hdr = {"descr": "<f8", "fortran_order": False, "shape": (10**12, 3)}
    f = tmp_path / "huge.npy"
    with open(f, "wb") as fh:
        np.lib.format.write_array_header_1_0(fh, hdr)
        fh.write(b"\0" * 96)
    align_bad(tmp_path, f, needle="declares shape (1000000000000, 3)")


def test_symlink_to_dev_zero_is_refused(tmp_path):
    link = tmp_path / "zero.csv"
    link.symlink_to("/dev/zero")
    align_bad(tmp_path, link, needle="zero.csv: is a character device")


def test_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    align_bad(tmp_path, fifo, needle="pipe.csv: is a FIFO")


def test_fifo_as_config_and_init_does_not_block(tmp_path):
    fifo = tmp_path / "pipe.yaml"
    os.mkfifo(fifo)
    align_bad(tmp_path, GOOD, GOOD, "--config", fifo, needle="pipe.yaml")
    align_bad(tmp_path, GOOD, GOOD, "--init", fifo, needle="pipe.yaml: is a FIFO")


def test_concatenated_gzip_members_are_all_read(tmp_path):
    a, b = np.arange(30.0).reshape(10, 3), np.arange(30.0, 60.0).reshape(10, 3) + 0.5
    f = tmp_path / "two.xyz.gz"
    f.write_bytes(gzip.compress(b"".join(f"{x} {y} {z}\n".encode() for x, y, z in a))
                  + gzip.compress(b"".join(f"{x} {y} {z}\n".encode() for x, y, z in b)))
    from registration.io import load_cloud

    assert np.array_equal(load_cloud(f).points, np.vstack([a, b]))


@pytest.mark.parametrize("wrapper", ["gz", "bz2", "xz"])
def test_truncated_and_trailing_garbage_streams(tmp_path, wrapper):
    comp = {"gz": lambda d: gzip.compress(d, mtime=0), "bz2": bz2.compress, "xz": lzma.compress}[wrapper]
    data = comp(GOOD.read_bytes())
    cut = tmp_path / f"cut.xyz.{wrapper}"
    cut.write_bytes(data[: len(data) // 2])
    align_bad(tmp_path, cut, needle="corrupt or truncated")
    junk = tmp_path / f"junk.xyz.{wrapper}"
    junk.write_bytes(data + b"this is not a stream")
    align_bad(tmp_path, junk, needle="corrupt or truncated")


# --------------------------------------------------------------------------------------------
# types in configs, flags


def _bomb_yaml(levels: int = 9) -> str:
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    lines.append(f"max_iterations: *a{levels - 1}")
    return "\n".join(lines) + "\n"


CONFIGS = [
    # (file name, bytes, words expected)
    ("garbage.yaml", bytes(range(256)) * 3, "not a text file"),
    ("int_key.yaml", b"1: 2\nmax_iterations: 5\n", "key 1 (int)"),
    ("null_key.yaml", b"null: 3\n", "key None (NoneType)"),
    ("nested_int_key.yaml", b"quality:\n  3: 1\n", "under quality"),
    ("list_variant.yaml", b"variant: [point_to_point]\n", "variant: expected a name"),
    ("dict_backend.yaml", b"backend: {a: 1}\n", "backend: expected a name"),
    ("list_kernel.yaml", b"kernel: [huber]\n", "kernel"),
    ("list_section.yaml", b"quality: [1, 2]\n", "quality"),
    ("alias_bomb.yaml", _bomb_yaml().encode(), "alias bomb"),
    ("recursive.yaml", b"a: &a [1, *a]\n", "refers to its own anchor"),
    ("deep.yaml", b"a: " + b"[" * 5000 + b"]" * 5000 + b"\n", "deep.yaml"),
    ("scalar.yaml", b"just a string\n", "mapping"),
    ("tabs.yaml", b"variant:\tpoint_to_point\n\t- x\n", "not valid YAML"),
]


@pytest.mark.parametrize("name, data, needle", CONFIGS, ids=[c[0] for c in CONFIGS])
def test_hostile_config_files(tmp_path, name, data, needle):
    cfg = tmp_path / name
    cfg.write_bytes(data)
    line = align_bad(tmp_path, GOOD, GOOD, "--config", cfg, needle=needle)
    assert name in line


def test_config_with_a_byte_order_mark_is_read(tmp_path):
    cfg = tmp_path / "bom.yaml"
    cfg.write_bytes(b"\xef\xbb\xbfmax_iterations: 7\n")
    out = tmp_path / "r.json"
    p = cli("align", GOOD, GOOD, "--config", cfg, "--output", out, "--quiet")
    assert p.returncode == 0, p.stderr
    assert json.loads(out.read_text())["config"]["max_iterations"] == 7


FLAGS = [
    (["--voxel", "1e-12"], "voxel_size 1e-12 m: the clouds span"),
    (["--voxel", "abc"], "--voxel"),
    (["--voxel", "-1"], "voxel"),
    (["--max-distance", "abc"], "--max-distance"),
    (["--variant", "point_to_lnie"], "is not one of"),
    (["--backend", "opne3d"], "is not one of"),
    (["--verify", "sometimes"], "is not one of"),
    (["--global-method", "magic"], "is not one of"),
    (["--max-points", "0"], "--max-points"),
    (["--init", "1,2,3,4,5,nan"], "finite"),
    (["--init", "1,2,3,4,5,6rad7"], "--init"),
]


@pytest.mark.parametrize("extra, needle", FLAGS, ids=[" ".join(f[0]) for f in FLAGS])
def test_bad_flags(tmp_path, extra, needle):
    align_bad(tmp_path, GOOD, GOOD, *extra, needle=needle)


# --------------------------------------------------------------------------------------------
# outputs are checked before the registration runs


def test_output_under_a_regular_file(tmp_path):
    align_bad(tmp_path, GOOD, GOOD, "--output", GOOD / "r.json", needle="is a file, not a folder")


def test_output_at_a_directory(tmp_path):
    d = tmp_path / "adir"
    d.mkdir()
    align_bad(tmp_path, GOOD, GOOD, "--plot", d, needle="is a directory")


def test_output_in_a_read_only_place(tmp_path):
    ro = Path("/proc/registration-out.json")  # read-only even for root
    align_bad(tmp_path, GOOD, GOOD, "--rerun", ro, needle="cannot write in /proc")


def test_output_equal_to_the_source_is_refused(tmp_path):
    src = tmp_path / "src.xyz"
    src.write_bytes(GOOD.read_bytes())
    p = cli("align", src, GOOD, "--output", src)
    assert_one_error(p, "is an input file")
    assert src.read_bytes() == GOOD.read_bytes()


def test_two_outputs_on_one_file(tmp_path):
    p = cli("align", GOOD, GOOD, "--output", tmp_path / "x.json", "--plot", tmp_path / "x.json")
    assert_one_error(p, "the same file as --output")
    assert not list(tmp_path.iterdir())


# --------------------------------------------------------------------------------------------
# silent wrong answers


def test_csv_with_a_byte_order_mark_keeps_its_first_row(tmp_path):
    f = tmp_path / "bom.csv"
    f.write_bytes(b"\xef\xbb\xbf1,2,3\n4,5,6\n7,8,9\n")
    from registration.io import load_cloud

    assert np.array_equal(load_cloud(f).points, [[1, 2, 3], [4, 5, 6], [7, 8, 9]])


def test_complex_npy_is_refused(tmp_path):
    np.save(tmp_path / "c.npy", np.ones((50, 3), complex))
    align_bad(tmp_path, tmp_path / "c.npy", needle="c.npy: complex")


def test_hash_in_a_real_file_name_is_a_file_not_a_selector(tmp_path):
    f = tmp_path / "scan#1.xyz"
    f.write_bytes(GOOD.read_bytes())
    from registration.io import load_cloud

    assert np.array_equal(load_cloud(f).points, load_cloud(GOOD).points)
    assert_one_error(cli("align", tmp_path / "scan#2.xyz", GOOD), "scan#2.xyz: no such file")
    assert_one_error(cli("align", f"{GOOD}#2", GOOD), "selectors only apply")


def test_coordinates_of_1e200_are_refused_without_warnings(tmp_path):
    pts = np.random.default_rng(1).normal(size=(100, 3))
    pts[5] = 1e200
    np.savetxt(tmp_path / "huge.xyz", pts)
    align_bad(tmp_path, tmp_path / "huge.xyz", needle="beyond 1e+12 m (up to 1e+200)")


def test_empty_init_file(tmp_path):
    (tmp_path / "init.txt").write_text("")
    align_bad(tmp_path, GOOD, GOOD, "--init", tmp_path / "init.txt", needle="init.txt: empty")


def test_init_file_with_nan(tmp_path):
    (tmp_path / "init.txt").write_text("1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    align_bad(tmp_path, GOOD, GOOD, "--init", tmp_path / "init.txt", needle="not a rigid 4x4")


def test_nanometre_scale_clouds_register_like_metre_ones():
    """Tolerances follow the scene: a bunny scaled to nanometres recovers the pose exactly."""
    from scipy.spatial.transform import Rotation

    import registration as reg
    from registration.io import load_cloud

    src = load_cloud(Path(reg.resources.data()) / "bunny-scans" / "bun000.ply.xz").points[::4]
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", 5, degrees=True).as_matrix()
    T[:3, 3] = [0.01, 0.005, 0.0]
    tgt = src @ T[:3, :3].T + T[:3, 3]
    for scale in (1.0, 1e-9):
        res = reg.align(src * scale, tgt * scale, variant="point_to_plane")
        assert res.converged and res.quality.passed, res.quality.reasons
        assert np.linalg.norm(res.T_target_source[:3, 3] / scale - T[:3, 3]) < 1e-6
        assert np.allclose(res.T_target_source[:3, :3], T[:3, :3], atol=1e-6)


def test_plane_sampled_twice_point_to_point_is_flagged_degenerate(tmp_path):
    rng = np.random.default_rng(0)
    for name in ("a.xyz", "b.xyz"):
        np.savetxt(tmp_path / name, np.column_stack([rng.uniform(-5, 5, (1500, 2)), np.zeros(1500)]))
    p = cli("align", tmp_path / "a.xyz", tmp_path / "b.xyz", "--variant", "point_to_point", "--json")
    assert p.returncode == 4, p.stderr
    doc = json.loads(p.stdout)
    assert len(doc["degenerate_directions"]) == 3


# --------------------------------------------------------------------------------------------
# rough edges


def test_quiet_json_prints_only_the_json(tmp_path):
    p = cli("align", BAD / "some_nan.xyz", GOOD, "--quiet", "--json", "--variant", "point_to_point")
    assert p.returncode in (0, 4)
    json.loads(p.stdout)
    assert p.stderr == ""


def test_version():
    import registration

    p = cli("--version")
    from registration.compiled import status

    assert p.returncode == 0 and p.stdout.strip() == f"registration {registration.__version__} ({status()})"


def test_help_has_choices_and_no_type_noise():
    p = cli("align", "--help", env_extra={"COLUMNS": "200"})
    assert p.returncode == 0
    options = p.stdout.split("Options:", 1)[1]
    assert "<bool>" not in options and "<str>" not in options, options
    assert "DEGREES" in p.stdout and "point_to_plane" in p.stdout


def test_init_in_degrees_round_trips_a_printed_pose(tmp_path):
    """A pose printed by the summary, passed back as --init, is the same pose (degrees)."""
    from registration import lie

    ref = np.loadtxt(GOOD)[:, :2]
    T = lie.from_xytheta(0.3, -0.2, np.radians(49.0))
    np.savetxt(tmp_path / "s.xyz", lie.transform_points(lie.inverse(T), ref))
    np.savetxt(tmp_path / "t.xyz", ref)
    p = cli("align", tmp_path / "s.xyz", tmp_path / "t.xyz", "--init", "0.3,-0.2,49", "--verbose",
            "--variant", "point_to_point", "--json")
    assert "initial guess: x=0.3000 m  y=-0.2000 m  yaw=49.0000 deg" in p.stderr
    doc = json.loads(p.stdout)
    assert np.allclose(doc["init"], T, atol=1e-12)
    assert np.allclose(doc["T_target_source"], T, atol=1e-6)
    p = cli("align", tmp_path / "s.xyz", tmp_path / "t.xyz", "--init", f"0.3,-0.2,{np.radians(49.0)}rad",
            "--json", "--variant", "point_to_point")
    assert np.allclose(json.loads(p.stdout)["init"], T, atol=1e-12)


def test_rerun_spawn_without_a_display_says_so(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    p = subprocess.run([sys.executable, "-m", "registration", "align", str(GOOD), str(GOOD), "--rerun-spawn"],
                       capture_output=True, text=True, env=env, timeout=60)
    assert_one_error(p, "--rerun-spawn needs a display")


def test_dask_help_warns_about_unpickling():
    p = cli("study", "--help", env_extra={"COLUMNS": "200"})
    assert "unpickled" in p.stdout


def test_save_aligned_format_is_checked_before_running(tmp_path):
    scan = Path(__file__).parent / "data" / "intel" / "intel_4970_5000.clf"
    align_bad(tmp_path, f"{scan}#1", f"{scan}#0", "--save-aligned", tmp_path / "out" / "a.pcd",
              needle="PCD holds 3D points; this cloud is 2D")
    align_bad(tmp_path, GOOD, GOOD, "--save-aligned", tmp_path / "out" / "a.docx", needle="cannot write '.docx'")


def test_save_aligned_writes_valid_points_with_attributes(tmp_path):
    from registration.io import load_cloud, save_cloud
    from registration.types import Cloud

    pts = np.loadtxt(GOOD)
    pts[[3, 7]] = 0.0  # "no return" points
    pts[11] = np.nan
    inten = np.arange(len(pts), dtype=np.float32)
    save_cloud(tmp_path / "src.ply", Cloud(pts, attributes={"intensity": inten}))
    out = tmp_path / "aligned.ply"
    p = cli("align", tmp_path / "src.ply", GOOD, "--save-aligned", out, "--variant", "point_to_point")
    assert p.returncode in (0, 4), p.stderr
    assert "3 invalid points" in p.stderr
    got = load_cloud(out)
    keep = np.setdiff1d(np.arange(len(pts)), [3, 7, 11])
    assert len(got) == len(keep)
    assert np.array_equal(got.attributes["intensity"], inten[keep])


@pytest.mark.parametrize("content, needle", [
    (None, "is a character device"),
    (b'{"a": 1}', "no T_target_source"),
    (b"[1, 2, 3]", "no T_target_source"),
    (b"\xff\xfe garbage", "not a readable result JSON"),
], ids=["dev-null", "wrong-keys", "a-list", "binary"])
def test_plot_refuses_what_is_not_a_result(tmp_path, content, needle):
    src = Path("/dev/null") if content is None else tmp_path / "r.json"
    if content is not None:
        src.write_bytes(content)
    p = cli("plot", src, "-o", tmp_path / "out.png")
    assert_one_error(p, needle)
    assert not (tmp_path / "out.png").exists()


def test_plot_says_what_is_missing(tmp_path):
    out = tmp_path / "r.json"
    assert cli("align", GOOD, GOOD, "--output", out, "--quiet").returncode == 0
    p = cli("plot", out, "-o", tmp_path / "p.png")
    assert p.returncode == 0 and (tmp_path / "p.png").exists()
    assert p.stderr.startswith("note: no --source/--target given")


def test_bzip2_bomb_named_as_a_log_is_refused(tmp_path):
    log = tmp_path / "bomb.clf.bz2"
    log.write_bytes(BOMB.read_bytes())
    align_bad(tmp_path, f"{log}#0", f"{log}#1", needle="bomb.clf.bz2: .bz2 stream decompresses to more than")


ACES = Path(__file__).resolve().parents[1] / "registration" / "resources" / "data" / "carmen-2d"


@pytest.mark.parametrize("kind", ["device", "binary", "nan", "fifo"])
def test_evaluate_refuses_hostile_relations_files(tmp_path, kind):
    rel = tmp_path / "x.relations"
    if kind == "device":
        rel.symlink_to("/dev/zero")
    elif kind == "fifo":
        os.mkfifo(rel)
    elif kind == "binary":
        rel.write_bytes(bytes(range(256)))
    else:
        rel.write_text("1 2 0 0 0 0 0 nan\n")
    needle = {"device": "character device", "fifo": "FIFO", "binary": "not a text file",
              "nan": "x.relations:1: malformed relation (a value is not finite)"}[kind]
    assert_one_error(cli("evaluate", ACES / "aces.clf.bz2", rel), needle)


@pytest.mark.parametrize("edit, needle", [
    (lambda s: s.update(kind=["pairs"]), "kind"),
    (lambda s: s["datasets"][0].update(kind={"a": 1}), "datasets.0"),
    (lambda s: s.update({3: "x"}), "key 3 (int)"),
], ids=["list-kind", "mapping-dataset-kind", "int-key"])
def test_study_files_with_wrong_types(tmp_path, edit, needle):
    import yaml

    spec = yaml.safe_load((ACES.parents[1] / "studies" / "pairs_3d.yaml").read_text())
    edit(spec)
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump(spec))
    assert_one_error(cli("study", f, "--output", tmp_path / "out"), needle)
    assert not (tmp_path / "out").exists()


def test_python_api_refuses_hostile_arrays_without_warnings():
    import warnings

    import registration as reg
    from registration.types import RegistrationError

    good = np.loadtxt(GOOD)
    cases = [(good.astype(complex), "complex coordinates"), (good * 1e200, "beyond what float64 can square"),
             (np.vstack([good, [[1e200, 0.0, 0.0]]]), "1 points have coordinates up to 1e+200")]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a warning on the way to the error fails the test
        for arr, needle in cases:
            with pytest.raises(RegistrationError, match=re.escape(needle)):
                reg.align(arr, good)
        with pytest.raises(RegistrationError, match="got int"):
            reg.align(good, good, config=5)
        zeros = good.copy()
        zeros[:5] = 0.0  # "no return" points are dropped, not refused
        assert reg.align(np.vstack([zeros, np.full((3, 3), np.nan)]), good).n_source == 195


@pytest.mark.parametrize("flag", ["--output", "--save-aligned", "--plot", "--rerun"])
def test_an_output_that_is_a_device_is_refused_and_left_alone(tmp_path, flag):
    before = os.stat("/dev/null")
    align_bad(tmp_path, GOOD, GOOD, flag, "/dev/null", needle="exists and is not a regular file")
    after = os.stat("/dev/null")
    assert (after.st_mode, after.st_rdev, after.st_ino) == (before.st_mode, before.st_rdev, before.st_ino)


def test_save_cloud_never_renames_over_a_device(tmp_path):
    from registration.io import save_cloud
    from registration.types import Cloud, RegistrationError

    link = tmp_path / "null.xyz"
    link.symlink_to("/dev/null")
    with pytest.raises(RegistrationError, match="not a regular file"):
        save_cloud(link, Cloud(np.eye(3)))
    assert link.is_symlink() and os.path.exists("/dev/null") and not os.path.isfile("/dev/null")


def test_output_equal_to_the_config_is_refused(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("max_iterations: 5\n")
    p = cli("align", GOOD, GOOD, "--config", cfg, "--output", cfg)
    assert_one_error(p, "is an input file")
    assert cfg.read_text() == "max_iterations: 5\n"


@pytest.mark.parametrize("where, needle", [("file", "exists and is not a folder"),
                                           ("under-file", "is a file, not a folder"),
                                           ("device", "exists and is not a folder")])
def test_study_output_that_cannot_be_a_folder(tmp_path, where, needle):
    f = tmp_path / "f.txt"
    f.write_text("keep me")
    out = {"file": f, "under-file": f / "sub", "device": Path("/dev/null")}[where]
    assert_one_error(cli("study", "aces_2d", "--limit", "1", "--workers", "1", "--quiet", "--output", out), needle)
    assert f.read_text() == "keep me"


LONG = "x" * 300  # longer than any file system's NAME_MAX


@pytest.mark.parametrize("args, needle", [
    (["align", GOOD, GOOD, "--init", LONG], "--init"),
    (["align", GOOD, GOOD, "--config", LONG], "config file not found"),
    (["align", GOOD, GOOD, "--output", f"/tmp/{LONG}"], "a file name longer than"),
    (["align", LONG, GOOD], "xxxx"),
    (["study", LONG], "study file not found"),
    (["study", "aces_2d", "--output", f"/tmp/{LONG}"], "a file name longer than"),
    (["plot", LONG], "xxxx"),
], ids=["init", "config", "output", "source", "study", "study-output", "plot"])
def test_names_too_long_for_the_file_system(args, needle):
    assert_one_error(cli(*args), needle)
