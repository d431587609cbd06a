"""Comparison studies: reduced 2D and 3D studies end to end, determinism, resuming, Dask, sequences,
the study file's schema, and run ids / spec hashes that stay those of existing results files."""

from __future__ import annotations

import ast
import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from registration import lie, resources
from registration.studies import TIMING_COLUMNS, StudyError, load_study, run_sequence, run_study
from registration.studies.datasets import PAIR_KINDS, pair_ids
from registration.studies.engine import execute_all, spec_hash
from registration.studies.pairs import expand_runs
from registration.studies.perturb import Level, perturbation, run_seed
from registration.studies.schema import PAIR_DATASETS
from registration.studies.sequences import expand_sequence_runs

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "registration" / "resources" / "studies"
DATA = Path(__file__).resolve().parents[1] / "registration" / "resources" / "data"


def _comparable(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=[c for c in TIMING_COLUMNS if c in df.columns]).reset_index(drop=True)


@pytest.fixture(scope="module")
def study_2d(tmp_path_factory):
    out = tmp_path_factory.mktemp("aces_2d")
    return run_study(STUDIES / "aces_2d.yaml", out, limit=2, workers=2, progress=False), out


@pytest.fixture(scope="module")
def study_3d(tmp_path_factory):
    out = tmp_path_factory.mktemp("pairs_3d")
    return run_study(STUDIES / "pairs_3d.yaml", out, limit=1, workers=2, progress=False), out


def test_perturbations_have_the_level_magnitudes_and_are_seeded():
    for dim in (2, 3):
        lv = Level("x", 0.3, 7.0)
        D = perturbation(dim, lv, run_seed(0, "a", "b"))
        assert np.isclose(np.linalg.norm(D[:dim, dim]), 0.3)
        assert np.isclose(np.degrees(lie.rotation_angle(D)), 7.0)
        assert lie.is_rigid(D)
        assert np.array_equal(D, perturbation(dim, lv, run_seed(0, "a", "b")))
        assert not np.array_equal(D, perturbation(dim, lv, run_seed(1, "a", "b")))


