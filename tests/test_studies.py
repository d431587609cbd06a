"""Comparison studies: reduced 2D and 3D studies end to end, determinism, resuming, Dask, sequences."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from registration import lie
from registration.studies import TIMING_COLUMNS, StudyError, load_study, run_sequence, run_study
from registration.studies.perturb import Level, perturbation, run_seed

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
