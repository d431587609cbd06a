"""Figures a user can read: notes on what is not drawn, residual views that show a small correction
on a large scan, units and integer ticks, panels that are not strips, study plots that tell 11
methods apart, reduced runs marked as such, and report file names that stay in the report folder."""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from conftest import room_2d

import registration as reg
from registration import lie
from registration.io import load_cloud

pytest.importorskip("matplotlib")

from matplotlib.figure import Figure  # noqa: E402
from matplotlib.text import Text  # noqa: E402

from registration.studies import report  # noqa: E402
from registration.viz import plots  # noqa: E402
from registration.viz.plots import MAX_PLOT_POINTS, plot_notes, plot_result  # noqa: E402


# ----------------------------------------------------------------------------- helpers
@pytest.fixture
def saved_figures(monkeypatch):
    """Every matplotlib Figure saved during the test, in order (saved as usual too)."""
    figs: list[Figure] = []
    original = Figure.savefig

    def savefig(self, *args, **kwargs):
        figs.append(self)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", savefig)
    return figs


def texts(fig: Figure) -> list[str]:
    return [t.get_text() for t in fig.findobj(Text) if t.get_text()]


def conv_axes(fig: Figure):
    [ax] = [a for a in fig.axes if a.get_xlabel() == "iteration"]
    return ax


def scene_2d():
    tgt = room_2d(0.03) + [1.0, 2.0]
    T0 = lie.from_xytheta(0.1, 0.0, 0.0)
    src = lie.transform_points(lie.from_xytheta(0.2, -0.1, np.radians(3.0)), tgt)
    res = reg.align(src, tgt, variant="point_to_line", init=T0)
    return res, src, tgt, T0


def lidar_payload(data_dir: Path) -> dict:
    """A result dictionary at the bundled reference pose (no ICP run needed)."""
    T = np.loadtxt(data_dir / "lidar-pair" / "T_target_source.txt")
    hist = [{"level": 0, "cost": 0.01 / (k + 1), "n_inliers": 60000 + 10 * k, "step_translation": 0.1,
             "step_rotation": 0.01, "kernel_scale": None} for k in range(7)]
    return {"T_target_source": T.tolist(), "inlier_rmse": 0.07, "fitness": 0.99, "history": hist,
            "iterations": 7, "converged": True, "stop_reason": "step_size", "variant": "point_to_plane",
            "backend": "native", "quality": {"passed": True, "reasons": []},
            "config": {"max_correspondence_distance": 1.0}}


# ----------------------------------------------------------------------------- plot_result
def test_missing_clouds_are_noted_in_the_list_and_the_figure(tmp_path, saved_figures):
    res, src, tgt, _ = scene_2d()
    payload = res.to_dict()
    assert plot_notes(payload) == [
        "no --source/--target given: only the convergence curve is drawn (pass both clouds for the overlay)"]
    [only_src] = plot_notes(res, source=src)
    assert only_src.startswith("no --target given") and "both clouds" in only_src
    assert plot_notes(res, src, tgt) == []  # everything drawn: nothing to say
    # one cloud is no longer an error: the curve is drawn, and the note says why there is no overlay
    out = plot_result(res, source=src, path=tmp_path / "one.png", width=700, height=450)
    assert isinstance(out, Path) and out.is_file()
    plot_result(payload, path=tmp_path / "none.png", width=640, height=400)
    drawn = " ".join(" ".join(" ".join(texts(f)).split()) for f in saved_figures)
    assert "no --target given" in drawn and "no --source/--target given" in drawn
    # a result without per-iteration history says so too
    no_hist = {**payload, "history": [], "backend": "open3d"}
    assert any("no per-iteration history" in n and "open3d" in n for n in plot_notes(no_hist, src, tgt))
    with pytest.raises(ValueError, match="3D"):
        plot_notes(payload, np.zeros((5, 3)) + 1.0, np.zeros((5, 3)) + 1.0)


def test_units_integer_ticks_and_equal_aspect_panels(tmp_path, saved_figures):
    res, src, tgt, T0 = scene_2d()
    plot_result(res, src, tgt, path=tmp_path / "f.png", width=1200, height=800, init=T0)
    [fig] = saved_figures
    assert " m," in fig.get_suptitle() or fig.get_suptitle().rstrip().endswith(" m")  # RMSE with its unit
    ax = conv_axes(fig)
    assert "(m²)" in ax.get_ylabel()
    locs = ax.get_xticks()
    shown = locs[(locs >= ax.get_xlim()[0]) & (locs <= ax.get_xlim()[1])]
    assert len(shown) >= 2 and np.allclose(shown, np.round(shown))
    assert all(t.get_text().lstrip("−-").isdigit() for t in ax.get_xticklabels() if t.get_text())
    views = [a for a in fig.axes if a.get_title().startswith(("before", "after"))]
    assert len(views) == 2
    for a in views:
        assert a.get_aspect() == 1.0 and a.get_adjustable() == "datalim"
        box = a.get_position()
        assert box.width > 0.2 and box.height > 0.3, box  # a real share of the figure, not a strip
    [cbar] = [a for a in fig.axes if "distance to nearest target point (m" in a.get_ylabel()]
    assert cbar is not None


