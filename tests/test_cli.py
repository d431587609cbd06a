"""The console script, run as a subprocess: exit codes, JSON output, clear one-line errors."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import room_2d

from registration import lie
from registration.evaluation import pose_error
from registration.io import read_carmen, read_relations

EXE = shutil.which("registration", path=os.path.dirname(sys.executable)) or shutil.which("registration")


def run(*args, cwd=None):
    cmd = [EXE, *map(str, args)] if EXE else [sys.executable, "-m", "registration", *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, timeout=120)


def assert_clean_error(p, code=2, needle=""):
    assert p.returncode == code, (p.returncode, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr and "Traceback" not in p.stdout
    lines = [ln for ln in p.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    assert needle in lines[0], lines[0]


@pytest.mark.slow
def test_align_two_aces_scans_against_the_relation(tmp_path, data_dir):
    log = data_dir / "carmen-2d" / "aces.clf.bz2"
    rel = next(r for r in read_relations(data_dir / "carmen-2d" / "aces.relations") if r.t2 - r.t1 <= 5)
    scans = read_carmen(log)
    i1 = next(s.index for s in scans if abs(s.timestamp - rel.t1) < 1e-6)
    i2 = next(s.index for s in scans if abs(s.timestamp - rel.t2) < 1e-6)
    odo = lie.inverse(scans[i1].T_world_laser) @ scans[i2].T_world_laser
    x, y, th = odo[0, 2], odo[1, 2], np.arctan2(odo[1, 0], odo[0, 0])
    out = tmp_path / "result.json"
    p = run("align", f"{log}#{i2}", f"{log}#{i1}", "--init", f"{x},{y},{np.degrees(th)}", "--output", out)
    assert p.returncode in (0, 4), p.stderr
    assert "pose T_target_source" in p.stdout
    doc = json.loads(out.read_text())
    T = np.array(doc["T_target_source"])
    et, er = pose_error(T, rel.T_t1_t2)
    assert et < 0.1 and er < 1.0
    assert doc["config"]["variant"] == "point_to_line" and "versions" in doc
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary left behind


def test_json_summary_and_exit_zero(tmp_path):
    ref = room_2d()
    T = lie.from_xytheta(0.1, -0.05, 0.03)
    np.savetxt(tmp_path / "tgt.txt", ref)
    np.save(tmp_path / "src.npy", lie.transform_points(lie.inverse(T), ref))
    p = run("align", tmp_path / "src.npy", tmp_path / "tgt.txt", "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert np.allclose(doc["T_target_source"], T, atol=1e-4)
    assert doc["quality"]["passed"] is True


def test_degenerate_scene_exits_4(tmp_path):
    x = np.linspace(-5, 5, 300)
    wall = np.column_stack([x, np.full_like(x, 2.0)])
    np.savetxt(tmp_path / "a.csv", wall, delimiter=",", header="x,y", comments="")
    np.savetxt(tmp_path / "b.csv", wall + [0.0, 0.05], delimiter=",")
    p = run("align", tmp_path / "b.csv", tmp_path / "a.csv")
    assert p.returncode == 4, (p.stdout, p.stderr)
    assert "degenerate" in p.stdout


def test_far_apart_clouds_exit_3(tmp_path):
    ref = room_2d()
    np.save(tmp_path / "t.npy", ref)
    np.save(tmp_path / "s.npy", ref + [50.0, 0.0])
    p = run("align", tmp_path / "s.npy", tmp_path / "t.npy", "--quiet")
    assert p.returncode == 3 and p.stdout == ""


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


@pytest.mark.parametrize(
    "make, needle",
    [
        (lambda d: d / "missing.npy", "no such file"),
        (lambda d: d, "is a directory"),
        (lambda d: _write(d / "e.txt", b""), "empty file"),
        (lambda d: _write(d / "w.txt", b"1 2\n3 x\n"), "non-numeric"),
        (lambda d: _write(d / "f.ply2", b"1 2\n"), "unsupported file type"),
        (lambda d: _write(d / "bad.npy", b"\x93NUMPY garbage"), "not a readable .npy"),
        (lambda d: _write(d / "one.txt", b"1 2\n"), "has 1 valid points"),
    ],
)
def test_bad_inputs_exit_2_with_one_line(tmp_path, make, needle):
    good = tmp_path / "good.npy"
    np.save(good, room_2d())
    out = tmp_path / "out.json"
    p = run("align", make(tmp_path), good, "--output", out)
    assert_clean_error(p, 2, needle)
    assert not out.exists()


def test_bad_init_and_config_exit_2(tmp_path):
    good = tmp_path / "good.npy"
    np.save(good, room_2d())
    assert_clean_error(run("align", good, good, "--init", "1,2"), 2, "x,y,yaw")
    (tmp_path / "m.txt").write_text("2 0 0\n0 1 0\n0 0 1\n")
    assert_clean_error(run("align", good, good, "--init", tmp_path / "m.txt"), 2, "rigid")
    (tmp_path / "c.yaml").write_text("kernal: huber\n")
    assert_clean_error(run("align", good, good, "--config", tmp_path / "c.yaml"), 2, "kernal: unknown key")


@pytest.mark.slow
def test_log_without_scan_selector(data_dir):
    log = data_dir / "carmen-2d" / "aces.clf.bz2"
    assert_clean_error(run("align", log, f"{log}#0"), 2, "pick one")
    assert_clean_error(run("align", f"{log}#999999", f"{log}#0"), 2, "out of range")


def test_variants_lists_every_option():
    p = run("variants")
    assert p.returncode == 0
    from registration.config import ICPConfig

    for name in ICPConfig.model_fields:
        assert name in p.stdout


def test_help_documents_exit_codes():
    p = run("--help")
    assert p.returncode == 0
    assert "Exit codes" in p.stdout


def test_corrupt_log_is_a_clean_error(tmp_path):
    bad = tmp_path / "broken.clf.bz2"
    bad.write_bytes(Path(__file__).read_bytes()[:100])
    assert_clean_error(run("align", f"{bad}#0", f"{bad}#1"), 2, "broken.clf.bz2")


def test_flags_win_over_yaml_which_wins_over_defaults(tmp_path):
    ref = room_2d()
    np.save(tmp_path / "t.npy", ref)
    (tmp_path / "c.yaml").write_text("variant: point_to_line\nmax_iterations: 33\nmax_correspondence_distance: 0.2\n")
    p = run("align", tmp_path / "t.npy", tmp_path / "t.npy", "--config", tmp_path / "c.yaml", "--max-distance", "0.7",
            "--json")
    assert p.returncode == 0, p.stderr
    cfg = json.loads(p.stdout)["config"]
    assert cfg["max_iterations"] == 33  # from the YAML
    assert cfg["max_correspondence_distance"] == 0.7  # the flag wins
    assert cfg["translation_tolerance"] is None  # the schema default: from the scene
    settings = {s["name"]: s for s in json.loads(p.stdout)["scene"]["settings"]}
    assert settings["max_correspondence_distance"] == {"name": "max_correspondence_distance", "value": 0.7,
                                                       "rule": "", "given": True}
    assert settings["translation_tolerance"]["value"] > 0 and not settings["translation_tolerance"]["given"]


@pytest.mark.slow
def test_choose_and_auto(tmp_path, data_dir):
    b0, b4 = data_dir / "bunny-pcl" / "bun0.pcd", data_dir / "bunny-pcl" / "bun4.pcd"
    p = run("choose", b0, b4, "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["variant"] == "point_to_plane" and doc["dim"] == 3 and "planar" in doc["reason"]
    rng = np.random.default_rng(0)
    np.save(tmp_path / "blob.npy", rng.normal(size=(400, 2)))
    p = run("choose", tmp_path / "blob.npy", tmp_path / "blob.npy")
    assert "point_to_point" in p.stdout
    p = run("align", b0, b4, "--variant", "auto", "--json")
    doc = json.loads(p.stdout)
    assert doc["variant"] == "point_to_plane" and doc["choice"]["variant"] == "point_to_plane"


def test_save_aligned_writes_the_transformed_source(tmp_path):
    ref = room_2d()
    T = lie.from_xytheta(0.1, -0.05, 0.03)
    np.save(tmp_path / "t.npy", ref)
    np.save(tmp_path / "s.npy", lie.transform_points(lie.inverse(T), ref))
    p = run("align", tmp_path / "s.npy", tmp_path / "t.npy", "--save-aligned", tmp_path / "aligned.npy", "--quiet")
    assert p.returncode == 0, p.stderr
    aligned = np.load(tmp_path / "aligned.npy")
    assert np.abs(aligned - ref).max() < 1e-3


def test_3d_file_pair_with_voxel_pyramid_flag(data_dir, tmp_path):
    d = data_dir / "lidar-pair"
    out = tmp_path / "r.json"
    p = run("align", d / "source.ply", d / "target.ply", "--variant", "point_to_plane", "--voxel", "1.0,0.5,0.25",
            "--output", out, "--quiet")
    assert p.returncode == 0, p.stderr
    doc = json.loads(out.read_text())
    E = lie.inverse(np.loadtxt(d / "T_target_source.txt")) @ np.array(doc["T_target_source"])
    assert np.linalg.norm(E[:3, 3]) < 0.05 and np.degrees(lie.rotation_angle(E)) < 0.5
    assert doc["config"]["voxel_size"] == [1.0, 0.5, 0.25]
    assert doc["n_dropped_source"] >= 5107


@pytest.mark.slow
def test_ranges_csv_scans_with_an_angle_spec(tmp_path, data_dir):
    scans = read_carmen(data_dir / "carmen-2d" / "aces.clf.bz2")
    f = tmp_path / "scans.csv"
    rows = [",".join(f"{x:.2f}" for x in scans[i].ranges) for i in (100, 101)]
    f.write_text("# ranges angle_min_deg=-90 angle_increment_deg=1 max_range=50\n" + "\n".join(rows) + "\n")
    p = run("align", f"{f}#1", f"{f}#0", "--json")
    assert p.returncode in (0, 4), p.stderr
    log = data_dir / "carmen-2d" / "aces.clf.bz2"
    via_log = run("align", f"{log}#101", f"{log}#100", "--json")
    a, b = json.loads(p.stdout), json.loads(via_log.stdout)
    assert np.allclose(a["T_target_source"], b["T_target_source"], atol=1e-6)
    assert_clean_error(run("align", f, f"{f}#0"), 2, "pick one")
    (tmp_path / "bad.csv").write_text("# ranges angle_min_deg=-90\n1,2,3\n")
    assert_clean_error(run("align", f"{tmp_path / 'bad.csv'}#0", f"{f}#0"), 2, "angle_increment")


def test_output_file_has_ordinary_permissions(tmp_path):
    np.save(tmp_path / "t.npy", room_2d())
    out = tmp_path / "r.json"
    run("align", tmp_path / "t.npy", tmp_path / "t.npy", "--output", out, "--quiet")
    assert out.stat().st_mode & 0o044  # readable by group/others under the usual umask


@pytest.mark.slow
def test_rerun_plot_and_plot_command(tmp_path, data_dir):
    log = data_dir / "carmen-2d" / "aces.clf.bz2"
    rrd, png, out, png2 = tmp_path / "r.rrd", tmp_path / "a.png", tmp_path / "r.json", tmp_path / "b.png"
    p = run("align", f"{log}#101", f"{log}#100", "--rerun", rrd, "--plot", png, "--output", out, "--quiet")
    assert p.returncode in (0, 4), p.stderr
    assert rrd.stat().st_size > 1000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    p = run("plot", out, "-o", png2, "--width", "800", "--height", "600")
    assert p.returncode == 0, p.stderr
    import struct

    assert struct.unpack(">II", png2.read_bytes()[16:24]) == (800, 600)
    (tmp_path / "junk.json").write_text("{not json")
    assert_clean_error(run("plot", tmp_path / "junk.json", "-o", png2), 2, "junk.json")


def test_intel_turn_in_place_exits_4_naming_free_space():
    """Issue 11's example on the command line: from the identity, converged ~93 deg off; unverified, exit 4,
    a readable reason. By default two scans of one log start from its odometry instead, and pass."""
    log = Path(__file__).resolve().parent / "data" / "intel" / "intel_4970_5000.clf"
    p = run("align", f"{log}#1", f"{log}#0", "--init", "0,0,0")
    assert p.returncode == 4, (p.stdout, p.stderr)
    assert "free space" in p.stdout and "through walls" in p.stdout
    assert "verification: free_space" in p.stdout
    off = run("align", f"{log}#1", f"{log}#0", "--verify", "off", "--init", "0,0,0")
    # the gates alone passed it before the scale-aware defaults; they now fail it as degenerate
    assert off.returncode in (0, 4) and "verification:" not in off.stdout and "free space" not in off.stdout
    odo = run("align", f"{log}#1", f"{log}#0", "--json")
    assert odo.returncode == 0, odo.stderr
    doc = json.loads(odo.stdout)
    assert "odometry" in doc["init_source"]
    T = np.array(doc["T_target_source"])
    assert -100 < np.degrees(np.arctan2(T[1, 0], T[0, 0])) < -85  # the ~95 deg turn, not a wall-aligned twin
