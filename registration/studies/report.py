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

from pathlib import Path

import numpy as np

from ..io import write_atomic

__all__ = ["summary_tables", "write_report", "write_sequence_report", "QUANTILES"]

QUANTILES = (0.5, 0.75, 0.95)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _errors_inf(g, col: str) -> np.ndarray:
    v = g[col].to_numpy(dtype=float, na_value=np.nan)
    return np.where(np.isfinite(v), v, np.inf)


def _level_order(df) -> list[str]:
    lv = df.groupby("level")[["level_translation", "level_rotation_deg"]].max()
    return list(lv.sort_values(["level_translation", "level_rotation_deg"]).index)


def _method_order(df) -> list[str]:
    seen = []
    for m in df["method"]:
        if m not in seen:
            seen.append(m)
    return seen


def summary_tables(df):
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


def _fmt(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "–"
    if isinstance(v, (float, np.floating)):
        if np.isinf(v):
            return "fail"
        return f"{v:.{digits}g}"
    return str(v)


def _md_table(frame, index_name: str, digits: int = 3, pct: bool = False) -> str:
    cols = list(frame.columns)
    lines = ["| " + " | ".join([index_name, *map(str, cols)]) + " |",
             "|" + "---|" + "---:|" * len(cols)]
    for idx, r in frame.iterrows():
        cells = [(f"{r[c]:.0f} %" if pct and np.isfinite(r[c]) else _fmt(r[c], digits)) for c in cols]
        lines.append("| " + " | ".join([str(idx), *cells]) + " |")
    return "\n".join(lines)


def _save(fig, path: Path) -> None:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    write_atomic(path, buf.getvalue())


def _colors(n: int):
    plt = _plt()
    cmap = plt.get_cmap("tab20" if n > 10 else "tab10")
    return [cmap(i % cmap.N) for i in range(n)]


def _cdf_axis(ax, df, lv: str, ci: int, methods: list[str], colors: dict, styles: dict, mixed: bool) -> None:
    """One panel of the error CDFs: level ``lv``, translation (``ci=0``) or rotation (``ci=1``)."""
    col, label, thr = (("t_err", "translation error", "t_ok"), ("r_err_deg", "rotation error", "r_ok"))[ci]
    drawn = False
    for m in methods:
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
            ax.step(np.maximum(v[fin], 1e-6), y[fin], where="post", color=colors[m], ls=styles[m], label=m)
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


def _plot_error_cdf(df, path: Path, levels: list[str], methods: list[str], colors: dict, styles: dict) -> None:
    """Error CDFs per level; with several dataset scales (different thresholds) errors are divided by
    the run's threshold so that the datasets can share one axis (success: below 1)."""
    plt = _plt()
    mixed = df.groupby("dataset")[["t_ok", "r_ok"]].first().drop_duplicates().shape[0] > 1
    fig, axes = plt.subplots(len(levels), 2, figsize=(12, 3.4 * len(levels)), squeeze=False, layout="constrained")
    for li, lv in enumerate(levels):
        for ci in (0, 1):
            _cdf_axis(axes[li, ci], df, lv, ci, methods, colors, styles, mixed)
    axes[0, 1].legend(fontsize=7, loc="lower right", ncol=2)
    fig.suptitle(f"{df['study'].iloc[0]}: cumulative error distributions (dotted: success thresholds; "
                 "runs that raised never reach 1)")
    _save(fig, path)
    plt.close(fig)


def _plot_success(df, path: Path, success, levels: list[str], methods: list[str], colors: dict,
                  styles: dict) -> None:
    """Success rate against the perturbation level, one line per method."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5), layout="constrained")
    x = np.arange(len(levels))
    for m in methods:
        ax.plot(x, success.loc[m, levels].to_numpy(float), marker="o", color=colors[m], ls=styles[m], label=m)
    ticks = []
    for lv in levels:
        mag = df[df["level"] == lv][["level_translation", "level_rotation_deg"]].drop_duplicates()
        ticks.append(f"{lv}\n" + "\n".join(f"{a:g} m, {b:g} deg" for a, b in mag.to_numpy()))
    ax.set_xticks(x, ticks, fontsize=8)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-2, 102)
    ax.set_title(f"{df['study'].iloc[0]}: success rate against the initial perturbation")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="lower left")
    _save(fig, path)
    plt.close(fig)


def _plot_time(df, path: Path, success, stats, methods: list[str], colors: dict, styles: dict) -> None:
    """Median time per run against the median translation error and against the success rate."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), layout="constrained")
    drawn = False
    for m in methods:
        s = stats.loc[m]
        if not (np.isfinite(s["median_ms"]) and s["median_ms"] > 0 and np.isfinite(s["t_err_q50"])):
            continue
        drawn = True
        marker = "s" if styles[m] == "--" else "o"
        axes[0].scatter(s["median_ms"], max(s["t_err_q50"], 1e-6), color=colors[m], marker=marker, label=m)
        axes[1].scatter(s["median_ms"], success.loc[m, "all"], color=colors[m], marker=marker, label=m)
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
    axes[1].legend(fontsize=7, ncol=2, loc="lower left")
    fig.suptitle(f"{df['study'].iloc[0]}: time against accuracy (squares: baselines)")
    _save(fig, path)
    plt.close(fig)


def _plots(df, out: Path) -> list[str]:
    levels, methods = _level_order(df), _method_order(df)
    colors = dict(zip(methods, _colors(len(methods)), strict=True))
    styles = {m: ("--" if df.loc[df["method"] == m, "method_kind"].iloc[0] == "baseline" else "-") for m in methods}
    success, stats, _ = summary_tables(df)
    _plot_error_cdf(df, out / "error_cdf.png", levels, methods, colors, styles)
    _plot_success(df, out / "success_vs_perturbation.png", success, levels, methods, colors, styles)
    _plot_time(df, out / "time_vs_accuracy.png", success, stats, methods, colors, styles)
    return ["error_cdf.png", "success_vs_perturbation.png", "time_vs_accuracy.png"]


def write_tables(df, out: Path, stem: str) -> None:
    """``<stem>.csv`` and ``<stem>.parquet``, each written whole or not at all."""
    import io

    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / f"{stem}.csv", df.to_csv(index=False))
    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    write_atomic(out / f"{stem}.parquet", buf.getvalue())


