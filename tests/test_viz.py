"""Inspection: Rerun recordings read back with rerun-sdk's own reader, and the matplotlib figures."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest import room_2d

import registration as reg
from registration import ICP, lie, resolve_config
from registration.io import load_cloud

rr = pytest.importorskip("rerun")
pytest.importorskip("matplotlib")

from rerun.chunk import RrdReader  # noqa: E402

from registration.viz import rerun_inspector as ri  # noqa: E402
from registration.viz.plots import plot_result  # noqa: E402


# ----------------------------------------------------------------------------- helpers
class Recording:
    """An .rrd file as {entity path: [pyarrow RecordBatch, ...]} (paths without the leading '/')."""

    def __init__(self, path):
        self.batches: dict[str, list] = {}
        for chunk in RrdReader(path).stream().to_chunks():
            self.batches.setdefault(chunk.entity_path.lstrip("/"), []).append(chunk.to_record_batch())

    @property
    def entities(self) -> set[str]:
        return set(self.batches)

    def rows(self, entity: str, column: str, timeline: str) -> list[tuple[int, object]]:
        """(time on ``timeline``, value of ``column``) for every row of ``entity``, sorted by time."""
        out = []
        for rb in self.batches.get(entity, []):
            names = rb.schema.names
            if timeline not in names:
                continue
            col = next(n for n in names if n == column or n.endswith(":" + column))
            out += zip(rb.column(timeline).to_pylist(), rb.column(col).to_pylist(), strict=True)
        return sorted(out, key=lambda x: x[0])

    def times(self, timeline: str) -> set[int]:
        """Every time on ``timeline`` at which anything was logged."""
        out: set[int] = set()
        for batches in self.batches.values():
            for rb in batches:
                if timeline in rb.schema.names:
                    out.update(rb.column(timeline).to_pylist())
        return out


def pose_at(rec: Recording, entity: str, timeline: str, d: int) -> np.ndarray:
    """The last pose logged under ``entity`` (AnyValues ``T_target_source``, row-major float64)."""
    t, flat = rec.rows(entity, ri.POSE_COMPONENT, timeline)[-1]
    return np.asarray(flat[0] if isinstance(flat[0], list) else flat, dtype=float).reshape(d + 1, d + 1)


def positions(rec: Recording, entity: str, timeline: str) -> tuple[int, np.ndarray]:
    t, pts = rec.rows(entity, "positions", timeline)[-1]
    return t, np.asarray(pts, dtype=float)


class WithCentroids:
    """Forwards to an inspector, passing the centroids through ``on_level`` as the loop is asked to."""

    def __init__(self, inner, source_centroid, target_centroid):
        self.inner, self.cs, self.ct = inner, source_centroid, target_centroid

    def on_level(self, level, source, target, **_loop_centroids):
        self.inner.on_level(level, source, target, source_centroid=self.cs, target_centroid=self.ct)

    def on_iteration(self, state):
        self.inner.on_iteration(state)

    def on_result(self, result):
        self.inner.on_result(result)


def png_size(path) -> tuple[int, int]:
    with open(path, "rb") as f:
        data = f.read(32)
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def nn_median(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.spatial import cKDTree

    return float(np.median(cKDTree(b).query(a)[0]))


COMMON = {
    ri.ENTITY_TARGET, ri.ENTITY_SOURCE, ri.ENTITY_UNMATCHED, ri.ENTITY_CORR_KEPT, ri.ENTITY_CORR_REJECTED,
    ri.ENTITY_POSE_AXES, ri.ENTITY_EIGEN_TRANSLATION, ri.ENTITY_DEGENERATE, ri.ENTITY_COVARIANCE,
    ri.ENTITY_RESIDUALS, ri.ENTITY_COST, ri.ENTITY_INLIERS, ri.ENTITY_ZERO_WEIGHT, ri.ENTITY_STEP_TRANSLATION,
    ri.ENTITY_STEP_ROTATION, ri.ENTITY_POSE, ri.ENTITY_FINAL_POSE, ri.ENTITY_EIGENVALUES, ri.ENTITY_QUALITY,
    ri.ENTITY_SUMMARY, ri.ENTITY_LOG,
}


def check_recording(rec: Recording, result, timeline: str = "iteration") -> None:
    """Entity paths, one iteration step per iteration, and the final pose, read back."""
    d = result.dim
    assert COMMON <= rec.entities, COMMON - rec.entities
    if d == 3:
        assert ri.ENTITY_EIGEN_ROTATION in rec.entities
    n = result.iterations
    assert n == len(result.history) > 0
    cost = rec.rows(ri.ENTITY_COST, "scalars", timeline)
    assert [t for t, _ in cost] == list(range(n))
    np.testing.assert_allclose([v[0] for _, v in cost], [h.cost for h in result.history], rtol=1e-12)
    inl = rec.rows(ri.ENTITY_INLIERS, "scalars", timeline)
    assert [int(v[0]) for _, v in inl] == [h.n_inliers for h in result.history]
    assert rec.times(timeline) == set(range(n))  # nothing logged off the iteration steps
    assert np.array_equal(pose_at(rec, ri.ENTITY_FINAL_POSE, timeline, d), result.T_target_source)
    assert np.array_equal(pose_at(rec, ri.ENTITY_POSE, timeline, d), result.T_target_source)
    assert len(rec.rows(ri.ENTITY_POSE, ri.POSE_COMPONENT, timeline)) == n
    [(_, text)] = rec.rows(ri.ENTITY_QUALITY, "text", timeline)
    assert ("PASS" if result.quality.passed else "FAIL") in text[0]


# ----------------------------------------------------------------------------- Rerun
def test_rerun_2d_recording_reads_back(tmp_path):
    tgt = room_2d(0.03) + [1.0, 2.0]  # no point at exactly (0, 0), which preprocessing drops
    T_true = lie.from_xytheta(0.15, -0.1, np.radians(4.0))
    src = lie.transform_points(lie.inverse(T_true), tgt[::2])  # source in its own frame
    cfg = resolve_config(variant="point_to_line")
    path = tmp_path / "run2d.rrd"
    with ri.RerunInspector(path) as insp:
        result = ICP(cfg, inspector=insp).register(reg.Cloud(src), reg.Cloud(tgt))
    rec = Recording(path)
    check_recording(rec, result)
    # the loop does not pass the centroids yet: they were recovered, and match the ones it used
    frame = ICP(cfg).prepare(reg.Cloud(src), reg.Cloud(tgt)).frame
    np.testing.assert_allclose(insp._cs, frame.source_centroid, atol=1e-9)
    np.testing.assert_allclose(insp._ct, frame.target_centroid, atol=0)
    # clouds are drawn in the target frame: the target as given, the last source on top of it
    _, drawn_tgt = positions(rec, ri.ENTITY_TARGET, "iteration")
    np.testing.assert_allclose(drawn_tgt, tgt, atol=1e-5)
    t, drawn_src = positions(rec, ri.ENTITY_SOURCE, "iteration")
    assert t == result.iterations - 1
    np.testing.assert_allclose(drawn_src, lie.transform_points(result.T_target_source, src), atol=1e-5)
    assert nn_median(drawn_src, drawn_tgt) < 0.02
    # correspondences: one line per kept pair of the last iteration, two points each
    [(_, strips)] = rec.rows(ri.ENTITY_CORR_KEPT, "strips", "iteration")[-1:]
    assert len(strips) == result.history[-1].n_inliers and all(len(s) == 2 for s in strips)


def test_rerun_3d_recording_with_centroids_from_on_level(tmp_path, data_dir):
    d = data_dir / "lidar-pair"
    src, tgt = load_cloud(d / "source.ply"), load_cloud(d / "target.ply")
    cfg = resolve_config(config="point_to_plane", voxel_size=[1.0, 0.5, 0.25])
    frame = ICP(cfg).prepare(src, tgt).frame
    cs, ct = frame.source_centroid, frame.target_centroid
    path = tmp_path / "run3d.rrd"
    insp = ri.RerunInspector(path, origin="target_centroid")
    result = ICP(cfg, inspector=WithCentroids(insp, cs, ct)).register(src, tgt)
    insp.close()
    rec = Recording(path)
    check_recording(rec, result)
    assert len(rec.rows(ri.ENTITY_TARGET, "positions", "iteration")) == len(cfg.voxel_size)  # once per level
    assert [lv for lv, _ in rec.rows(ri.ENTITY_TARGET, "positions", "level")] == [0, 1, 2]
    [(_, half)] = rec.rows(ri.ENTITY_COVARIANCE, "half_sizes", "iteration")
    C = result.covariance[:3, :3]
    np.testing.assert_allclose(sorted(np.ravel(half)), 3.0 * np.sqrt(np.linalg.eigvalsh(C)), rtol=1e-5)
    _, drawn_src = positions(rec, ri.ENTITY_SOURCE, "iteration")
    _, drawn_tgt = positions(rec, ri.ENTITY_TARGET, "iteration")
    assert nn_median(drawn_src, drawn_tgt) < 0.15  # aligned (0.25 m voxels)
    # drawn relative to the target centroid (origin="target_centroid"), inside the target's bounds
    assert np.all(drawn_tgt + ct >= tgt.points.min(axis=0) - 1e-3)
    assert np.all(drawn_tgt + ct <= tgt.points.max(axis=0) + 1e-3)


def test_centroids_read_from_the_iteration_state(tmp_path):
    """The other way the loop may hand over the centroids: attributes of ``IterationState``."""
    from types import SimpleNamespace

    tgt = room_2d(0.04) + [3.0, -1.0]
    src = lie.transform_points(lie.from_xytheta(0.1, 0.2, np.radians(-3.0)), tgt)
    cfg = resolve_config(variant="point_to_point")
    frame = ICP(cfg).prepare(reg.Cloud(src), reg.Cloud(tgt)).frame
    cs, ct = frame.source_centroid, frame.target_centroid

    class StateWithCentroids(WithCentroids):
        def on_level(self, level, source, target, **_loop_centroids):
            self.inner.on_level(level, source, target)  # hide the loop's centroids: use the state's

        def on_iteration(self, state):
            self.inner.on_iteration(SimpleNamespace(**state.__dict__, source_centroid=self.cs, target_centroid=self.ct))

    path = tmp_path / "state.rrd"
    with ri.RerunInspector(path) as insp:
        result = ICP(cfg, inspector=StateWithCentroids(insp, cs, ct)).register(reg.Cloud(src), reg.Cloud(tgt))
    assert insp._cs is cs or np.array_equal(insp._cs, cs)
    rec = Recording(path)
    check_recording(rec, result)
    _, drawn = positions(rec, ri.ENTITY_SOURCE, "iteration")
    np.testing.assert_allclose(drawn, lie.transform_points(result.T_target_source, src), atol=1e-5)
    assert not any("recovered" in t[0] for _, t in rec.rows(ri.ENTITY_LOG, "text", "iteration"))


def test_several_registrations_in_one_recording(tmp_path):
    tgt = room_2d(0.04)
    results = []
    path = tmp_path / "study.rrd"
    with ri.RerunInspector(path) as insp:
        for name, (x, y, deg) in {"a": (0.1, 0.05, 2.0), "b": (-0.2, 0.1, -5.0)}.items():
            insp.start_pair(name)
            src = lie.transform_points(lie.from_xytheta(x, y, np.radians(deg)), tgt)
            results.append(reg.align(src, tgt, variant="point_to_point", inspector=insp))
        # reused without start_pair: it starts a pair of its own
        results.append(reg.align(tgt[::2], tgt, variant="point_to_point", inspector=insp))
    rec = Recording(path)
    for prefix, res in zip(("a/", "b/", "pair002/"), results, strict=True):
        check_recording(rec, res, timeline=prefix + "iteration")
    assert [p for p, _ in rec.rows(f"{ri.ENTITY_STUDY}/fitness", "scalars", ri.TIMELINE_PAIR)] == [0, 1, 2]
    finals = rec.rows(ri.ENTITY_FINAL_POSE, ri.POSE_COMPONENT, ri.TIMELINE_PAIR)
    for (p, flat), res in zip(finals, results, strict=True):
        assert np.array_equal(np.reshape(flat, (3, 3)), res.T_target_source), p


def test_several_registrations_as_entity_subtrees(tmp_path):
    tgt = room_2d(0.04)
    path = tmp_path / "study_entities.rrd"
    results = []
    with ri.RerunInspector(path, separate_pairs="entities") as insp:
        for name, x in (("a", 0.1), ("b", -0.15)):
            insp.start_pair(name)
            src = lie.transform_points(lie.from_xytheta(x, 0.0, np.radians(2.0)), tgt)
            results.append(reg.align(src, tgt, variant="point_to_point", inspector=insp))
    rec = Recording(path)
    for name, res in zip("ab", results, strict=True):
        cost = rec.rows(f"pairs/{name}/{ri.ENTITY_COST}", "scalars", "iteration")
        assert [t for t, _ in cost] == list(range(res.iterations))
        assert np.array_equal(pose_at(rec, f"pairs/{name}/{ri.ENTITY_FINAL_POSE}", "iteration", 2),
                              res.T_target_source)
    assert not any(e.startswith("world") for e in rec.entities)
    assert len(rec.rows(f"{ri.ENTITY_STUDY}/iterations", "scalars", ri.TIMELINE_PAIR)) == 2


def test_inspector_needs_a_destination():
    with pytest.raises(ValueError):
        ri.RerunInspector()


# ----------------------------------------------------------------------------- matplotlib
def test_plot_2d_result_with_clouds(tmp_path):
    tgt = room_2d(0.03)
    T0 = lie.from_xytheta(0.1, 0.0, 0.0)
    src = lie.transform_points(lie.from_xytheta(0.2, -0.1, np.radians(3.0)), tgt)
    res = reg.align(src, tgt, variant="point_to_line", init=T0)
    out = plot_result(res, src, tgt, path=tmp_path / "fig2d.png", width=900, height=600, init=T0)
    assert out.stat().st_size > 10_000 and png_size(out) == (900, 600)


def test_plot_3d_result_with_clouds(tmp_path, data_dir):
    src = load_cloud(data_dir / "bunny-pcl" / "bun4.pcd")
    tgt = load_cloud(data_dir / "bunny-pcl" / "bun0.pcd")
    res = reg.align(src, tgt, variant="point_to_point")
    out = plot_result(res, src, tgt, path=tmp_path / "fig3d.png", width=1000, height=1100)
    assert out.stat().st_size > 10_000 and png_size(out) == (1000, 1100)


def test_plot_from_the_cli_json(tmp_path):
    from typer.testing import CliRunner

    from registration.cli import app

    tgt = room_2d(0.03)
    src = lie.transform_points(lie.from_xytheta(0.1, 0.05, np.radians(2.0)), tgt)
    np.save(tmp_path / "src.npy", src)
    np.save(tmp_path / "tgt.npy", tgt)
    out_json = tmp_path / "result.json"
    p = CliRunner().invoke(app, ["align", str(tmp_path / "src.npy"), str(tmp_path / "tgt.npy"),
                                 "--variant", "point_to_line", "--output", str(out_json), "--quiet"])
    assert p.exit_code in (0, 3, 4), p.output
    payload = json.loads(out_json.read_text())
    assert "config" in payload
    a = plot_result(payload, path=tmp_path / "from_json.png", width=640, height=400)
    assert a.stat().st_size > 5_000 and png_size(a) == (640, 400)
    b = plot_result(payload, src, tgt, path=tmp_path / "from_json_clouds.png", width=800, height=700)
    assert b.stat().st_size > 5_000 and png_size(b) == (800, 700)


def test_study_recording_has_a_pair_per_run(tmp_path):
    """`registration study --rerun`: our methods' runs of a reduced study, one recording, a pair each."""
    from registration.studies import load_study
    from registration.studies.pairs import expand_runs
    from registration.studies.record import record_study

    study_yaml = Path(__file__).parents[1] / "registration" / "resources" / "studies" / "aces_2d.yaml"
    path = tmp_path / "study.rrd"
    n = record_study(study_yaml, path, limit=1)
    ours = [s for s in expand_runs(load_study(study_yaml), 1) if "baseline" not in s["method"]]
    assert n == len(ours) > 0
    rec = Recording(path)
    pairs = {e.split("/")[1] for e in rec.entities if e.startswith("pairs/")}
    assert len(pairs) == n
    assert len(rec.rows(f"{ri.ENTITY_STUDY}/iterations", "scalars", ri.TIMELINE_PAIR)) == n