def test_residual_view_and_zoom_on_the_lidar_pair(tmp_path, data_dir, saved_figures):
    """80 m scan, 0.5 m correction: the residual colours and the zoom show it; subsampled, quickly."""
    src = load_cloud(data_dir / "lidar-pair" / "source.ply")
    tgt = load_cloud(data_dir / "lidar-pair" / "target.ply")
    doc = lidar_payload(data_dir)
    t0 = time.perf_counter()
    plot_result(doc, src, tgt, path=tmp_path / "lidar.png")
    elapsed = time.perf_counter() - t0
    assert elapsed < 6.0, elapsed  # about a second on an idle core; the machine is shared
    [fig] = saved_figures
    notes = plot_notes(doc, src, tgt)
    assert len(notes) == 1 and "subsampled" in notes[0] and "20,000 of" in notes[0]
    by_title = {a.get_title(): a for a in fig.axes}
    before, after = by_title["before (identity), top-down"], by_title["after (T_target_source), top-down"]
    for ax in fig.axes:
        for coll in ax.collections:
            assert len(coll.get_offsets()) <= MAX_PLOT_POINTS
    # the source layer is coloured by residual, clipped at 3 x the inlier RMSE (0.21 m, under the 1 m gate)
    rb, ra = (next(c for c in ax.collections if c.get_array() is not None) for ax in (before, after))
    assert ra.get_clim() == pytest.approx((0.0, 0.21))
    q_before, q_after = (np.percentile(np.asarray(c.get_array()), 75) for c in (rb, ra))
    assert q_after < 0.21 < q_before and q_after < 0.5 * q_before  # after is visibly better
    zoom = by_title["zoom on the dashed square, top-down"]
    zoom_w = np.ptp(zoom.get_xlim())
    assert zoom_w < 0.25 * np.ptp(after.get_xlim())  # a close-up ...
    assert zoom_w > 10 * 0.5 * 0.2  # ... in which a 0.5 m correction is a visible fraction
    assert any(p.get_linestyle() == "--" for p in after.patches)  # the zoomed square, marked
    [cbar] = [a for a in fig.axes if a.get_ylabel().startswith("distance to nearest target point (m")]
    assert "0.21 m" in cbar.get_ylabel()


def test_residual_scale_from_rmse_gate_or_data():
    s = {"inlier_rmse": 0.1, "max_distance": float("nan")}
    assert plots.residual_scale(s) == pytest.approx(0.3)
    assert plots.residual_scale({**s, "max_distance": 0.2}) == pytest.approx(0.2)  # capped at the gate
    assert plots.residual_scale({"inlier_rmse": float("nan"), "max_distance": 0.5}) == 0.5
    assert plots.residual_scale({"inlier_rmse": float("inf"), "max_distance": float("nan")}) is None


# ----------------------------------------------------------------------------- study reports
def study_frame(n_methods: int = 11, n: int = 8, n_levels: int = 3) -> pd.DataFrame:
    """A pairs-study table with the columns the report reads: ``n_methods`` methods, ``n_levels`` levels."""
    rng = np.random.default_rng(0)
    rows = []
    for k in range(n_methods):
        baseline = k >= n_methods - 2
        m = f"{'base' if baseline else 'ours'}-{k:02d}"
        levels = (("easy", 0.1, 2.0), ("medium", 0.5, 10.0), ("hard", 1.0, 20.0))[:n_levels]
        for li, (lv, tr, rot) in enumerate(levels):
            for s in range(n):
                te = float(rng.lognormal(np.log(0.02 * (1 + li)), 1.0))
                ok = s != n - 1
                rows.append(dict(study="synthetic", dataset="d", pair="p0", method=m,
                                 method_kind="baseline" if baseline else "ours", level=lv, level_translation=tr,
                                 level_rotation_deg=rot, sample=s, seed=s, t_ok=0.1, r_ok=2.0,
                                 status="ok" if ok else "error", error="" if ok else "RuntimeError: x",
                                 t_err=te if ok else np.nan, r_err_deg=10 * te if ok else np.nan,
                                 success=bool(ok and te < 0.1), iterations=10 + k, time_s=0.01 * (1 + k),
                                 quality_passed=ok))
    return pd.DataFrame(rows)


STUDY = SimpleNamespace(name="synthetic", raw={}, seed=0, threads=1)
BANNER = "REDUCED RUN (--limit 2): not the full study"


def _no_overlap(fig: Figure, artist) -> bool:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    r = FigureCanvasAgg(fig).get_renderer()  # pyplot.close left the figure without its canvas
    box = artist.get_window_extent(r)
    return all(not box.overlaps(ax.get_window_extent(r)) for ax in fig.axes)


def test_eleven_methods_are_told_apart(tmp_path, saved_figures):
    df = study_frame()
    report.write_report(df, STUDY, tmp_path)
    figs = {f.get_suptitle(): f for f in saved_figures}
    assert len(saved_figures) == 3
    cdf = next(f for t, f in figs.items() if "cumulative error" in t)
    for ax in cdf.axes:
        lines = [ln for ln in ax.lines if ln.get_label() and not ln.get_label().startswith("_")]
        assert len(lines) == 11
        assert len({(ln.get_color(), ln.get_linestyle(), ln.get_marker()) for ln in lines}) == 11
        assert len({ln.get_linestyle() for ln in lines}) >= 4 and len({ln.get_marker() for ln in lines}) >= 8
        assert all(ln.get_linewidth() <= 1.5 and (ln.get_alpha() or 1.0) < 1.0 for ln in lines)
    for f in saved_figures:  # one legend per figure, outside every axes, naming every method
        [leg] = f.legends
        assert len(leg.get_texts()) == 11 and _no_overlap(f, leg)
        assert not any(ax.get_legend() for ax in f.axes)
    bars = next(f for t, f in figs.items() if "success rate" in t)
    [ax] = bars.axes
    assert len(ax.patches) == 11 * 3  # grouped: a bar per method and level
    success, _, _ = report.summary_tables(df)
    labels = [t.get_text() for t in ax.texts]
    assert labels[:3] == [f"{v:.0f}" for v in success.iloc[0, :3]]  # value labels, first method's levels
    assert len({p.get_facecolor() for p in ax.patches}) == 11
    assert not any(BANNER in f.get_suptitle() for f in saved_figures)  # full run: no marker
    assert "REDUCED RUN" not in (tmp_path / "summary.md").read_text()


def test_a_reduced_run_is_marked_in_the_summary_and_every_figure(tmp_path, saved_figures):
    df = study_frame(n_methods=3, n=3, n_levels=1)
    summary = report.write_report(df, STUDY, tmp_path / "a", limit=2).read_text()
    assert summary.splitlines()[0].startswith(f"**{BANNER}**")
    assert len(saved_figures) == 3 and all(f.get_suptitle().startswith(BANNER) for f in saved_figures)
    # or carried by the table instead of the keyword
    assert report._limit_of(df, None) is None
    df.attrs["limit"] = 2
    assert report._limit_of(df, None) == 2 and report._limit_of(df, 5) == 5
    ref = np.c_[np.linspace(0, 5, 20), np.zeros(20), np.zeros(20)]
    seq = pd.DataFrame([{"sequence": "s", "method": "ours", "status": "ok", "error": ""}])
    text = report.write_sequence_report(seq, STUDY, tmp_path / "c", {"s": (ref, "reference", {"ours": ref})},
                                        limit=50).read_text()
    assert text.startswith("**REDUCED RUN (--limit 50): not the full study**")
    assert saved_figures[-1].get_suptitle().startswith("REDUCED RUN (--limit 50)")


@pytest.mark.parametrize("name, expected", [
    ("../../x", "______x"), ("..", "__"), (".hidden", "_hidden"), ("a b/c\\d", "a_b_c_d"), ("", "_"),
    ("ok-name_1.2", "ok-name_1.2"), ("a...b", "a___b"), ("/etc/passwd", "_etc_passwd"), ("é", "_"),
])
def test_safe_name(name, expected):
    assert report.safe_name(name) == expected


def test_sequence_names_cannot_write_outside_the_report(tmp_path):
    out = tmp_path / "deep" / "report"
    ref = np.c_[np.linspace(0, 5, 20), np.zeros(20), np.zeros(20)]
    names = ["../../x", "a/b", "a_b", ".."]
    seq = pd.DataFrame([{"sequence": n, "method": "ours", "status": "ok", "error": ""} for n in names])
    summary = report.write_sequence_report(seq, STUDY, out, {n: (ref, "reference", {"ours": ref}) for n in names})
    made = sorted(p.name for p in (out / "plots").iterdir())
    assert made == sorted(["trajectory_______x.png", "trajectory___.png", "trajectory_a_b.png", "trajectory_a_b-2.png"])
    every = {p.resolve() for p in tmp_path.rglob("*") if p.is_file()}
    assert all(out.resolve() in p.parents for p in every), every  # nothing beside or above the report
    text = summary.read_text()
    assert all(f"(plots/{fn})" in text for fn in made)