@pytest.mark.slow
@pytest.mark.parametrize("which", ["2d", "3d"])
def test_reduced_study_end_to_end(request, which):
    df, out = request.getfixturevalue(f"study_{which}")
    study = load_study(STUDIES / ("aces_2d.yaml" if which == "2d" else "pairs_3d.yaml"))
    methods = [m["name"] for m in study.methods]
    assert list(dict.fromkeys(df["method"])) == methods
    assert set(df["level"]) == {"easy", "medium", "hard"}
    for name in ("runs.csv", "runs.parquet", "runs.jsonl", "summary.md", "plots/error_cdf.png",
                 "plots/success_vs_perturbation.png", "plots/time_vs_accuracy.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert len(pd.read_parquet(out / "runs.parquet")) == len(df) == len(pd.read_csv(out / "runs.csv"))
    summary = (out / "summary.md").read_text()
    table = summary.split("## Success rate per perturbation level")[1].split("##")[0]
    for m in methods:  # one row per method, KISS-ICP included
        assert f"| {m} |" in table, m
    assert "kiss-icp" in methods
    kiss = df[df["method"] == "kiss-icp"]
    assert (kiss["status"] == "ok").all() and kiss["t_err"].notna().all()
    # every method of a run group started from the same initial guess
    g = df[df["status"] == "ok"].groupby(["dataset", "pair", "level", "sample"])["init_t_err"].nunique()
    assert (g == 1).all()
    # initial errors are the level's magnitudes (perturbations around the ground truth)
    ok = df["status"] == "ok"
    assert np.allclose(df.loc[ok, "init_t_err"], df.loc[ok, "level_translation"], rtol=1e-6, atol=1e-9)
    # our native methods succeed on the easy level
    easy = df[(df["level"] == "easy") & (df["method"].isin(["ours-p2line", "ours-p2plane", "ours-gicp"]))]
    assert easy["success"].mean() >= 0.75
    # degeneracy and quality figures are recorded for every successful run
    assert df.loc[ok, "condition_number"].notna().all() and (df.loc[ok, "n_degenerate"] >= 0).all()


def test_backend_failures_are_recorded_not_raised(study_3d):
    df, _ = study_3d
    bad = df[df["method"] == "ours-robust-o3d"]  # trimming has no Open3D counterpart
    assert (bad["status"] == "error").all()
    assert bad["error"].str.contains("trim_ratio").all()
    assert (df[df["method"] == "ours-gicp-o3d"]["status"] == "ok").all()


@pytest.mark.slow
def test_rerun_with_the_same_seed_gives_the_same_errors(study_2d, tmp_path):
    df, _ = study_2d
    again = run_study(STUDIES / "aces_2d.yaml", tmp_path, limit=1, workers=1, progress=False)
    assert again.attrs["executed"] == len(again)
    a = df.set_index("run_id").loc[again["run_id"]]  # limit 1 is a subset of limit 2, same ids
    for col in ("t_err", "r_err_deg", "init_t_err", "iterations", "success"):
        assert np.array_equal(a[col].to_numpy(), again[col].to_numpy()), col


def _small_study(tmp_path: Path) -> Path:
    spec = {
        "name": "small", "kind": "pairs", "seed": 5, "samples": 2, "threads": 1,
        "levels": {"easy": {"translation": 0.05, "rotation_deg": 2.0},
                   "hard": {"translation": 0.3, "rotation_deg": 10.0}},
        "success": {"t_ok": 0.1, "r_ok": 1.0},
        "datasets": [{"name": "aces", "kind": "relations", "log": str(DATA / "carmen-2d" / "aces.clf.bz2"),
                      "relations": str(DATA / "carmen-2d" / "aces.relations"), "every": 100}],
        "methods": [{"name": "ours", "variant": "point_to_line"},
                    {"name": "kiss-icp", "baseline": "kiss_icp", "options": {"max_range": 50.0}},
                    {"name": "small-gicp", "baseline": "small_gicp",
                     "options": {"max_correspondence_distance": 0.5, "downsampling_resolution": 0.01}}],
    }
    path = tmp_path / "small.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


@pytest.mark.slow
def test_an_interrupted_study_resumes_without_repeating_runs(tmp_path):
    path, out = _small_study(tmp_path), tmp_path / "out"
    first = run_study(path, out, limit=1, workers=1, progress=False)
    assert first.attrs == {"executed": len(first), "reused": 0}
    # a torn last line (the process was killed while writing) is ignored and the run is redone
    lines = (out / "runs.jsonl").read_text().splitlines()
    (out / "runs.jsonl").write_text("\n".join(lines[:-1]) + "\n" + lines[-1][: len(lines[-1]) // 2])
    full = run_study(path, out, workers=1, progress=False)
    n_pairs = 7  # every 100th of the 695 relations with t2 - t1 <= 5 s
    assert len(full) == n_pairs * 2 * 2 * 3
    assert full.attrs["reused"] == len(first) - 1
    assert full.attrs["executed"] == len(full) - len(first) + 1
    ids = [json.loads(s)["run_id"] for s in (out / "runs.jsonl").read_text().splitlines() if s.endswith("}")]
    assert len(ids) == len(set(ids)) == len(full)  # every run executed exactly once
    again = run_study(path, out, workers=1, progress=False)
    assert again.attrs["executed"] == 0
    pd.testing.assert_frame_equal(_comparable(again), _comparable(full))


@pytest.mark.slow
def test_process_pool_and_dask_cluster_give_identical_tables(study_3d, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    df, _ = study_3d
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        on_dask = run_study(STUDIES / "pairs_3d.yaml", tmp_path, limit=1, scheduler=cl.scheduler_address,
                            progress=False)
    assert on_dask.attrs["executed"] == len(df)
    pd.testing.assert_frame_equal(_comparable(on_dask), _comparable(df))


def test_study_files_are_checked():
    ds = "datasets: [{name: d, kind: simulated_pair}]\n"
    with pytest.raises(StudyError, match="unknown key"):
        load_study_text("name: x\nmethods: [{name: a, variant: point_to_line}]\n" + ds + "bogus: 1\n")
    with pytest.raises(StudyError, match="unknown baseline"):
        load_study_text("name: x\nmethods: [{name: a, baseline: nope}]\n" + ds)
    with pytest.raises(StudyError, match="kernal"):
        load_study_text("name: x\nmethods: [{name: a, variant: point_to_line, options: {kernal: huber}}]\n" + ds)
    with pytest.raises(StudyError, match="voxel-size"):
        load_study_text("name: x\nmethods: [{name: a, variant: point_to_line}]\n"
                        "datasets: [{name: d, kind: simulated_pair, voxel-size: 0.1}]\n")
    with pytest.raises(StudyError, match="missing key"):
        load_study_text("name: x\nmethods: [{name: a, variant: point_to_line}]\ndatasets: [{name: d, kind: pair}]\n")
    assert load_study_text("name: x\nmethods: [{name: a, variant: point_to_line}]\n" + ds).name == "x"


def load_study_text(text: str):
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "s.yaml"
        p.write_text(text)
        return load_study(p)


@pytest.mark.slow
def test_sequence_on_50_aces_scans_writes_trajectories_evo_reads(tmp_path):
    from evo.tools import file_interface

    spec = {
        "name": "seq", "kind": "sequence", "threads": 1,
        "datasets": [{"name": "aces", "kind": "carmen", "log": str(DATA / "carmen-2d" / "aces.clf.bz2"),
                      "relations": str(DATA / "carmen-2d" / "aces.relations"), "start": 300, "frames": 50,
                      "rpe_delta": 1.0}],
        "methods": [{"name": "ours", "config": "scan2d_robust"},
                    {"name": "kiss-icp", "baseline": "kiss_icp", "options": {"max_range": 50.0}}],
    }
    path = tmp_path / "seq.yaml"
    path.write_text(yaml.safe_dump(spec))
    out = tmp_path / "out"
    df = run_sequence(path, out, workers=2, progress=False)
    assert list(df["method"]) == ["ours", "kiss-icp"] and (df["status"] == "ok").all()
    assert (df["frames"] == 50).all() and (df["fps"] > 0).all()
    assert df["ate_rmse"].notna().all() and df["rpe_trans_mean"].notna().all()
    assert (df["n_relations"] > 0).all() and (df["rel_t_err_mean"] < 0.2).all()
    for method in ("ours", "kiss-icp", "reference"):
        kitti = file_interface.read_kitti_poses_file(out / "trajectories" / "aces" / f"{method}.kitti")
        tum = file_interface.read_tum_trajectory_file(out / "trajectories" / "aces" / f"{method}.tum")
        assert kitti.num_poses == tum.num_poses == 50
        assert np.allclose(kitti.poses_se3[0], np.eye(4))
        assert np.allclose(kitti.positions_xyz, tum.positions_xyz)
        assert np.all(np.diff(tum.timestamps) > 0)
    assert not list((out / "trajectories" / "aces").glob(".*.tmp"))  # no temporary files left
    assert (out / "plots" / "trajectory_aces.png").stat().st_size > 0
    assert "kiss-icp" in (out / "summary.md").read_text()
    # resuming: nothing to do the second time
    assert run_sequence(path, out, workers=1, progress=False).attrs["executed"] == 0


def test_simulated_3d_folder_sequence_against_ground_truth(tmp_path):
    from evo.tools import file_interface

    spec = {
        "name": "seq3d", "kind": "sequence", "threads": 1, "rpe_delta": 2.0,
        "datasets": [{"name": "sim", "kind": "folder", "path": str(tmp_path / "sim"), "voxel_size": 0.25,
                      "simulate": {"frames": 6, "seed": 1, "step": 0.5, "beams": 16, "cols": 450}}],
        "methods": [{"name": "ours", "config": "point_to_plane"}, {"name": "kiss-icp", "baseline": "kiss_icp"}],
    }
    path = tmp_path / "seq3d.yaml"
    path.write_text(yaml.safe_dump(spec))
    df = run_sequence(path, tmp_path / "out", workers=1, progress=False)
    assert (tmp_path / "sim" / "poses.txt").is_file() and len(list((tmp_path / "sim").glob("frame_*.ply"))) == 6
    assert (df["status"] == "ok").all() and (df["reference"] == "ground truth").all()
    ours = df[df["method"] == "ours"].iloc[0]
    assert ours["ate_rmse"] < 0.05, ours["ate_rmse"]
    traj = file_interface.read_kitti_poses_file(tmp_path / "out" / "trajectories" / "sim" / "kiss-icp.kitti")
    assert traj.num_poses == 6


# ----------------------------------------------------------------------------- the study file's schema
_METHOD = "methods: [{name: a, variant: point_to_line}]\n"
_DATASET = "datasets: [{name: d, kind: simulated_pair}]\n"


@pytest.mark.parametrize("text, message", [
    ("name: x\nmethods: [{name: a, variant: point_to_line, foo: 1}]\n" + _DATASET, "methods.0.foo: unknown key"),
    ("name: x\n" + _METHOD + "datasets: [{name: d, kind: simulated_pair}, {name: e, kind: simulated_pair, "
     "voxel_size: fine}]\n", "datasets.1.voxel_size: Input should be a valid number"),
    ("name: x\n" + _METHOD + "datasets: [{name: d, kind: nope}]\n",
     "datasets.0.kind: unknown kind 'nope' for a pairs study (allowed: pair, bunny_conf, relations, "
     "simulated_pair, simulated_objects, simulated_rooms)"),
    ("name: x\n" + _METHOD + "datasets: [{name: d, kind: carmen, log: a.clf}]\n", "datasets.0.kind: unknown kind"),
    ("name: x\nkind: sequence\n" + _METHOD + "datasets: [{name: d, kind: carmen, log: a.clf, start: -1}]\n",
     "datasets.0.start: Input should be greater than or equal to 0"),
    ("name: x\nkind: odometry\n" + _METHOD + _DATASET, "kind: unknown kind 'odometry' for a study"),
    ("name: x\nmethods: [{name: a, by_dataset: {'d*': {config: gicp, foo: 1}}}]\n" + _DATASET,
     "methods.0.by_dataset.d*.foo: unknown key"),
    ("name: x\nlevels: {easy: {translation: 0.1}}\n" + _METHOD + _DATASET, "levels.easy.rotation_deg: missing key"),
    ("name: x\nmethods: [{name: a, variant: point_to_line}, {name: a, baseline: kiss_icp}]\n" + _DATASET,
     "methods: duplicate name(s) a"),
    ("name: x\nmethods: [{name: 'a|b', variant: point_to_line}]\n" + _DATASET, "methods.0.name: a name is"),
    ("name: x\n" + _METHOD, "datasets: missing key"),
])
def test_schema_errors_name_the_key_path(text, message):
    with pytest.raises(StudyError) as info:
        load_study_text(text)
    msg = str(info.value)
    assert message in msg, msg
    assert "\n" not in msg


def test_anchor_keys_are_ignored_and_the_pair_kinds_agree():
    study = load_study_text("name: x\nx-opts: &o {max_iterations: 5}\n"
                            "methods: [{name: a, variant: point_to_line, options: *o}]\n" + _DATASET)
    assert study.methods[0]["options"] == {"max_iterations": 5}
    assert set(PAIR_DATASETS) == set(PAIR_KINDS)


def test_a_bundled_study_loads_by_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no aces_2d file here: the bundled one
    study = load_study("aces_2d")
    assert study.path == resources.study("aces_2d") and study.name == "aces_2d"
    ds = study.datasets[0]
    assert Path(ds["_base"]) == resources.study("aces_2d").parent.resolve()
    assert len(pair_ids(ds)) == 348  # the relative log / relations paths resolve from the study's folder
    with pytest.raises(StudyError, match="study file not found"):
        load_study("no_such_study")


def test_spec_hash_is_the_former_hash():
    def old_hash(obj) -> str:  # registration.studies.harness._hash before the split
        return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]

    for obj in ({"b": 1, "a": [1.5, "x", None]}, "aces|a->b|easy|0|ours", {"p": Path("/x"), "n": 3}):
        assert spec_hash(obj) == old_hash(obj)


# (run id, spec hash) of every run of the bundled studies, computed before the studies package was
# split (harness.expand_runs / run_sequence): count and the first 16 hex digits of the SHA-256 of
# json.dumps([[run_id, spec_hash], ...]). A change here means that existing runs.jsonl files no
# longer resume.
BUNDLED_RUNS = {
    ("aces_2d", None): (34452, "723ccb1effc7d9f8"),
    ("aces_2d", 1): (33, "2e4675d18ef51e33"),
    ("aces_2d", 2): (132, "4d4673719bc3a70a"),
    ("pairs_3d", None): (2304, "56960ba6deb42697"),
    ("pairs_3d", 1): (144, "9be8cc888064fd30"),
    ("pairs_3d", 2): (288, "e799631ad1001713"),
    ("sequences", None): (7, "65d2841f0dcc31cc"),
    ("sequences", 1): (7, "484816d63dcdcd20"),
    ("sequences", 50): (7, "1d8ad15818889187"),
}


@pytest.mark.parametrize("name, limit", list(BUNDLED_RUNS))
def test_run_ids_and_spec_hashes_of_the_bundled_studies_are_unchanged(name, limit):
    study = load_study(name)
    if study.kind == "pairs":
        specs = expand_runs(study, limit)
    else:
        specs = expand_sequence_runs(study, limit, ensure_data=False)  # a folder's path is not hashed
    ids = [[s["run_id"], s["spec_hash"]] for s in specs]
    digest = hashlib.sha256(json.dumps(ids).encode()).hexdigest()[:16]
    assert (len(ids), digest) == BUNDLED_RUNS[(name, limit)]


def _module_imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = "." * node.level + (node.module or "")
            out.add(base)
            out.update(f"{base}.{a.name}" if node.module else base + a.name for a in node.names)
    return out


def test_the_engine_knows_nothing_of_pairs_or_sequences():
    imports = _module_imports(ROOT / "registration" / "studies" / "engine.py")
    parts = {p for name in imports for p in name.split(".")}
    assert not parts & {"pairs", "sequences", "schema", "datasets", "baselines"}, imports


def _crash_on_two(spec: dict) -> dict:
    if spec["run_id"] == "2":
        os._exit(3)  # a library that kills its process
    return {"run_id": spec["run_id"], "spec_hash": spec["spec_hash"], "order": spec["order"], "status": "ok"}


@pytest.mark.slow
def test_a_run_that_kills_its_worker_is_recorded_as_crashed():
    specs = [{"run_id": str(i), "spec_hash": spec_hash(i), "order": [i]} for i in range(3)]
    rows = []
    execute_all(specs, _crash_on_two, rows.append, workers=2, progress=False)
    by_id = {r["run_id"]: r for r in rows}
    assert sorted(by_id) == ["0", "1", "2"] and len(rows) == 3
    assert by_id["2"]["status"] == "crashed" and by_id["0"]["status"] == by_id["1"]["status"] == "ok"


def test_verdict_table_counts_false_accepts_and_rejects_exactly():
    """Exact case: 4 right runs (1 rejected) and 4 wrong (2 accepted, 1 of them gross) in one dataset."""
    from registration.studies.verdicts import verdict_table

    rows = []
    for i, (t_err, passed) in enumerate([(0.01, True), (0.02, True), (0.03, True), (0.04, False),
                                         (0.2, True), (0.5, True), (0.15, False), (2.0, False)]):
        rows.append({"status": "ok", "dataset": "d.1" if i % 2 else "d.2", "method_kind": "ours",
                     "success": t_err < 0.1,
                     "t_err": t_err, "r_err_deg": 0.0, "t_ok": 0.1, "r_ok": 1.0, "quality_passed": passed,
                     "gates_passed": True, "o3d_fitness": 0.9})
    t = verdict_table(pd.DataFrame(rows), ours_only=True)
    ours = t[(t["verdict"] == "ours: gates + verification") & (t["group"] == "all")].iloc[0]
    assert (ours["right"], ours["wrong"], ours["gross"]) == (4, 4, 2)  # gross: beyond 3 x t_ok
    assert ours["false accept %"] == 50.0 and ours["false reject %"] == 25.0
    assert ours["false accept gross %"] == 50.0  # 0.5 m accepted, 2.0 m rejected
    assert set(t["group"]) == {"d", "all"}  # datasets grouped by the name up to the first "."
    gates = t[(t["verdict"] == "ours: gates only (before verification)") & (t["group"] == "all")].iloc[0]
    assert gates["false accept %"] == 100.0 and gates["false reject %"] == 0.0


@pytest.mark.slow
def test_reduced_verification_study_reports_the_verdict(tmp_path):
    df = run_study(STUDIES / "verification.yaml", tmp_path, limit=1, workers=2, progress=False)
    assert (df["status"] == "ok").all()
    for c in ("check_free_space", "check_tight_fitness", "check_reverse_overlap", "gates_passed", "o3d_fitness"):
        assert c in df, c
    assert df["check_tight_fitness"].notna().all()
    # object scans have no sensor origin: their free-space check is skipped (NaN), the others are not
    bunny = df["dataset"].str.startswith("bunny")
    assert df.loc[bunny, "check_free_space"].isna().all() and df.loc[~bunny, "check_free_space"].notna().all()
    summary = (tmp_path / "summary.md").read_text()
    assert "## Verdict: false accepts and false rejects" in summary
    assert "| ours: gates + verification | all |" in summary
    assert (tmp_path / "plots" / "verification_roc.png").stat().st_size > 0


def test_reduced_global_studies(tmp_path):
    """The global-alignment studies at their smallest: every method runs, the global columns are
    filled for our global methods, and the moved-source levels carry the moved truth."""
    df = run_study(STUDIES / "global_2d.yaml", tmp_path / "g2", limit=1, workers=2, progress=False)
    assert (df["status"] == "ok").all(), df[df["status"] != "ok"][["run_id", "error"]]
    ours = df[df["method"].str.startswith("ours-correlative")]
    assert len(ours) >= 2 and (ours["global_method"] == "correlative").all()
    assert ours["global_time_s"].notna().all() and ours["global_unambiguous_passed"].notna().all()
    local = df[df["method"] == "ours-local"]
    assert (local["global_method"].fillna("") == "").all()


@pytest.mark.slow
def test_reduced_global_3d_study(tmp_path):
    df = run_study(STUDIES / "global_3d.yaml", tmp_path, limit=1, workers=2, progress=False)
    assert (df["status"] == "ok").all(), df[df["status"] != "ok"][["run_id", "error"]]
    g = df[df["method"].isin(["ours-tls", "ours-ransac"])]
    assert (g["global_method"].isin(["tls", "ransac"])).all()
    # as scanned the source is not moved; any-rotation moves it (the initial error is then large)
    rot = df[(df["level"] == "any-rotation") & (df["method"] == "ours-local")]
    assert (rot["init_r_err_deg"] > 1.0).all()
    assert "## Verdict: false accepts and false rejects" in (tmp_path / "summary.md").read_text()
