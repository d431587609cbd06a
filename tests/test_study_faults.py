"""Studies that survive faults: no orphan workers after SIGKILL, one writer per output folder,
corrupt results lines skipped and re-run, straight-line trajectories, YAML alias bombs, names that
cannot leave their folder, and reduced runs that cannot overwrite a full report."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from registration.studies import TIMING_COLUMNS, StudyError, default_output, load_study, run_sequence, run_study
from registration.studies.engine import LOCK_FILE, RESULTS_FILE, safe_name

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "registration" / "resources" / "data"
CLI = [sys.executable, "-m", "registration", "study"]
N_RUNS = 42  # 7 relations x 1 level x 6 samples x 1 method


def _comparable(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=[c for c in TIMING_COLUMNS if c in df.columns]).reset_index(drop=True)


def _faults_study(folder: Path) -> Path:
    """42 runs of a few tens of ms each (300 iterations at most, no tolerance): long enough to be
    interrupted, short enough to rerun."""
    spec = {
        "name": "faults", "kind": "pairs", "seed": 5, "samples": 6, "threads": 1,
        "levels": {"easy": {"translation": 0.05, "rotation_deg": 2.0}},
        "datasets": [{"name": "aces", "kind": "relations", "log": str(DATA / "carmen-2d" / "aces.clf.bz2"),
                      "relations": str(DATA / "carmen-2d" / "aces.relations"), "every": 100}],
        "methods": [{"name": "ours", "variant": "point_to_line",
                     "options": {"max_iterations": 300, "translation_tolerance": 0.0, "rotation_tolerance": 0.0,
                                 "cost_tolerance": 0.0}}],
    }
    path = folder / "faults.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The faults study run once, without interruption, in this process: (study file, table, folder)."""
    folder = tmp_path_factory.mktemp("faults")
    path = _faults_study(folder)
    df = run_study(path, folder / "out", workers=1, progress=False)
    assert len(df) == N_RUNS and (df["status"] == "ok").all()
    return path, df, folder / "out"


def _rows(out: Path) -> list[str]:
    p = out / RESULTS_FILE
    return [ln for ln in p.read_text().splitlines() if ln.endswith("}")] if p.is_file() else []


def _wait_for_rows(out: Path, proc: subprocess.Popen, n: int = 1, timeout: float = 90.0) -> None:
    t0 = time.monotonic()
    while len(_rows(out)) < n:
        assert proc.poll() is None, "the study ended before writing a row"
        assert time.monotonic() - t0 < timeout, "no row written"
        time.sleep(0.02)


def _group(pgid: int) -> list[int]:
    """Live (not zombie) processes of process group ``pgid``."""
    try:
        import psutil
    except ImportError:
        psutil = None
    out = []
    errors = () if psutil is None else (psutil.Error,)
    pids = psutil.pids() if psutil is not None else [int(p) for p in os.listdir("/proc") if p.isdigit()]
    for pid in pids:
        try:
            if psutil is not None:
                if os.getpgid(pid) == pgid and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                    out.append(pid)
            else:  # /proc/<pid>/stat: pid (comm) state ppid pgrp ...
                fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
                if int(fields[2]) == pgid and fields[0] != "Z":
                    out.append(pid)
        except (OSError, *errors):
            continue
    return out


def _workers(pid: int) -> list[int]:
    """Child processes of ``pid`` running multiprocessing's spawn_main (the pool's workers)."""
    children = [c for c in _group(pid) if c != pid and _ppid(c) == pid]
    return [c for c in children if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()]


def _ppid(pid: int) -> int:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except OSError:
        return -1


