"""The report of a study: the raw table (CSV, Parquet), a markdown summary and PNG plots.

Pairs studies (``write_report``)
--------------------------------
``runs.csv`` / ``runs.parquet``
    Every run (``registration.studies.pairs.execute_run`` documents the columns).
``summary.md``
    Per method: the success rate per perturbation level (success: translation error < ``t_ok`` and
    rotation error < ``r_ok``, the thresholds of the run's dataset), the 50 / 75 / 95 % quantiles of
    both errors over all levels, the median time and iterations, and how many runs raised; then the
    success rate per dataset. A run that raised counts as a failure, and in the quantiles as an
    infinite error (so a method cannot look better by failing loudly).
``plots/error_cdf.png``
    Cumulative distribution of translation and rotation errors, one row per level, one line per method.
``plots/success_vs_perturbation.png``
    Success rate against the level's magnitude, one line per method.
``plots/time_vs_accuracy.png``
    Median time per run against the median translation error and against the success rate.

Sequence studies (``write_sequence_report``)
--------------------------------------------
``sequences.csv`` / ``sequences.parquet``, ``summary.md`` (frames, frames per second, ATE and RPE,
the reference they were measured against) and ``plots/trajectory_<sequence>.png`` (top-down x-y,
every method after the SE(3) alignment evo applies for the ATE, and the reference).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ..io import write_atomic
from .engine import safe_name

__all__ = ["summary_tables", "write_report", "write_sequence_report", "QUANTILES", "method_styles",
           "reduced_banner", "safe_name", "trajectory_plot"]

QUANTILES = (0.5, 0.75, 0.95)


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _errors_inf(g: Any, col: str) -> np.ndarray:
    v = g[col].to_numpy(dtype=float, na_value=np.nan)
    return np.where(np.isfinite(v), v, np.inf)


def _level_order(df: Any) -> list[str]:
    lv = df.groupby("level")[["level_translation", "level_rotation_deg"]].max()
    return list(lv.sort_values(["level_translation", "level_rotation_deg"]).index)


def _method_order(df: Any) -> list[str]:
    seen = []
    for m in df["method"]:
        if m not in seen:
            seen.append(m)
    return seen


def summary_tables(df: Any) -> tuple[Any, Any, Any]:
    """The summary's tables as DataFrames.

    Parameters
    ----------
    df : pandas.DataFrame
        A pairs study's table.

    Returns
    -------
    success : DataFrame
        Success rate (%) per method (rows) and level (columns), plus ``all``.
    stats : DataFrame
        Per method: error quantiles, median time (ms), median iterations, run and error counts.
    per_dataset : DataFrame
        Success rate (%) per method (rows) and dataset (columns).
    """
    import pandas as pd

    levels, methods = _level_order(df), _method_order(df)
    ok = df["success"].fillna(False).astype(bool)
    d = df.assign(_ok=ok)
    success = (d.pivot_table(index="method", columns="level", values="_ok", aggfunc="mean") * 100.0)
    success = success.reindex(index=methods, columns=levels)
    success["all"] = d.groupby("method")["_ok"].mean().reindex(methods) * 100.0
    per_dataset = d.pivot_table(index="method", columns="dataset", values="_ok", aggfunc="mean") * 100.0
    per_dataset = per_dataset.reindex(index=methods, columns=list(dict.fromkeys(df["dataset"])))
    rows = []
    for m in methods:
        g = df[df["method"] == m]
        te, re = _errors_inf(g, "t_err"), _errors_inf(g, "r_err_deg")
        it = g["iterations"].to_numpy(dtype=float, na_value=np.nan) if "iterations" in g else np.array([np.nan])
        it = it[it >= 0]
        tm = g["time_s"].to_numpy(dtype=float, na_value=np.nan) if "time_s" in g else np.array([np.nan])
        row = {"method": m, "kind": g["method_kind"].iloc[0], "runs": len(g),
               "errors": int((g["status"] != "ok").sum())}
        for q in QUANTILES:
            row[f"t_err_q{int(q * 100)}"] = float(np.quantile(te, q, method="inverted_cdf"))
        for q in QUANTILES:
            row[f"r_err_q{int(q * 100)}"] = float(np.quantile(re, q, method="inverted_cdf"))
        row["median_ms"] = float(np.nanmedian(tm) * 1e3) if np.isfinite(tm).any() else float("nan")
        row["median_iterations"] = float(np.median(it)) if it.size else float("nan")
        qp = g["quality_passed"].astype("boolean").fillna(False).to_numpy(bool)
        ok = g["success"].astype("boolean").fillna(False).to_numpy(bool)
        ran = (g["status"] == "ok").to_numpy()
        row["gate_pass_pct"] = float(qp[ran].mean() * 100.0) if ran.any() else float("nan")
        bad = ran & ~ok
        row["gate_accepts_failures_pct"] = float(qp[bad].mean() * 100.0) if bad.any() else float("nan")
        row["gate_rejects_successes_pct"] = float((~qp[ok]).mean() * 100.0) if ok.any() else float("nan")
        rows.append(row)
    stats = pd.DataFrame(rows).set_index("method")
    return success, stats, per_dataset


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "–"
    if isinstance(v, (float, np.floating)):
        if np.isinf(v):
            return "fail"
        return f"{v:.{digits}g}"
    return str(v)


def _md_table(frame: Any, index_name: str, digits: int = 3, pct: bool = False) -> str:
    cols = list(frame.columns)
    lines = ["| " + " | ".join([index_name, *map(str, cols)]) + " |",
             "|" + "---|" + "---:|" * len(cols)]
    for idx, r in frame.iterrows():
        cells = [(f"{r[c]:.0f} %" if pct and np.isfinite(r[c]) else _fmt(r[c], digits)) for c in cols]
        lines.append("| " + " | ".join([str(idx), *cells]) + " |")
    return "\n".join(lines)


def reduced_banner(limit: int | None) -> str | None:
    """The marker of a reduced run (``--limit N``), None for a full one."""
    return None if limit is None else f"REDUCED RUN (--limit {int(limit)}): not the full study"


def _unique_file(stem: str, suffix: str, used: set[str]) -> str:
    """``stem + suffix``, or ``stem-2 + suffix`` ... when sanitising made two names the same."""
    fn, k = stem + suffix, 2
    while fn in used:
        fn, k = f"{stem}-{k}{suffix}", k + 1
    used.add(fn)
    return fn


def _save(fig: Any, path: Path, banner: str | None = None) -> None:
    """Write ``fig`` as a PNG, whole or not at all; ``banner`` (a reduced run) heads its title."""
    import io

    if banner:
        title = fig.get_suptitle()
        fig.suptitle(banner + ("\n" + title if title else ""), color="#b03a2e", fontweight="bold")
        from matplotlib.layout_engine import ConstrainedLayoutEngine

        if not isinstance(fig.get_layout_engine(), ConstrainedLayoutEngine):  # tight_layout: make room for it
            n_lines = 1 + (title.count("\n") + 1 if title else 0)
            fig.tight_layout(rect=(0, 0, 1, 1 - (0.1 + 0.3 * n_lines) / fig.get_figheight()))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    write_atomic(path, buf.getvalue())


_LINESTYLES = ("-", "--", "-.", ":")
_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">", "h")
_HATCHES = ("", "////", "....", "xxx")


def _colors(n: int) -> list[Any]:
    """``n`` colours: tab10, or for more than ten tab20's dark shades first, then its light ones."""
    plt = _plt()
    if n <= 10:
        cmap = plt.get_cmap("tab10")
        return [cmap(i) for i in range(n)]
    cmap = plt.get_cmap("tab20")
    order = list(range(0, 20, 2)) + list(range(1, 20, 2))
    return [cmap(order[i % 20]) for i in range(n)]


def method_styles(methods: list[str], baselines: Iterable[str] = ()) -> dict[str, dict]:
    """A style per method: colour, line style, marker and bar hatch, all cycling with the method's index.

    With 11 methods no two share the (colour, line style, marker) triple, and lines drawn on top
    of each other still differ in dash pattern and marker. Baselines get hollow markers.

    Returns
    -------
    dict
        ``{method: {"color", "ls", "marker", "hatch", "baseline", "label"}}``.
    """
    colors = _colors(max(len(methods), 1))
    base = set(baselines)
    return {m: {"color": colors[i], "ls": _LINESTYLES[i % len(_LINESTYLES)], "marker": _MARKERS[i % len(_MARKERS)],
                "hatch": _HATCHES[(i // len(_LINESTYLES)) % len(_HATCHES)], "baseline": m in base,
                "label": m + (" (baseline)" if m in base else "")}
            for i, m in enumerate(methods)}


def _line_kw(st: dict) -> dict:
    """Keyword arguments of ``Axes.plot`` for one method's line: thin, slightly transparent, marked."""
    return {"color": st["color"], "ls": st["ls"], "marker": st["marker"], "lw": 1.1, "alpha": 0.85, "ms": 4,
            "mfc": "none" if st["baseline"] else st["color"], "mec": st["color"]}


def _legend_outside(fig: Any, styles: dict, kind: str = "line") -> None:
    """One legend for the whole figure, right of the axes (constrained layout makes room for it)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles: list[Any]
    if kind == "bar":
        handles = [Patch(facecolor=st["color"], hatch=st["hatch"], edgecolor="0.25", label=st["label"])
                   for st in styles.values()]
    elif kind == "marker":
        handles = [Line2D([], [], ls="none", marker=st["marker"], color=st["color"], ms=7,
                          mfc="none" if st["baseline"] else st["color"], label=st["label"]) for st in styles.values()]
    else:
        handles = [Line2D([], [], **{**_line_kw(st), "alpha": 1.0}, label=st["label"]) for st in styles.values()]
    # centred on the right edge: clear of the (centred, possibly long) title
    fig.legend(handles=handles, loc="outside right center", fontsize=8, title="method", title_fontsize=8,
               frameon=False)


def _cdf_axis(ax: Any, df: Any, lv: str, ci: int, methods: list[str], styles: dict, mixed: bool) -> None:
    """One panel of the error CDFs: level ``lv``, translation (``ci=0``) or rotation (``ci=1``)."""
    col, label, thr = (("t_err", "translation error", "t_ok"), ("r_err_deg", "rotation error", "r_ok"))[ci]
    drawn = False
    for k, m in enumerate(methods):
        g = df[(df["method"] == m) & (df["level"] == lv)]
        if g.empty:
            continue
        v = _errors_inf(g, col)
        if mixed:
            v = v / g[thr].to_numpy(float)
        v = v[np.argsort(v, kind="stable")]
        y = np.arange(1, v.size + 1) / v.size
        fin = np.isfinite(v)
        if fin.any():
            n = int(fin.sum())
            every = max(1, n // 5)  # a few markers per line, staggered so that methods do not stack them
            ax.step(np.maximum(v[fin], 1e-6), y[fin], where="post", label=styles[m]["label"],
                    markevery=(k % every, every), **_line_kw(styles[m]))
            drawn = True
    for t in [1.0] if mixed else sorted(set(df.loc[df["level"] == lv, thr])):
        ax.axvline(t, color="grey", lw=0.8, ls=":")
    if drawn:
        ax.set_xscale("log")
    ax.set_ylim(0, 1.02)
    unit = (" / " + thr) if mixed else (" (m)" if ci == 0 else " (deg)")
    ax.set_xlabel(label + unit)
    ax.set_ylabel("fraction of runs")
    mag = df[df["level"] == lv][["level_translation", "level_rotation_deg"]].drop_duplicates()
    what = (f"{mag.iloc[0, 0]:g} m / {mag.iloc[0, 1]:g} deg" if len(mag) == 1
            else "magnitudes per dataset (summary.md)")
    ax.set_title(f"level {lv}: {what}", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)


def _plot_error_cdf(df: Any, path: Path, levels: list[str], methods: list[str], styles: dict,
                    banner: str | None = None) -> None:
    """Error CDFs per level; with several dataset scales (different thresholds) errors are divided by
    the run's threshold so that the datasets can share one axis (success: below 1)."""
    plt = _plt()
    mixed = df.groupby("dataset")[["t_ok", "r_ok"]].first().drop_duplicates().shape[0] > 1
    fig, axes = plt.subplots(len(levels), 2, figsize=(13, 3.4 * len(levels)), squeeze=False, layout="constrained")
    for li, lv in enumerate(levels):
        for ci in (0, 1):
            _cdf_axis(axes[li, ci], df, lv, ci, methods, styles, mixed)
    _legend_outside(fig, styles)
    fig.suptitle(f"{df['study'].iloc[0]}: cumulative error distributions (dotted: success thresholds; "
                 "runs that raised never reach 1)")
    _save(fig, path, banner)
    plt.close(fig)


def _plot_success(df: Any, path: Path, success: Any, levels: list[str], methods: list[str], styles: dict,
                  banner: str | None = None) -> None:
    """Success rate per perturbation level: grouped bars, one per method, labelled with the value."""
    plt = _plt()
    n = max(len(methods), 1)
    fig, ax = plt.subplots(figsize=(max(8.0, 1.0 + 0.32 * n * len(levels)), 4.8), layout="constrained")
    x = np.arange(len(levels))
    width = 0.84 / n
    for k, m in enumerate(methods):
        st = styles[m]
        v = success.loc[m, levels].to_numpy(float)
        bars = ax.bar(x - 0.42 + (k + 0.5) * width, np.nan_to_num(v, nan=0.0), width * 0.92, color=st["color"],
                      hatch=st["hatch"], edgecolor="0.25", linewidth=0.4, label=st["label"])
        ax.bar_label(bars, labels=["–" if not np.isfinite(a) else f"{a:.0f}" for a in v], fontsize=7,
                     rotation=90, padding=1.5)
    ticks = []
    for lv in levels:
        mag = df[df["level"] == lv][["level_translation", "level_rotation_deg"]].drop_duplicates()
        ticks.append(f"{lv}\n" + "\n".join(f"{a:g} m, {b:g} deg" for a, b in mag.to_numpy()))
    ax.set_xticks(x, ticks, fontsize=8)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 112)  # room for the value labels above 100 %
    ax.set_yticks(np.arange(0, 101, 20))
    ax.grid(True, axis="y", alpha=0.3)
    ax.set_axisbelow(True)
    _legend_outside(fig, styles, "bar")
    fig.suptitle(f"{df['study'].iloc[0]}: success rate against the initial perturbation")
    _save(fig, path, banner)
    plt.close(fig)


def _plot_time(df: Any, path: Path, success: Any, stats: Any, methods: list[str], styles: dict,
               banner: str | None = None) -> None:
    """Median time per run against the median translation error and against the success rate."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5), layout="constrained")
    drawn = False
    for m in methods:
        s, st = stats.loc[m], styles[m]
        if not (np.isfinite(s["median_ms"]) and s["median_ms"] > 0 and np.isfinite(s["t_err_q50"])):
            continue
        drawn = True
        kw = {"color": st["color"], "marker": st["marker"], "s": 45, "alpha": 0.85, "label": st["label"],
              "facecolors": "none" if st["baseline"] else st["color"], "edgecolors": st["color"], "linewidths": 1.2}
        axes[0].scatter(s["median_ms"], max(s["t_err_q50"], 1e-6), **kw)
        axes[1].scatter(s["median_ms"], success.loc[m, "all"], **kw)
    if drawn:
        axes[0].set_xscale("log")
        axes[0].set_yscale("log")
        axes[1].set_xscale("log")
    axes[0].set_xlabel("median time per run (ms)")
    axes[0].set_ylabel("median translation error (m)")
    axes[1].set_xlabel("median time per run (ms)")
    axes[1].set_ylabel("success rate, all levels (%)")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    _legend_outside(fig, styles, "marker")
    fig.suptitle(f"{df['study'].iloc[0]}: time against accuracy (hollow markers: baselines)")
    _save(fig, path, banner)
    plt.close(fig)


def _plots(df: Any, out: Path, banner: str | None = None) -> list[str]:
    levels, methods = _level_order(df), _method_order(df)
    kinds = df.groupby("method", sort=False)["method_kind"].first()
    styles = method_styles(methods, [m for m in methods if kinds.get(m) == "baseline"])
    success, stats, _ = summary_tables(df)
    _plot_error_cdf(df, out / "error_cdf.png", levels, methods, styles, banner)
    _plot_success(df, out / "success_vs_perturbation.png", success, levels, methods, styles, banner)
    _plot_time(df, out / "time_vs_accuracy.png", success, stats, methods, styles, banner)
    return ["error_cdf.png", "success_vs_perturbation.png", "time_vs_accuracy.png"]


def write_tables(df: Any, out: Path, stem: str) -> None:
    """``<stem>.csv`` and ``<stem>.parquet``, each written whole or not at all."""
    import io

    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / f"{stem}.csv", df.to_csv(index=False))
    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    write_atomic(out / f"{stem}.parquet", buf.getvalue())


def _limit_of(df: Any, limit: int | None) -> int | None:
    """The run's ``--limit``: the argument, else ``df.attrs["limit"]`` when the runner recorded it."""
    if limit is None:
        limit = getattr(df, "attrs", {}).get("limit")
    return None if limit is None else int(limit)


def _banner_lines(banner: str | None, what: str) -> list[str]:
    return [] if banner is None else [f"**{banner}** ({what}).", ""]


def write_report(df: Any, study: Any, out: str | Path, *, limit: int | None = None) -> Path:
    """Write the report of a pairs study into ``out`` (tables, ``summary.md``, ``plots/``).

    Parameters
    ----------
    df : pandas.DataFrame
        The study's table (``run_study``).
    study : Study
        The parsed study (levels, thresholds, description).
    out : path
        Output folder.
    limit : int, optional
        The ``--limit`` the study ran with (default ``df.attrs["limit"]`` when present): a reduced
        run is marked as such at the top of ``summary.md`` and in every figure's title.

    Returns
    -------
    Path
        The summary file.
    """
    out = Path(out)
    limit = _limit_of(df, limit)
    banner = reduced_banner(limit)
    top = _banner_lines(banner, f"at most {limit} pairs per dataset and {limit} initial guesses per level")
    write_tables(df, out, "runs")
    if df.empty:
        write_atomic(out / "summary.md", "\n".join([*top, f"# Study {study.name}", "", "No runs.", ""]))
        return out / "summary.md"
    success, stats, per_dataset = summary_tables(df)
    plots = _plots(df, out / "plots", banner)
    lines = [*top, f"# Study `{study.name}`", ""]
    if study.raw.get("description"):
        lines += [str(study.raw["description"]).strip(), ""]
    n_pairs = df.groupby("dataset")["pair"].nunique()
    lines += [
        f"{len(df)} runs: {df['method'].nunique()} methods x {int(n_pairs.sum())} pairs "
        f"({', '.join(f'{k}: {v}' for k, v in n_pairs.items())}) x {df['level'].nunique()} levels x "
        f"{df['sample'].nunique()} initial guesses per level (seed {study.seed}, {study.threads} thread(s) per run).",
        "",
        "Perturbation levels (Pomerleau et al. 2013: fixed magnitudes, random directions, applied to the "
        "nominal pose) and success thresholds, per dataset:",
        "",
        "| dataset | level | translation (m) | rotation (deg) | t_ok (m) | r_ok (deg) |",
        "|---|---|---:|---:|---:|---:|",
    ]
    lv = df.groupby(["dataset", "level"], sort=False)[["level_translation", "level_rotation_deg", "t_ok", "r_ok"]]
    for (ds, name), r in lv.first().iterrows():
        lines.append(f"| {ds} | {name} | {r['level_translation']:g} | {r['level_rotation_deg']:g} | "
                     f"{r['t_ok']:g} | {r['r_ok']:g} |")
    lines += ["", "## Success rate per perturbation level", "",
              "Success: translation error < t_ok and rotation error < r_ok; a run that raised is a failure.", "",
              _md_table(success, "method", pct=True), "",
              "## Errors, time and iterations (all levels)", "",
              "Quantiles over all runs of the method (`fail`: the quantile falls on runs that raised); "
              "iterations `–` where the library does not report them. Quality gates (our diagnostics at the final "
              "pose of every method, with the dataset's `diagnostics` configuration): `gate pass` is the share of "
              "runs that ran whose pose passes them, `accepts failures` the share of unsuccessful runs that pass "
              "(false accepts), `rejects successes` the share of successful runs that fail them.", ""]
    st = stats.copy()
    st.columns = [c.replace("t_err_q", "t q").replace("r_err_q", "r q").replace("_pct", " %").replace("_", " ")
                  for c in st.columns]
    lines += [_md_table(st, "method"), "", "(t: translation error in m, r: rotation error in degrees.)", "",
              "## Success rate per dataset", "", _md_table(per_dataset, "method", pct=True), ""]
    errs = df[df["status"] != "ok"]
    if not errs.empty:
        lines += ["## Runs that raised", "", "| method | dataset | runs | first message |", "|---|---|---:|---|"]
        for (m, ds), g in errs.groupby(["method", "dataset"], sort=False):
            msg = str(g["error"].iloc[0]).replace("|", "/")[:160]
            lines.append(f"| {m} | {ds} | {len(g)} | {msg} |")
        lines.append("")
    if "check_tight_fitness" in df and df["check_tight_fitness"].notna().any():
        from .verdicts import verdict_markdown, write_roc_plot

        lines += verdict_markdown(df)
        def save(fig: Any, path: Path) -> None:
            _save(fig, path, banner)

        if write_roc_plot(df, out / "plots" / "verification_roc.png", _plt(), save):
            plots.append("verification_roc.png")
    lines += ["## Plots", ""] + [f"![{p}](plots/{p})" for p in plots] + [""]
    write_atomic(out / "summary.md", "\n".join(lines))
    return out / "summary.md"


# ----------------------------------------------------------------------------- sequences
def trajectory_plot(name: str, reference: np.ndarray, estimates: dict[str, np.ndarray], path: Path,
                    ref_label: str = "reference", *, banner: str | None = None) -> None:
    """Top-down (x, y) trajectories: ``reference`` and each aligned estimate, (N, 3) positions each (m).

    The reference is a thick black line; each estimate has its own colour, line style and marker
    (``method_styles``), thin and slightly transparent so that overlapping ones stay visible, with
    the legend outside the axes. ``banner`` (a reduced run) heads the title.
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 6.5), layout="constrained")
    ax.plot(reference[:, 0], reference[:, 1], color="black", lw=2.2, alpha=0.8, label=ref_label)
    styles = method_styles(list(estimates))
    for k, (m, xyz) in enumerate(estimates.items()):
        every = max(1, len(xyz) // 12)  # a dozen markers per line, staggered between methods
        ax.plot(xyz[:, 0], xyz[:, 1], label=m, markevery=((k * every) // max(len(estimates), 1), every),
                **_line_kw(styles[m]))
    ax.plot(reference[0, 0], reference[0, 1], "ko", ms=6)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    fig.legend(loc="outside right center", fontsize=8, frameon=False)
    fig.suptitle(f"{name}: trajectories, top-down (estimates SE(3)-aligned to the reference; dot: start)")
    _save(fig, path, banner)
    plt.close(fig)


def _ate_note(r: Any) -> str:
    """``"; ATE not computable: <why>"`` for a run whose ATE is NaN for a reason (a straight line)."""
    note = r.get("ate_note")
    return f"; ATE not computable: {str(note).replace('|', '/')}" if isinstance(note, str) and note else ""


def write_sequence_report(df: Any, study: Any, out: str | Path, trajectories: dict, *,
                          limit: int | None = None) -> Path:
    """Write the report of a sequence study: tables, ``summary.md`` and top-down trajectory plots.

    Parameters
    ----------
    df : pandas.DataFrame
        One row per (sequence, method).
    study : Study
        The parsed study.
    out : path
        Output folder.
    trajectories : dict
        ``{sequence: (reference_xyz, reference_label, {method: aligned_xyz})}`` for the plots. A
        sequence's plot is ``plots/trajectory_<safe_name(sequence)>.png``.
    limit : int, optional
        The ``--limit`` (frames per sequence) the study ran with (default ``df.attrs["limit"]`` when
        present): a reduced run is marked at the top of ``summary.md`` and in every figure's title.

    Returns
    -------
    Path
        The summary file.
    """
    out = Path(out)
    limit = _limit_of(df, limit)
    banner = reduced_banner(limit)
    write_tables(df, out, "sequences")
    plots: list[str] = []
    used: set[str] = set()
    for name, (ref, label, est) in trajectories.items():
        fn = _unique_file(f"trajectory_{safe_name(name)}", ".png", used)
        trajectory_plot(name, ref, est, out / "plots" / fn, label, banner=banner)
        plots.append(fn)
    lines = [*_banner_lines(banner, f"at most {limit} frames per sequence"), f"# Sequence study `{study.name}`", ""]
    if study.raw.get("description"):
        lines += [str(study.raw["description"]).strip(), ""]
    lines += [
        "Scan-to-scan odometry for our methods (and scan-to-scan baselines); KISS-ICP runs its full pipeline "
        "(`KissICP.register_frame`, local map, adaptive threshold, constant-velocity prediction). ATE: "
        "translation RMSE after SE(3) Umeyama alignment (`evo`, no scale); RPE: mean translation / rotation "
        "error over all pose pairs `rpe_delta_m` metres apart along the reference (`evo`, all pairs), and the "
        "translation part as a percentage of that distance. fps: frames over the wall time of the "
        "registration loop (loading excluded).",
        "",
        "| sequence | method | frames | fps | ATE rmse (m) | ATE max (m) | RPE delta (m) | RPE t (m) | drift (%) | "
        "RPE r (deg) | relations t / r | failed frames | reference | status |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---|---|",
    ]
    for _, r in df.iterrows():
        rel = "–"
        if r.get("n_relations", 0) and r.get("n_relations", 0) > 0:
            rel = f"{_fmt(r['rel_t_err_mean'])} m / {_fmt(r['rel_r_err_mean'])} deg ({int(r['n_relations'])})"
        lines.append(
            f"| {r['sequence']} | {r['method']} | {_fmt(r.get('frames'))} | {_fmt(r.get('fps'), 4)} | "
            f"{_fmt(r.get('ate_rmse'))} | {_fmt(r.get('ate_max'))} | {_fmt(r.get('rpe_delta_m'))} | "
            f"{_fmt(r.get('rpe_trans_mean'))} | {_fmt(r.get('rpe_trans_pct'))} | {_fmt(r.get('rpe_rot_deg_mean'))} | "
            f"{rel} | {_fmt(r.get('n_failed'))} | {r.get('reference', '')} | {r['status']}"
            f"{(': ' + str(r['error']).replace('|', '/')[:120]) if r['status'] != 'ok' else ''}"
            f"{_ate_note(r)} |"
        )
    lines += ["", "`relations`: the mean error of the Kümmerle et al. (2009) reference relations whose two scans are "
              "in the sequence (the relative pose of the trajectory between them), where the sequence has them.", ""]
    lines += ["## Plots", ""] + [f"![{p}](plots/{p})" for p in plots] + [""]
    write_atomic(out / "summary.md", "\n".join(lines))
    return out / "summary.md"
