"""CARMEN logs: parsed once (memory and disk caches), strict selectors, malformed lines, the log's
odometry as an initial guess, and ``evaluate`` with nothing to evaluate."""

from __future__ import annotations

import math
import os
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from test_cli import run

from registration import align, lie
from registration.evaluation import RelationErrors, evaluate_relations
from registration.io import load_cloud, scans2d
from registration.io.scans2d import (
    log_odometry_guess,
    odometry_T_target_source,
    parse_log,
    read_carmen,
    read_relations,
)
from registration.lie import pose_error
from registration.types import RegistrationError

INTEL = next((p for p in (Path(__file__).resolve().parents[2] / "shared" / "data" / "carmen-2d" / "intel.clf.bz2",
                          Path("/work/shared/data/carmen-2d/intel.clf.bz2")) if p.is_file()), None)


@pytest.fixture(autouse=True)
def cache(tmp_path, monkeypatch) -> Path:
    """Each test gets its own, empty disk cache and an empty memory cache."""
    root = tmp_path / "cache"
    monkeypatch.setenv("REGISTRATION_CACHE", str(root))
    monkeypatch.setattr(scans2d, "_MEMORY", type(scans2d._MEMORY)())
    monkeypatch.setattr(scans2d, "_CACHE_MIN_SECONDS", 0.0)  # small logs go to disk too, here
    return root / "logs"


def flaser(n_ranges, pose=(0.0, 0.0, 0.0), ts=12.5, n=None) -> str:
    r = " ".join(f"{x:g}" for x in n_ranges)
    p = " ".join(str(v) for v in pose)
    return f"FLASER {len(n_ranges) if n is None else n} {r} {p} {p} {ts} host {ts}\n"


def small_log(path: Path, times=(12.5, 13.5, 14.5, 15.5), extra: str = "") -> Path:
    """A log of len(times) 8-beam scans 1 s apart, poses (0.1 k, 0, 0.05 k)."""
    lines = ["# a small log\n", "ODOM 0 0 0 0 0 0 12.0 host 12.0\n"]
    lines += [flaser(np.linspace(1, 2, 8) + k, (0.1 * k, 0.0, 0.05 * k), t) for k, t in enumerate(times)]
    path.write_text("".join(lines) + extra)
    return path


def reference_parse(path: Path, fov_deg: float = 180.0) -> list[tuple]:
    """The straightforward per-line parser (what read_carmen always did), as field tuples."""
    import bz2

    out = []
    fov = np.deg2rad(fov_deg)
    with bz2.open(path, "rt") as fh:
        for line in fh:
            if not line.startswith("FLASER"):
                continue
            parts = line.split()
            n = int(parts[1])
            vals = np.array(parts[2 : n + 8], dtype=float)
            out.append((vals[:n], -fov / 2.0, fov / n, vals[n : n + 3], vals[n + 3 : n + 6], float(parts[n + 8])))
    return out


def fields(s: scans2d.LaserScan) -> tuple:
    return (s.ranges, s.angle_min, s.angle_increment, s.laser_pose, s.odom_pose, s.timestamp)


def assert_bit_identical(a: list, b: list) -> None:
    assert len(a) == len(b)
    for i, (x, y) in enumerate(zip(a, b, strict=True)):
        for u, v in zip(x, y, strict=True):
            u, v = np.asarray(u), np.asarray(v)
            assert u.dtype == v.dtype and u.shape == v.shape and u.tobytes() == v.tobytes(), i


# ----------------------------------------------------------------------------------------------
# parsed once


def test_disk_cache_round_trip_is_bit_identical_to_the_per_line_parser(data_dir, cache, monkeypatch):
    log = data_dir / "carmen-2d" / "aces.clf.bz2"
    parsed = read_carmen(log)
    assert len(list(cache.glob("*.npz"))) == 1  # written on the first parse
    monkeypatch.setattr(scans2d, "_MEMORY", type(scans2d._MEMORY)())  # a fresh process, as it were

    def no_parse(*a, **k):
        raise AssertionError("parsed again although the disk cache holds the log")

    monkeypatch.setattr(scans2d, "_parse_flaser", no_parse)
    cached = read_carmen(log)
    assert_bit_identical([fields(s) for s in parsed], [fields(s) for s in cached])
    assert_bit_identical([fields(s) for s in cached], reference_parse(log))
    assert [s.index for s in cached] == list(range(len(cached))) == [s.index for s in parsed]
    assert all(type(s.timestamp) is float and type(s.index) is int for s in cached[:5])