def write_report(df, study, out: str | Path) -> Path:
    """Write the report of a pairs study into ``out`` (tables, ``summary.md``, ``plots/``).

    Parameters
    ----------
    df : pandas.DataFrame
        The study's table (``run_study``).
    study : Study
        The parsed study (levels, thresholds, description).
    out : path
        Output folder.

    Returns
    -------
    Path
        The summary file.
    """
    out = Path(out)
    write_tables(df, out, "runs")
    if df.empty:
        write_atomic(out / "summary.md", f"# Study {study.name}\n\nNo runs.\n")
        return out / "summary.md"
    success, stats, per_dataset = summary_tables(df)
    plots = _plots(df, out / "plots")
    lines = [f"# Study `{study.name}`", ""]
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
        if write_roc_plot(df, out / "plots" / "verification_roc.png", _plt(), _save):
            plots.append("verification_roc.png")
    lines += ["## Plots", ""] + [f"![{p}](plots/{p})" for p in plots] + [""]
    write_atomic(out / "summary.md", "\n".join(lines))
    return out / "summary.md"


# ----------------------------------------------------------------------------- sequences
def trajectory_plot(name: str, reference: np.ndarray, estimates: dict[str, np.ndarray], path: Path,
                    ref_label: str = "reference") -> None:
    """Top-down (x, y) trajectories: ``reference`` and each aligned estimate, (N, 3) positions each."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.plot(reference[:, 0], reference[:, 1], color="black", lw=2.0, label=ref_label)
    for (m, xyz), c in zip(estimates.items(), _colors(max(len(estimates), 1)), strict=False):
        ax.plot(xyz[:, 0], xyz[:, 1], color=c, lw=1.2, label=m)
    ax.plot(reference[0, 0], reference[0, 1], "ko")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{name}: trajectories, top-down (estimates SE(3)-aligned to the reference)")
    _save(fig, path)
    plt.close(fig)


def write_sequence_report(df, study, out: str | Path, trajectories: dict) -> Path:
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
        ``{sequence: (reference_xyz, reference_label, {method: aligned_xyz})}`` for the plots.

    Returns
    -------
    Path
        The summary file.
    """
    out = Path(out)
    write_tables(df, out, "sequences")
    plots = []
    for name, (ref, label, est) in trajectories.items():
        fn = f"trajectory_{name}.png"
        trajectory_plot(name, ref, est, out / "plots" / fn, label)
        plots.append(fn)
    lines = [f"# Sequence study `{study.name}`", ""]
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
            f"{(': ' + str(r['error']).replace('|', '/')[:120]) if r['status'] != 'ok' else ''} |"
        )
    lines += ["", "`relations`: the mean error of the Kümmerle et al. (2009) reference relations whose two scans are "
              "in the sequence (the relative pose of the trajectory between them), where the sequence has them.", ""]
    lines += ["## Plots", ""] + [f"![{p}](plots/{p})" for p in plots] + [""]
    write_atomic(out / "summary.md", "\n".join(lines))
    return out / "summary.md"
