"""How well a verdict tells right registrations from wrong ones, on a study's labelled runs.

Every run of a pairs study knows its ground-truth error, so every verdict recorded in its row is a
binary classifier with labels: *right* (``success``: translation error < ``t_ok`` and rotation
error < ``r_ok``), *wrong* (the rest of the runs that ran) and *grossly wrong* (beyond three times
either threshold). Per dataset group (the dataset name up to its first ``.``: ``bunny.045-000``
and ``bunny.090-045`` are one object-scan group) and overall:

* **false accepts**: the share of wrong (grossly wrong) runs the verdict accepts;
* **false rejects**: the share of right runs it rejects.

The verdicts compared: ours (``quality_passed``: the gates and the verification signals), the
gates alone (``gates_passed``: what the verdict was before verification), Open3D's
``evaluate_registration`` fitness at the diagnostics' gate with the usual acceptance thresholds,
and KISS-ICP's, which has none (it accepts every result). Runs that raised are left out: they
give no pose to judge.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["VERDICTS", "labelled", "roc_points", "verdict_table", "write_roc_plot"]

#: (column or rule, label) of each verdict compared
VERDICTS = (
    ("quality_passed", "ours: gates + verification"),
    ("gates_passed", "ours: gates only (before verification)"),
    ("o3d_fitness>=0.3", "Open3D evaluate_registration: fitness >= 0.3"),
    ("o3d_fitness>=0.6", "Open3D evaluate_registration: fitness >= 0.6"),
    ("accept_all", "KISS-ICP: no verdict (accepts every result)"),
)

def _signal_columns() -> list[tuple[str, bool]]:
    """(column, accepted side: True when values >= threshold pass) of every cheap signal, and the gates' fitness."""
    from ..quality.verify import SIGNALS

    return [(f"check_{s.name}", s.higher_passes) for s in SIGNALS.entries() if not s.thorough] + [("fitness", True)]



def labelled(df):
    """The runs that ran, with ``group``, ``right``, ``wrong`` and ``gross`` columns."""
    d = df[df["status"] == "ok"].copy()
    d["group"] = d["dataset"].astype(str).str.split(".").str[0]
    d["right"] = d["success"].astype("boolean").fillna(False).astype(bool)
    d["wrong"] = ~d["right"]
    te = d["t_err"].to_numpy(float)
    re = d["r_err_deg"].to_numpy(float)
    d["gross"] = ~((te < 3.0 * d["t_ok"].to_numpy(float)) & (re < 3.0 * d["r_ok"].to_numpy(float)))
    return d


def _accepts(d, rule: str) -> np.ndarray:
    if rule == "accept_all":
        return np.ones(len(d), dtype=bool)
    if rule.startswith("o3d_fitness>="):
        return (d["o3d_fitness"].to_numpy(float) >= float(rule.split(">=")[1]))
    return d[rule].astype("boolean").fillna(False).to_numpy(bool)


def _rates(acc: np.ndarray, right: np.ndarray, gross: np.ndarray) -> dict:
    wrong = ~right

    def pct(num, den) -> float:
        return float(100.0 * num / den) if den else float("nan")

    return {
        "runs": int(len(acc)), "right": int(right.sum()), "wrong": int(wrong.sum()), "gross": int(gross.sum()),
        "accepted right": int((acc & right).sum()), "rejected right": int((~acc & right).sum()),
        "accepted wrong": int((acc & wrong).sum()), "rejected wrong": int((~acc & wrong).sum()),
        "false accept %": pct((acc & wrong).sum(), wrong.sum()),
        "false accept gross %": pct((acc & gross).sum(), gross.sum()),
        "false reject %": pct((~acc & right).sum(), right.sum()),
    }


def verdict_table(df, ours_only: bool):
    """Confusion counts and rates per verdict, dataset group (and ``all``).

    Parameters
    ----------
    df : pandas.DataFrame
        A pairs study's table with the verification columns.
    ours_only : bool
        Only the runs of our methods (``method_kind == "ours"``); else every method's estimate.

    Returns
    -------
    pandas.DataFrame
        One row per (verdict, group).
    """
    import pandas as pd

    d = labelled(df)
    if ours_only:
        d = d[d["method_kind"] == "ours"]
    rows = []
    groups = [*dict.fromkeys(d["group"]), "all"]
    for rule, label in VERDICTS:
        if rule.startswith("o3d") and d["o3d_fitness"].isna().all():
            continue
        for g in groups:
            sub = d if g == "all" else d[d["group"] == g]
            if sub.empty:
                continue
            r = _rates(_accepts(sub, rule), sub["right"].to_numpy(bool), sub["gross"].to_numpy(bool))
            rows.append({"verdict": label, "group": g, **r})
    return pd.DataFrame(rows)