def test_parsed_once_per_process_and_shared_read_only(tmp_path, cache, monkeypatch):
    log = small_log(tmp_path / "a.clf")
    calls = []
    real = scans2d._decompressed
    monkeypatch.setattr(scans2d, "_decompressed", lambda *a: calls.append(1) or real(*a))
    a, b = read_carmen(log), read_carmen(str(log))
    load_cloud(f"{log}#0"), load_cloud(f"{log}#t13.5")
    assert len(calls) == 1
    assert a is not b and a[2] is b[2]  # a new list, the same frozen scans
    with pytest.raises(ValueError):
        a[0].ranges[0] = 5.0  # the cache's arrays cannot be changed behind the other callers' backs
    assert parse_log(log, fov_deg=90.0).scans()[0].angle_increment == pytest.approx(np.deg2rad(90) / 8)
    assert len(calls) == 2  # another field of view is another parse
    os.utime(log, ns=(1, 1))  # a changed file (new mtime) is parsed again
    read_carmen(log)
    assert len(calls) == 3


@pytest.mark.parametrize("damage", ["garbage", "truncated", "foreign_npz", "other_key", "bad_shapes", "empty"])
def test_a_bad_cache_file_is_ignored_and_rewritten(tmp_path, cache, monkeypatch, damage):
    log = small_log(tmp_path / "a.clf")
    good = [fields(s) for s in read_carmen(log)]
    (file,) = cache.glob("*.npz")
    data = file.read_bytes()
    if damage == "garbage":
        file.write_bytes(os.urandom(len(data)))
    elif damage == "truncated":
        file.write_bytes(data[: len(data) // 2])
    elif damage == "empty":
        file.write_bytes(b"")
    else:
        with np.load(file) as z:
            d = dict(z)
        if damage == "foreign_npz":
            d = {"points": np.zeros((3, 2))}
        elif damage == "other_key":
            d["key"] = np.array("another log")
            d["ranges"] = d["ranges"] + 1.0
        else:
            d["offsets"] = d["offsets"][:-1]
        with open(file, "wb") as fh:
            np.savez(fh, **d)
    monkeypatch.setattr(scans2d, "_MEMORY", type(scans2d._MEMORY)())
    assert_bit_identical([fields(s) for s in read_carmen(log)], good)
    # rewritten: the next process loads it without parsing
    monkeypatch.setattr(scans2d, "_MEMORY", type(scans2d._MEMORY)())
    monkeypatch.setattr(scans2d, "_parse_flaser", lambda *a: pytest.fail("cache file not rewritten"))
    assert_bit_identical([fields(s) for s in read_carmen(log)], good)
    assert [p.name for p in cache.iterdir()] == [file.name]  # no temporary left behind


def test_unwritable_or_disabled_cache_is_skipped_silently(tmp_path, monkeypatch):
    log = small_log(tmp_path / "a.clf")
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("x")
    monkeypatch.setenv("REGISTRATION_CACHE", str(blocker / "sub"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(read_carmen(log)) == 4
    monkeypatch.setenv("REGISTRATION_CACHE", "off")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setattr(scans2d, "_MEMORY", type(scans2d._MEMORY)())
    assert len(read_carmen(log)) == 4
    assert not (tmp_path / "xdg").exists()
    monkeypatch.delenv("REGISTRATION_CACHE")
    monkeypatch.setattr(scans2d, "_MEMORY", type(scans2d._MEMORY)())
    read_carmen(log)
    assert len(list((tmp_path / "xdg" / "registration" / "logs").glob("a.clf-*.npz"))) == 1


def test_a_changed_log_replaces_its_stale_cache_file(tmp_path, cache, monkeypatch):
    log = small_log(tmp_path / "a.clf")
    read_carmen(log)
    (old,) = cache.glob("*.npz")
    small_log(log, times=(1.0, 2.0))
    os.utime(log, ns=(10**18, 10**18))
    monkeypatch.setattr(scans2d, "_MEMORY", type(scans2d._MEMORY)())
    assert [s.timestamp for s in read_carmen(log)] == [1.0, 2.0]
    (new,) = cache.glob("*.npz")
    assert new != old


# ----------------------------------------------------------------------------------------------
# strict selectors


@pytest.mark.parametrize("sel,needle", [
    ("t1e15", "no scan within one scan period (1 s"),
    ("t-5", "no scan within one scan period"),
    ("t16.6", "t=16.600000 s"),
    ("tnan", "time nan s is not finite"),
    ("tinf", "time inf s is not finite"),
    ("t1e999", "is not finite"),
    ("t", "bad scan time"),
    ("t1.5s", "bad scan time"),
    ("", "empty scan selector"),
    ("1.5", "bad scan selector '1.5'"),
    ("+3 ", "bad scan selector '+3 '"),
    (" 1", "bad scan selector"),
    ("1_0", "bad scan selector"),
    ("4", "scan 4 out of range (the log has 4)"),
    ("-5", "out of range"),
])
def test_bad_selectors_are_refused_in_one_line(tmp_path, sel, needle):
    log = small_log(tmp_path / "a.clf")
    with pytest.raises(RegistrationError) as e:
        load_cloud(f"{log}#{sel}")
    msg = str(e.value)
    assert msg.startswith(f"{log}#{sel}:") and needle in msg and "\n" not in msg, msg
    if sel.startswith("t") and "bad" not in needle:
        assert "the log's scans span 12.500000 .. 15.500000 s" in msg


def test_good_selectors_pick_the_right_scan(tmp_path):
    log = small_log(tmp_path / "a.clf")
    scans = read_carmen(log)
    picked = {sel: parse_log(log).pick(str(log), sel) for sel in ("0", "3", "-1", "-4", "t12.5", "t13.4",
                                                                   "t16.5", "t11.5", "t1.45e1", "t+14.6")}
    assert picked == {"0": 0, "3": 3, "-1": 3, "-4": 0, "t12.5": 0, "t13.4": 1, "t16.5": 3, "t11.5": 0,
                      "t1.45e1": 2, "t+14.6": 2}
    c = load_cloud(f"{log}#t13.6")
    assert np.allclose(np.hypot(*c.points.T), scans[1].ranges)


def test_one_scan_log_needs_its_exact_time(tmp_path):
    log = small_log(tmp_path / "one.clf", times=(7.25,))
    assert parse_log(log).pick(str(log), "t7.25") == 0
    with pytest.raises(RegistrationError, match="one scan period"):
        parse_log(log).pick(str(log), "t7.3")


def test_ranges_csv_row_selector_is_strict(tmp_path):
    f = tmp_path / "scans.csv"
    f.write_text("# ranges angle_min_deg=-90 angle_increment_deg=45\n1,2,3,2,1\n2,2,2,2,2\n")
    assert np.allclose(np.hypot(*load_cloud(f"{f}#-1").points.T), 2.0)
    for sel in ("", "1.5", "+1", " 1", "1 ", "1_0", "t1"):
        with pytest.raises(RegistrationError) as e:
            load_cloud(f"{f}#{sel}")
        assert str(e.value).startswith(f"{f}#{sel}:") and "selector" in str(e.value), (sel, str(e.value))


# ----------------------------------------------------------------------------------------------
# malformed lines


def test_zero_beam_lines_are_skipped_and_counted(tmp_path):
    log = small_log(tmp_path / "a.clf", extra="FLASER 0 0 0 0 0 0 0 16.0 host 16.0\n")
    text = log.read_text().splitlines(keepends=True)
    log.write_text("".join([*text[:3], text[-1], *text[3:-1]]))  # the empty scan between scans 0 and 1
    parsed = parse_log(log)
    assert len(parsed) == 4 and parsed.skipped_empty == 1
    assert [s.timestamp for s in parsed.scans()] == [12.5, 13.5, 14.5, 15.5]
    assert [s.index for s in parsed.scans()] == [0, 1, 2, 3]
    only = tmp_path / "empty.clf"
    only.write_text("FLASER 0 0 0 0 0 0 0 16.0 host 16.0\n" * 2)
    with pytest.raises(RegistrationError, match=r"no FLASER scans found \(2 with 0 beams skipped\)"):
        read_carmen(only)


@pytest.mark.parametrize("line,needle", [
    ("FLASER -3 1 2 3 0 0 0 0 0 0 1.0 host 1.0", "negative beam count -3"),
    ("FLASER 2.5 1 2 0 0 0 0 0 0 1.0 host 1.0", "beam count '2.5' is not a whole number"),
    ("FLASER", "no beam count"),
    ("FLASER 3 1 2 3 0 0 0 0 0 0 1.0", "too few fields: 12 for 3 beams, expected 14"),
    ("FLASER 3 1 x 3 0 0 0 0 0 0 1.0 host 1.0", "'x' is not a number"),
    ("FLASER 3 1 2 3 nan 0 0 0 0 0 1.0 host 1.0", "the pose is not finite"),
    ("FLASER 3 1 2 3 0 0 0 0 inf 0 1.0 host 1.0", "the pose is not finite"),
    ("FLASER 3 1 2 3 0 0 0 0 0 0 nan host 1.0", "the timestamp is not finite"),
    ("FLASER 3 1 2 3 0 0 0 0 0 0 -inf host 1.0", "the timestamp is not finite"),
])
def test_malformed_lines_are_one_line_errors_naming_the_line(tmp_path, line, needle):
    log = small_log(tmp_path / "a.clf", extra=line + "\n")
    with pytest.raises(RegistrationError) as e:
        read_carmen(log)
    assert str(e.value).startswith(f"{log}:7: malformed FLASER line (") and needle in str(e.value), str(e.value)


def test_nan_ranges_are_no_returns(tmp_path):
    log = small_log(tmp_path / "a.clf", extra="FLASER 3 nan 2 inf 0 0 0 0 0 0 16.5 host 16.5\n")
    assert len(load_cloud(f"{log}#-1")) == 1


def test_cli_on_malformed_logs_prints_one_error_and_no_numpy_warning(tmp_path):
    # run() inherits the environment, so the subprocess uses this test's cache folder too
    zero = small_log(tmp_path / "zero.clf", extra="FLASER 0 0 0 0 0 0 0 16.0 host 16.0\n")
    ok = run("align", f"{zero}#-1", f"{zero}#0", "--quiet")  # #-1 would be the empty scan, were it kept
    assert ok.returncode in (0, 3, 4), ok.stderr  # 8-beam scans may not converge: not the point here
    assert "warning" not in ok.stderr.lower() and "error:" not in ok.stderr, ok.stderr
    for name, line in (("neg.clf", "FLASER -2 1 2 0 0 0 0 0 0 1.0 host 1.0"),
                       ("nan.clf", "FLASER 2 1 2 0 nan 0 0 0 0 1.0 host 1.0")):
        log = small_log(tmp_path / name, extra=line + "\n")
        p = run("align", f"{log}#1", f"{log}#0")
        assert p.returncode == 2, p.stderr
        lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith(f"error: {log}:7: malformed FLASER line"), p.stderr


# ----------------------------------------------------------------------------------------------
# odometry as the initial guess


def test_odometry_guess_is_the_evaluation_initial_guess_on_aces(data_dir):
    log, rel_file = data_dir / "carmen-2d" / "aces.clf.bz2", data_dir / "carmen-2d" / "aces.relations"
    rels = [r for r in read_relations(rel_file) if r.t2 - r.t1 <= 5.0][:8]
    res = evaluate_relations(log, rel_file, variant="point_to_line", limit=8)
    by_ts = {round(s.timestamp, 6): s for s in read_carmen(log)}
    assert res.t1.size == 8
    for k, rel in enumerate(rels):
        guess = log_odometry_guess(f"{log}#t{rel.t2!r}", f"{log}#t{rel.t1!r}")
        assert guess is not None
        T, text = guess
        s1, s2 = by_ts[round(rel.t1, 6)], by_ts[round(rel.t2, 6)]
        assert np.array_equal(T, odometry_T_target_source(s2, s1))
        assert np.array_equal(T, lie.inverse(s1.T_world_laser) @ s2.T_world_laser)
        et, er = pose_error(T, rel.T_t1_t2)
        assert (et, er) == (res.odometry_translation_error[k], res.odometry_rotation_error_deg[k])
        assert text.startswith(f"initial guess from the log's odometry (scan {s2.index} -> {s1.index}: x=")
        # by index, too
        assert np.array_equal(log_odometry_guess(f"{log}#{s2.index}", f"{log}#{s1.index}")[0], T)


@pytest.mark.skipif(INTEL is None, reason="the Intel log is not on this machine")
def test_intel_turn_in_place_guess_and_its_registration():
    assert INTEL is not None
    T, text = log_odometry_guess(f"{INTEL}#5000", f"{INTEL}#4970")
    yaw = math.degrees(math.atan2(T[1, 0], T[0, 0]))
    assert 90 < abs(yaw) < 100 and np.hypot(T[0, 2], T[1, 2]) < 0.1
    assert text == (f"initial guess from the log's odometry (scan 5000 -> 4970: x={T[0, 2]:.3f} m "
                    f"y={T[1, 2]:.3f} m yaw={yaw:.1f} deg)")
    src, tgt = load_cloud(f"{INTEL}#5000"), load_cloud(f"{INTEL}#4970")
    good = align(src, tgt, init=T)
    E = lie.inverse(T) @ good.T_target_source
    assert good.quality.passed and math.degrees(abs(math.atan2(E[1, 0], E[0, 0]))) < 6
    flipped = align(src, tgt, init=lie.inverse(T))  # the other sign convention: not verified
    assert not flipped.quality.passed


def test_odometry_guess_reads_no_log_twice(tmp_path, monkeypatch):
    log = small_log(tmp_path / "a.clf")
    load_cloud(f"{log}#2"), load_cloud(f"{log}#0")
    monkeypatch.setattr(scans2d, "_decompressed", lambda *a: pytest.fail("log read again"))
    T, text = log_odometry_guess(f"{log}#2", f"{log}#t12.5")
    # scan k's laser pose is (0.1 k, 0, 0.05 k): scan 2 in scan 0's frame
    assert np.allclose(T, lie.from_xytheta(0.2, 0.0, 0.1))
    assert text == "initial guess from the log's odometry (scan 2 -> 0: x=0.200 m y=0.000 m yaw=5.7 deg)"
    assert log_odometry_guess(f"{log}#-1", f"{log}#-1")[1].endswith("(scan 3 -> 3: x=0.000 m y=0.000 m "
                                                                    "yaw=0.0 deg)")


def test_odometry_guess_is_none_unless_two_scans_of_one_log(tmp_path):
    log = small_log(tmp_path / "a.clf")
    twin = tmp_path / "b.clf"
    shutil.copy(log, twin)
    link = tmp_path / "link.clf"
    link.symlink_to(log)
    np.save(tmp_path / "c.npy", np.zeros((5, 2)))
    csv = tmp_path / "s.csv"
    csv.write_text("# ranges angle_min_deg=-90 angle_increment_deg=45\n1,2,3,2,1\n1,2,3,2,1\n")
    assert log_odometry_guess(f"{link}#1", f"{log}#0") is not None  # one file under two names
    for source, target in [
        (f"{log}#1", f"{twin}#0"),  # another file, even with the same bytes
        (f"{log}#1", str(log)),
        (str(log), f"{log}#0"),
        (f"{log}#9", f"{log}#0"),
        (f"{log}#1", f"{log}#tnan"),
        (f"{log}#1.5", f"{log}#0"),
        (f"{tmp_path / 'missing.clf'}#1", f"{tmp_path / 'missing.clf'}#0"),
        (str(tmp_path / "c.npy"), str(tmp_path / "c.npy")),
        (f"{csv}#1", f"{csv}#0"),
    ]:
        assert log_odometry_guess(source, target) is None, (source, target)


# ----------------------------------------------------------------------------------------------
# evaluate with nothing to do


def test_evaluate_with_no_relation_selected_is_one_error_line(data_dir):
    d = data_dir / "carmen-2d"
    p = run("evaluate", d / "aces.clf.bz2", d / "aces.relations", "--max-dt", "0")
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    n = len(read_relations(d / "aces.relations"))
    gap = min(r.t2 - r.t1 for r in read_relations(d / "aces.relations"))
    assert lines[0] == (f"error: {d / 'aces.relations'}: no relation has t2 - t1 <= 0 s (the file has {n} "
                        f"relations, the smallest gap is {gap:g} s)")


def test_evaluate_relations_that_name_no_scan_and_limit_zero(tmp_path, data_dir):
    log = small_log(tmp_path / "a.clf")
    rel = tmp_path / "r.relations"
    rel.write_text("100.0 101.0 0.1 0 0 0 0 0.01\n")
    with pytest.raises(RegistrationError, match="none of the 1 selected relations names two scans"):
        evaluate_relations(log, rel)
    with pytest.raises(RegistrationError, match="limit=0 leaves no relation"):
        evaluate_relations(data_dir / "carmen-2d" / "aces.clf.bz2", data_dir / "carmen-2d" / "aces.relations",
                           limit=0)


def test_summary_of_empty_and_nan_columns_warns_nothing():
    def errors(x: np.ndarray) -> RelationErrors:
        return RelationErrors(x, x, x, x, x, x, x.astype(int) if np.isfinite(x).all() else np.zeros(x.size, int),
                              x > 0, x > 0, x)

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        empty = errors(np.array([])).summary()
        nan = errors(np.full(3, np.nan)).summary()
    assert empty["relations"] == 0 and empty["trans_mean_m"] is None and empty["median_ms"] is None
    assert empty["converged"] == 0
    assert nan["relations"] == 3 and math.isnan(nan["trans_mean_m"]) and math.isnan(nan["rot_max_deg"])
    assert errors(np.array([1.0, 3.0])).summary()["trans_mean_m"] == 2.0


def test_logs_that_parse_quickly_are_not_written_to_disk(tmp_path, cache, monkeypatch):
    monkeypatch.setattr(scans2d, "_CACHE_MIN_SECONDS", 0.05)
    read_carmen(small_log(tmp_path / "a.clf"))  # parses in about a millisecond
    assert not cache.exists() or not list(cache.iterdir())


def test_mixed_beam_counts_and_line_endings_parse_as_line_by_line(tmp_path):
    rows = [(3, [1.25, 2.5, 3.75], (0.5, -1.0, 0.25), 1.0), (5, [1, 2, 3, 4, 5.5], (1.5, 2.0, -3.0), 2.0),
            (3, [0.1, 0.2, 0.3], (0.0, 0.0, 1.0), 3.0), (2, [7.0, 8.0], (9.0, 9.5, 0.125), 4.0)]
    text = "\r\n".join(flaser(r, p, t).rstrip("\n") for _, r, p, t in rows) + "\n"
    log = tmp_path / "mixed.clf"
    log.write_text(text, newline="")
    scans = read_carmen(log)
    assert [s.ranges.tolist() for s in scans] == [[float(x) for x in r] for _, r, _, _ in rows]
    assert [s.laser_pose.tolist() for s in scans] == [list(p) for _, _, p, _ in rows]
    assert [s.angle_increment for s in scans] == [np.deg2rad(180.0) / n for n, _, _, _ in rows]
    assert [s.timestamp for s in scans] == [1.0, 2.0, 3.0, 4.0]


@pytest.mark.parametrize("suffix", [".clf.bz2", ".clf.gz"])
def test_corrupt_compressed_logs_are_one_line_errors(tmp_path, suffix):
    import bz2
    import gzip

    data = small_log(tmp_path / "plain.clf").read_bytes()
    packed = bz2.compress(data) if suffix == ".clf.bz2" else gzip.compress(data)
    log = tmp_path / f"a{suffix}"
    log.write_bytes(packed)
    assert len(read_carmen(log)) == 4
    for broken in (packed[: len(packed) // 2], packed[:10] + bytes(len(packed) - 10)):
        bad = tmp_path / f"bad{suffix}"
        bad.write_bytes(broken)
        with pytest.raises(RegistrationError, match=rf"^{bad}: corrupt or truncated \.(bz2|gz) stream"):
            read_carmen(bad)