# ----------------------------------------------------------------------------- 1. no orphans after SIGKILL
@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_exit_within_5_s_of_a_sigkilled_study_and_the_study_resumes(uninterrupted, tmp_path):
    path, full, _ = uninterrupted
    out = tmp_path / "out"
    proc = subprocess.Popen([*CLI, str(path), "--output", str(out), "--workers", "2", "--quiet"],
                            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    pgid = proc.pid  # a new session: the study leads its own process group
    left: list[int] = []
    try:
        _wait_for_rows(out, proc)
        assert len(_workers(proc.pid)) == 2  # the pool is up and working
        os.kill(proc.pid, signal.SIGKILL)  # the parent only, not its group
        proc.wait()
        assert len(_rows(out)) < N_RUNS, "the study finished before it was killed"
        deadline = time.monotonic() + 5.0
        while (left := _group(pgid)) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not left, f"processes of the killed study still alive 5 s later: {left}"
    finally:
        for pid in _group(pgid):  # only if the test failed: do not leave them running
            os.kill(pid, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert (out / LOCK_FILE).is_file()  # a killed study cannot remove its lock file, yet it does not block
    resumed = run_study(path, out, workers=1, progress=False)
    assert 0 < resumed.attrs["reused"] < N_RUNS and resumed.attrs["executed"] == N_RUNS - resumed.attrs["reused"]
    pd.testing.assert_frame_equal(_comparable(resumed), _comparable(full))
    ids = [json.loads(ln)["run_id"] for ln in _rows(out)]
    assert len(ids) == len(set(ids)) == N_RUNS
    assert not (out / LOCK_FILE).exists()  # removed by the study that ended normally


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_ctrl_c_ends_the_study_and_its_workers_and_the_study_resumes(uninterrupted, tmp_path):
    """Ctrl-C (SIGINT to the whole foreground process group): one error line, every process gone
    within 5 s, no run recorded as failed because it was interrupted, and the resume equals an
    uninterrupted run."""
    path, full, _ = uninterrupted
    out = tmp_path / "out"
    proc = subprocess.Popen([*CLI, str(path), "--output", str(out), "--workers", "2", "--quiet"],
                            start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pgid = proc.pid
    try:
        _wait_for_rows(out, proc)
        os.killpg(pgid, signal.SIGINT)  # what a terminal sends on Ctrl-C
        _, err = proc.communicate(timeout=30)
        deadline = time.monotonic() + 5.0
        while (left := _group(pgid)) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not left, f"processes of the interrupted study still alive 5 s later: {left}"
    finally:
        for pid in _group(pgid):
            os.kill(pid, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode != 0
    assert "Traceback" not in err, err[-3000:]
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines == ["error: interrupted"], err[-2000:]
    rows = [json.loads(ln) for ln in _rows(out)]
    assert 0 < len(rows) < N_RUNS, "the study finished before it was interrupted"
    assert all(r["status"] == "ok" for r in rows), [r.get("error") for r in rows if r["status"] != "ok"]
    resumed = run_study(path, out, workers=1, progress=False)
    assert resumed.attrs["reused"] == len(rows) and resumed.attrs["executed"] == N_RUNS - len(rows)
    pd.testing.assert_frame_equal(_comparable(resumed), _comparable(full))


# ----------------------------------------------------------------------------- 2. two writers
@pytest.mark.slow
def test_a_second_study_on_a_folder_in_use_fails_at_once(uninterrupted, tmp_path):
    path, full, _ = uninterrupted
    out = tmp_path / "out"
    first = subprocess.Popen([*CLI, str(path), "--output", str(out), "--workers", "1", "--quiet"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_rows(out, first)
        os.kill(first.pid, signal.SIGSTOP)  # frozen mid-study, holding the folder: no race with its end
        n_before = len(_rows(out))
        t0 = time.monotonic()
        second = subprocess.run([*CLI, str(path), "--output", str(out), "--workers", "1", "--quiet"],
                                capture_output=True, text=True, timeout=120)
        assert second.returncode == 2, (second.returncode, second.stderr)
        lines = second.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in second.stderr, second.stderr
        assert lines[0] == (f"error: {out}: another study is writing this folder (it holds {out / LOCK_FILE}); "
                            "wait for it to end or choose another output folder")
        with pytest.raises(StudyError, match="another study is writing this folder"):
            run_study(path, out, workers=1, progress=False)  # in this process too
        assert time.monotonic() - t0 < 60
        assert len(_rows(out)) == n_before < N_RUNS  # the refused studies wrote nothing
    finally:
        os.kill(first.pid, signal.SIGCONT)
    assert first.wait(timeout=120) == 0, first.stderr.read() if first.stderr else ""
    ids = [json.loads(ln)["run_id"] for ln in _rows(out)]
    assert len(ids) == len(set(ids)) == N_RUNS  # every run once
    again = run_study(path, out, workers=1, progress=False)  # the folder is free again
    assert again.attrs == {"executed": 0, "reused": N_RUNS}
    pd.testing.assert_frame_equal(_comparable(again), _comparable(full))


def test_the_lock_is_reentrant_in_one_thread_and_refused_to_another(tmp_path):
    import threading

    from registration.studies.engine import output_lock

    errors = []
    with output_lock(tmp_path), output_lock(tmp_path):
        t = threading.Thread(target=lambda: errors.append(pytest.raises(StudyError, output_lock(tmp_path).__enter__)))
        t.start()
        t.join()
        assert (tmp_path / LOCK_FILE).is_file()
    assert len(errors) == 1 and "another study is writing" in str(errors[0].value)
    assert not (tmp_path / LOCK_FILE).exists()
    with output_lock(tmp_path):  # free again
        pass


# ----------------------------------------------------------------------------- 3. corrupt lines
def test_corrupt_lines_are_skipped_reported_once_and_rerun(uninterrupted, tmp_path, capsys):
    path, full, done = uninterrupted
    out = tmp_path / "out"
    out.mkdir()
    lines = (done / RESULTS_FILE).read_text().splitlines()
    missing = json.loads(lines[14])
    del missing["status"]  # a row without a column the study needs
    corrupt = {4: "[1, 2]", 9: "{}", 12: '{"run_id": 5}', 15: json.dumps(missing), 20: '"a string"',
               25: '{"run_id": "aces|', 30: "null", 33: json.dumps({**json.loads(lines[32]), "order": "x"})}
    for n, text in corrupt.items():
        lines[n - 1] = text
    (out / RESULTS_FILE).write_text("\n".join(lines) + "\n")
    capsys.readouterr()
    df = run_study(path, out, workers=1, progress=False)
    err = capsys.readouterr().err
    warnings = [ln for ln in err.splitlines() if ln.startswith("warning:")]
    assert warnings == [f"warning: {out / RESULTS_FILE}: 8 unreadable lines skipped (lines 4, 9, 12, 15, 20, 25, "
                        "30, 33); their runs are re-run"], err
    assert df.attrs == {"executed": 8, "reused": N_RUNS - 8}
    pd.testing.assert_frame_equal(_comparable(df), _comparable(full))
    # a torn last line (a killed write) is the expected trace of an interruption: dropped, not reported
    with open(out / RESULTS_FILE, "a") as fh:
        fh.write(lines[0][:40])
    again = run_study(path, out, workers=1, progress=False)
    err = capsys.readouterr().err
    assert [ln for ln in err.splitlines() if ln.startswith("warning:")] == warnings  # the same 8 lines
    assert again.attrs == {"executed": 0, "reused": N_RUNS}
    assert (out / RESULTS_FILE).read_text().endswith("}\n")  # the fragment is gone
    pd.testing.assert_frame_equal(_comparable(again), _comparable(full))


# ----------------------------------------------------------------------------- 4. straight-line trajectories
def _line_poses(n: int, step: float, curve_deg: float = 0.0) -> list[np.ndarray]:
    poses = []
    for k in range(n):
        yaw = np.radians(curve_deg) * k
        T = np.eye(4)
        T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        T[:3, 3] = [step * k, (step * k) ** 2 * np.sin(np.radians(curve_deg)), 0.0]
        poses.append(T)
    return poses


def test_a_straight_line_trajectory_has_no_ate_but_a_note_and_its_rpe():
    from evo.core.geometry import GeometryException

    from registration.studies.sequences import _evo_trajectory, trajectory_metrics

    ref = _line_poses(8, 0.5)
    est = [P.copy() for P in ref]
    for P in est:
        P[0, 3] *= 1.02  # 2 % too long
    stamps = np.arange(8) / 10.0
    with pytest.raises(GeometryException):  # what used to end the study
        _evo_trajectory(est, stamps).align(_evo_trajectory(ref, stamps), correct_scale=False)
    metrics, aligned = trajectory_metrics(ref, est, stamps, 1.0)
    assert np.isnan([metrics[k] for k in ("ate_rmse", "ate_mean", "ate_median", "ate_max")]).all()
    assert metrics["ate_note"] == "alignment degenerate: straight-line trajectory"
    assert metrics["rpe_pairs"] > 0 and np.isclose(metrics["rpe_trans_mean"], 0.02, atol=1e-6)
    assert np.allclose(aligned, [P[:3, 3] for P in est])  # unaligned, for the plot
    curve = _line_poses(8, 0.5, 5.0)
    straight_estimate, _ = trajectory_metrics(curve, est, stamps, 1.0)
    assert straight_estimate["ate_note"] == "alignment degenerate: straight-line estimate"
    curved, _ = trajectory_metrics(curve, curve, stamps, 1.0)
    assert curved["ate_note"] == "" and curved["ate_rmse"] < 1e-9


@pytest.fixture(scope="module")
def line_study(tmp_path_factory):
    """A sequence study with a straight drive (yaw 0) and a slalom, simulated once."""
    root = tmp_path_factory.mktemp("lines")
    sim = {"frames": 4, "seed": 1, "step": 0.5, "beams": 16, "cols": 300}
    spec = {"name": "lines", "kind": "sequence", "threads": 1, "rpe_delta": 1.0,
            "datasets": [{"name": "line", "kind": "folder", "path": str(root / "line"), "voxel_size": 0.3,
                          "simulate": {**sim, "yaw_amplitude_deg": 0.0}},
                         {"name": "curve", "kind": "folder", "path": str(root / "curve"), "voxel_size": 0.3,
                          "simulate": {**sim, "yaw_amplitude_deg": 20.0}}],
            "methods": [{"name": "ours", "config": "point_to_plane"}]}
    path = root / "lines.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def test_a_straight_line_sequence_is_recorded_and_the_study_goes_on(line_study, tmp_path):
    df = run_sequence(line_study, tmp_path / "out", workers=1, progress=False)
    assert list(df["sequence"]) == ["line", "curve"] and (df["status"] == "ok").all(), df[["status", "error"]]
    line, curve = df.iloc[0], df.iloc[1]
    assert np.isnan(line["ate_rmse"]) and line["ate_note"] == "alignment degenerate: straight-line trajectory"
    assert np.isfinite(line["rpe_trans_mean"]) and line["rpe_trans_mean"] < 0.05
    assert curve["ate_note"] == "" and curve["ate_rmse"] < 0.05
    assert (tmp_path / "out" / "trajectories" / "line" / "ours.kitti").is_file()
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "ATE not computable: alignment degenerate: straight-line trajectory" in summary


# ----------------------------------------------------------------------------- 5. YAML alias bomb
def _bomb(levels: int = 9) -> str:
    lines = ["x-bomb:", '  a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [f"  a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, levels + 1)]
    return "\n".join(lines) + "\n"


_BOMB_RUNNER = textwrap.dedent("""
    import resource, sys
    resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))  # a regression fails here, not the machine
    from registration.studies import StudyError, load_study
    try:
        load_study(sys.argv[1])
    except StudyError as exc:
        print(exc)
        sys.exit(0)
    print("loaded")
    sys.exit(1)
""")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS")
@pytest.mark.parametrize("where", [
    "methods: [{name: a, variant: point_to_line, options: {foo: *a9}}]\ndatasets: [{name: d, kind: simulated_pair}]",
    "methods: [{name: a, baseline: kiss_icp}]\ndatasets: [{name: d, kind: simulated_pair, diagnostics: {x: *a9}}]",
])
def test_a_billion_laughs_study_file_is_refused(tmp_path, where):
    path = tmp_path / "bomb.yaml"
    path.write_text(_bomb() + "name: bomb\n" + where + "\n")
    p = subprocess.run([sys.executable, "-c", _BOMB_RUNNER, str(path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, (p.stdout, p.stderr[-2000:])
    assert p.stdout.strip() == (f"{path}: expands to more than 200,000 values through its aliases "
                                "(an alias bomb?); refused")


def test_recursive_aliases_are_refused_and_ordinary_anchors_are_not(tmp_path):
    path = tmp_path / "loop.yaml"
    path.write_text("x-loop: &a [1, *a]\nname: x\nmethods: [{name: a, variant: point_to_line}]\n"
                    "datasets: [{name: d, kind: simulated_pair}]\n")
    with pytest.raises(StudyError, match=r"loop\.yaml: a YAML alias refers to its own anchor"):
        load_study(path)
    path.write_text(_bomb(3) + "name: x\nmethods: [{name: a, variant: point_to_line, options: {foo: *a3}}]\n"
                    "datasets: [{name: d, kind: simulated_pair}]\n")
    with pytest.raises(StudyError, match="foo"):  # 729 values are fine: the configuration check rejects foo
        load_study(path)
    assert load_study("pairs_3d").name == "pairs_3d"  # the bundled studies' anchors and merge keys


# ----------------------------------------------------------------------------- 6. names that become paths
_SEQ = {"kind": "sequence", "threads": 1,
        "datasets": [{"name": "sim", "kind": "folder", "voxel_size": 0.3,
                      "simulate": {"frames": 3, "seed": 2, "step": 0.5, "beams": 8, "cols": 200}}],
        "methods": [{"name": "ours", "config": "point_to_plane"}]}


@pytest.mark.parametrize("field, where", [("study", "name"), ("dataset", "datasets.0.name"),
                                          ("method", "methods.0.name")])
@pytest.mark.parametrize("bad", ["../../x", "a/b", ".hidden", "a..b", "a b", "a|b", ""])
def test_names_that_are_not_one_safe_path_component_are_refused(tmp_path, field, where, bad):
    spec = json.loads(json.dumps({"name": "ok", **_SEQ}))
    target = {"study": spec, "dataset": spec["datasets"][0], "method": spec["methods"][0]}[field]
    target["name"] = bad
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(spec))
    with pytest.raises(StudyError) as info:
        load_study(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: invalid study file: {where}: a name is letters, digits and -_.") and "\n" not in msg


def test_a_study_named_to_escape_writes_nothing_outside(tmp_path, monkeypatch):
    work = tmp_path / "work"
    work.mkdir()
    spec = {"name": "../../x", **_SEQ}
    spec["datasets"] = [dict(spec["datasets"][0], name="../../x")]
    spec["methods"] = [dict(spec["methods"][0], name="../../x")]
    (work / "bad.yaml").write_text(yaml.safe_dump(spec))
    env = dict(os.environ, REGISTRATION_STUDY_CACHE=str(tmp_path / "cache"), HOME=str(tmp_path / "home"))
    before = sorted(tmp_path.rglob("*"))
    p = subprocess.run([*CLI, "bad.yaml", "--output", "out/deep", "--workers", "1", "--quiet"], cwd=work, env=env,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.startswith("error: bad.yaml: invalid study file: name: a name is"), p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert sorted(tmp_path.rglob("*")) == before  # not even the output folder


def test_names_are_sanitised_wherever_they_become_paths(tmp_path, monkeypatch):
    """Defence in depth: names that got past the schema still land inside the output and cache folders."""
    import registration.studies.report as report
    from registration.studies.sequences import run_sequences

    path = tmp_path / "seq.yaml"
    path.write_text(yaml.safe_dump({"name": "seq", **_SEQ}))
    study = load_study(path)
    study.datasets[0]["name"] = "../../evil"
    study.methods[0]["name"] = "../../evil-method"
    monkeypatch.setenv("REGISTRATION_STUDY_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(report, "write_sequence_report", lambda *a, **k: None)  # report.py sanitises its own
    df = run_sequences(study, tmp_path / "out", workers=1, progress=False)
    assert (df["status"] == "ok").all(), df["error"]
    made = [p for p in tmp_path.rglob("*") if p.is_file()]
    outside = [p for p in made if not (p.is_relative_to(tmp_path / "out") or p.is_relative_to(tmp_path / "cache"))]
    assert outside == [path], outside
    cached = [p.name for p in (tmp_path / "cache").iterdir()]
    assert len(cached) == 1 and cached[0].startswith("______evil-"), cached
    traj = tmp_path / "out" / "trajectories" / "______evil"
    assert (traj / "______evil-method.kitti").is_file() and (traj / "reference.tum").is_file()
    assert not list(tmp_path.parent.glob("evil*"))


def test_safe_name_is_one_path_component():
    for name in ("../../x", "..", ".", "", "a/b\\c", ".hidden", "é-ü_1.2", "a|b"):
        s = safe_name(name)
        assert s and "/" not in s and "\\" not in s and not s.startswith(".") and Path(s).name == s, (name, s)
    assert safe_name("bunny.045-000") == "bunny.045-000"


# ----------------------------------------------------------------------------- 7. default output, reduced runs
def test_the_default_output_is_study_results_and_not_docs(tmp_path, monkeypatch, uninterrupted):
    import registration.studies as studies

    assert "default_output" in studies.__all__
    assert default_output("aces_2d") == Path("study-results") / "aces_2d"
    assert default_output("../../x") == Path("study-results") / "______x"
    path, full, _ = uninterrupted
    monkeypatch.chdir(tmp_path)
    df = run_study(path, None, limit=1, workers=1, progress=False)
    assert len(df) == 1 and (tmp_path / "study-results" / "faults" / "summary.md").is_file()  # 1 pair, 1 sample
    assert not (tmp_path / "docs").exists()
    again = run_study(path, None, limit=1, workers=1, progress=False)  # the same reduced run: allowed, reused
    assert again.attrs == {"executed": 0, "reused": 1}


def test_a_reduced_run_is_refused_in_a_full_runs_folder(uninterrupted, tmp_path):
    path, full, done = uninterrupted
    out = tmp_path / "out"
    shutil.copytree(done, out)
    summary, results = (out / "summary.md").read_bytes(), (out / RESULTS_FILE).read_bytes()
    with pytest.raises(StudyError) as info:
        run_study(path, out, limit=1, workers=1, progress=False)
    assert str(info.value) == (f"{out}: holds 41 runs of study faults that this reduced run (limit) does not "
                               "include; its report would replace theirs: write the reduced run to another folder")
    p = subprocess.run([*CLI, str(path), "--output", str(out), "--limit", "2", "--quiet"], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.strip() == f"error: {out}: holds 38 runs of study faults that this " \
        "reduced run (limit) does not include; its report would replace theirs: write the reduced run to another " \
        "folder", p.stderr
    assert (out / "summary.md").read_bytes() == summary and (out / RESULTS_FILE).read_bytes() == results
    assert run_study(path, out, workers=1, progress=False).attrs == {"executed": 0, "reused": N_RUNS}  # full: fine


def test_a_reduced_sequence_run_is_refused_where_a_full_one_was_recorded(line_study, tmp_path):
    from registration.studies.sequences import expand_sequence_runs

    out = tmp_path / "out"
    out.mkdir()
    spec = expand_sequence_runs(load_study(line_study), None, ensure_data=False)[0]
    row = {"run_id": spec["run_id"], "spec_hash": spec["spec_hash"], "order": spec["order"], "study": "lines",
           "sequence": "line", "method": "ours", "status": "ok", "error": "", "frames": 4, "poses": [], "stamps": []}
    (out / RESULTS_FILE).write_text(json.dumps(row) + "\n")
    with pytest.raises(StudyError, match=r"holds 1 run of study lines that this reduced run \(limit\)"):
        run_sequence(line_study, out, limit=3, workers=1, progress=False)
    assert (out / RESULTS_FILE).read_text() == json.dumps(row) + "\n" and not (out / "summary.md").exists()