def roc_points(values: np.ndarray, right: np.ndarray, higher_accepts: bool) -> tuple[np.ndarray, np.ndarray]:
    """(false-accept rate, true-accept rate) over every threshold of one signal (NaN values: accepted)."""
    v = np.where(np.isfinite(values), values, np.inf if higher_accepts else -np.inf)
    thr = np.unique(v[np.isfinite(v)])
    if thr.size > 400:
        thr = np.quantile(thr, np.linspace(0.0, 1.0, 400))
    fa, ta = [], []
    n_wrong, n_right = max(int((~right).sum()), 1), max(int(right.sum()), 1)
    for t in thr:
        acc = v >= t if higher_accepts else v <= t
        fa.append((acc & ~right).sum() / n_wrong)
        ta.append((acc & right).sum() / n_right)
    order = np.lexsort((ta, fa))  # along the curve: from accepting nothing to accepting everything
    return np.r_[0.0, np.asarray(fa)[order], 1.0], np.r_[0.0, np.asarray(ta)[order], 1.0]


def write_roc_plot(df, path: Path, plt, save) -> bool:
    """ROC-style plot of each verification signal, one line per dataset group; False without signals.

    ``plt`` is matplotlib's pyplot, ``save(fig, path)`` writes the figure (the report's writer).
    """
    d = labelled(df)
    cols = [(c, hi) for c, hi in _signal_columns() if c in d and d[c].notna().any()]
    if not cols or d["right"].all() or not d["right"].any():
        return False
    fig, axes = plt.subplots(1, len(cols), figsize=(4.2 * len(cols), 4.0), squeeze=False)
    for ax, (c, hi) in zip(axes[0], cols, strict=True):
        for g in dict.fromkeys(d["group"]):
            sub = d[d["group"] == g]
            if sub["right"].all() or not sub["right"].any() or sub[c].isna().all():
                continue
            fa, ta = roc_points(sub[c].to_numpy(float), sub["right"].to_numpy(bool), hi)
            ax.plot(100 * fa, 100 * ta, label=g)
        ax.plot([0, 100], [0, 100], color="0.8", lw=0.8)
        ax.set_title(c.removeprefix("check_"))
        ax.set_xlabel("wrong runs accepted (%)")
        ax.set_ylabel("right runs accepted (%)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    save(fig, path)
    return True


def verdict_markdown(df) -> list[str]:
    """The summary's verdict section: confusion and rates for our methods and for every estimate."""
    lines = ["## Verdict: false accepts and false rejects", "",
             "Labels from ground truth: right (within t_ok / r_ok), wrong (the other runs that ran), grossly wrong "
             "(beyond 3 x t_ok or 3 x r_ok). `false accept %`: share of the wrong (grossly wrong) runs the verdict "
             "accepts; `false reject %`: share of the right runs it rejects. Groups: the dataset name up to its "
             "first `.`. Open3D's fitness is `evaluate_registration` at the diagnostics' distance gate.", ""]
    cols = ["runs", "right", "wrong", "gross", "false accept %", "false accept gross %", "false reject %"]
    for ours_only, title in ((True, "Runs of our methods"), (False, "Every method's estimate (ours and the peers')")):
        t = verdict_table(df, ours_only)
        if t.empty:
            continue
        lines += [f"### {title}", "", "| verdict | group | " + " | ".join(cols) + " |",
                  "|---|---|" + "---:|" * len(cols)]
        for _, r in t.iterrows():
            cells = [(f"{r[c]:.1f}" if isinstance(r[c], float) and np.isfinite(r[c]) else
                      ("–" if isinstance(r[c], float) else str(r[c]))) for c in cols]
            lines.append(f"| {r['verdict']} | {r['group']} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines
