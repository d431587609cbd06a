"""Static figures of a registration with matplotlib (Agg; no display needed).

``plot_result`` draws, into one PNG of an exact pixel size:

* when the clouds are given, the before / after overlay of source and target in the target frame
  (2D: one panel each; 3D: a top-down x-y view and a side x-z view of each);
* the convergence curve: cost per iteration (log scale when positive) and the inlier count on a
  second axis, pyramid-level changes as dotted lines, the stop reason marked at the last iteration.

It takes a ``Result`` or the dictionary ``registration align --output result.json`` writes
(``Result.to_dict()`` plus ``"config"``), so a figure can be made afterwards from the JSON alone::

    import json
    from registration.viz.plots import plot_result

    plot_result(json.load(open("result.json")), path="fig.png")                # convergence only
    plot_result(result, source=src, target=tgt, init=T0, path="fig.png")      # with the overlay

pyplot is not used: the figure is a ``matplotlib.figure.Figure`` on an Agg canvas, so calling this
from an interactive session neither opens a window nor changes pyplot's backend.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

__all__ = ["plot_result", "result_summary"]

_SOURCE_C = "#f58c1e"
_TARGET_C = "#4682dc"
_MAX_PLOT_POINTS = 30_000


def _num(v) -> float:
    """A JSON number (``"inf"``/``"nan"`` strings included) or None as float."""
    if v is None:
        return float("nan")
    return float(v)


def result_summary(result) -> dict:
    """The fields a figure needs, from a ``Result`` or its ``to_dict()`` (JSON) form.

    Parameters
    ----------
    result : Result or dict
        A ``Result``, or ``Result.to_dict()`` as written by ``registration align --output`` (extra
        keys such as ``"config"`` are ignored).

    Returns
    -------
    dict
        ``T`` ((d+1, d+1) array), ``dim``, ``history`` (list of dicts with ``level``, ``cost``,
        ``n_inliers``, ``step_translation``, ``step_rotation``, ``kernel_scale``), ``stop_reason``,
        ``converged``, ``iterations``, ``variant``, ``backend``, ``fitness``, ``inlier_rmse``,
        ``condition_number``, ``quality_passed``, ``quality_reasons``.
    """
    if isinstance(result, dict):
        get = result.get
        history = [dict(h) for h in (get("history") or [])]
        q = get("quality") or {}
        passed, reasons = bool(q.get("passed", False)), list(q.get("reasons", []))
    else:
        def get(name, default=None):
            return getattr(result, name, default)

        history = [dict(h.__dict__) for h in result.history]
        passed, reasons = bool(result.quality.passed), list(result.quality.reasons)
    T = np.asarray(get("T_target_source"), dtype=float)
    if T.ndim != 2 or T.shape[0] != T.shape[1] or T.shape[0] not in (3, 4):
        raise ValueError(f"T_target_source must be a 3x3 or 4x4 matrix, got shape {T.shape}")
    return {
        "T": T,
        "dim": T.shape[0] - 1,
        "history": history,
        "stop_reason": str(get("stop_reason", "")),
        "converged": bool(get("converged", False)),
        "iterations": int(get("iterations", len(history))),
        "variant": str(get("variant", "")),
        "backend": str(get("backend", "")),
        "fitness": _num(get("fitness")),
        "inlier_rmse": _num(get("inlier_rmse")),
        "condition_number": _num(get("condition_number")),
        "quality_passed": passed,
        "quality_reasons": reasons,
    }


def _points(cloud) -> np.ndarray | None:
    if cloud is None:
        return None
    pts = np.asarray(getattr(cloud, "points", cloud), dtype=float)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise ValueError(f"clouds must be (N, 2) or (N, 3) arrays or Clouds, got shape {pts.shape}")
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    step = -(-len(pts) // _MAX_PLOT_POINTS) if len(pts) > _MAX_PLOT_POINTS else 1
    return pts[::step]


def _transform(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    d = T.shape[0] - 1
    return p @ T[:d, :d].T + T[:d, d]


def _overlay(ax, src: np.ndarray, tgt: np.ndarray, axes: tuple[int, int], title: str, marker: float,
             equal: bool = True) -> None:
    i, j = axes
    ax.scatter(tgt[:, i], tgt[:, j], s=marker, c=_TARGET_C, linewidths=0, label="target", rasterized=True)
    ax.scatter(src[:, i], src[:, j], s=marker, c=_SOURCE_C, linewidths=0, label="source", rasterized=True)
    names = "xyz"
    ax.set_xlabel(f"{names[i]} (m)")
    ax.set_ylabel(f"{names[j]} (m)")
    ax.set_title(title, fontsize=10)
    if equal:
        ax.set_aspect("equal", adjustable="box")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="upper right", fontsize=8, markerscale=4)


def _convergence(ax, s: dict) -> None:
    hist = s["history"]
    ax.set_xlabel("iteration")
    ax.grid(True, lw=0.3, alpha=0.5)
    if not hist:
        ax.text(0.5, 0.5, f"no per-iteration history (backend {s['backend'] or '?'}); stop: {s['stop_reason']}",
                ha="center", va="center", transform=ax.transAxes)
        ax.set_yticks([])
        return
    it = np.arange(len(hist))
    cost = np.array([_num(h.get("cost")) for h in hist])
    inl = np.array([_num(h.get("n_inliers")) for h in hist])
    lvl = np.array([int(h.get("level", 0)) for h in hist])
    ax.plot(it, cost, "-o", ms=3, color="#c0392b", label="cost")
    if np.all(cost[np.isfinite(cost)] > 0) and np.isfinite(cost).any():
        ax.set_yscale("log")
    ax.set_ylabel("cost (weighted MSE)", color="#c0392b")
    ax2 = ax.twinx()
    ax2.plot(it, inl, "-s", ms=3, color="#2471a3", label="inliers")
    ax2.set_ylabel("inliers", color="#2471a3")
    ax2.yaxis.set_major_locator(MaxNLocator(integer=True))
    for k in np.flatnonzero(np.diff(lvl)) + 1:
        ax.axvline(k - 0.5, color="0.4", ls=":", lw=1)
        ax.text(k - 0.5, 1.0, f" level {lvl[k]}", transform=ax.get_xaxis_transform(), va="top", fontsize=8)
    last = len(hist) - 1
    ok = s["converged"]
    ax.axvline(last, color="#1e8449" if ok else "#b9770e", ls="--", lw=1.2)
    y = cost[last] if np.isfinite(cost[last]) else np.nanmax(cost)
    ax.annotate(f"stop: {s['stop_reason']}\n({'converged' if ok else 'not converged'})", (last, y),
                xytext=(-8, 12), textcoords="offset points", ha="right", fontsize=9,
                color="#1e8449" if ok else "#b9770e",
                arrowprops=dict(arrowstyle="->", color="0.3", lw=0.8))
    ax.set_xlim(-0.5, max(last, 1) + 0.5)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper center", fontsize=8)


def plot_result(
    result,
    source=None,
    target=None,
    path: str | os.PathLike = "fig.png",
    width: int = 1400,
    height: int = 900,
    *,
    init: np.ndarray | None = None,
    dpi: int = 100,
    title: str | None = None,
) -> Path:
    """Save a PNG of a registration: before/after overlay (when clouds are given) and convergence.

    Parameters
    ----------
    result : Result or dict
        A ``Result`` or the JSON dictionary of ``registration align --output`` (``Result.to_dict()``
        plus ``"config"``).
    source, target : Cloud or (N, d) array, optional
        The clouds in their own frames. Both are needed for the overlay; without them only the
        convergence curve is drawn.
    path : str or Path
        Output PNG.
    width, height : int
        Size of the image in pixels (exactly).
    init : (d+1, d+1) array, optional
        The initial guess, for the "before" panel; default the dictionary's ``"init"`` entry when it
        has one, else the identity.
    dpi : int
        Resolution used to lay out fonts (the pixel size does not depend on it).
    title : str, optional
        Figure title; default a one-line summary (variant, stop reason, fitness, RMSE, quality).

    Returns
    -------
    Path
        ``path``.
    """
    s = result_summary(result)
    d = s["dim"]
    src, tgt = _points(source), _points(target)
    if (src is None) != (tgt is None):
        raise ValueError("give both source and target for the overlay, or neither")
    if src is not None and (src.shape[1] != d or tgt.shape[1] != d):
        raise ValueError(f"the result is {d}D but the clouds are {src.shape[1]}D / {tgt.shape[1]}D")
    if init is None and isinstance(result, dict) and result.get("init") is not None:
        init = result["init"]
    T0 = np.eye(d + 1) if init is None else np.asarray(init, dtype=float)
    if T0.shape != (d + 1, d + 1):
        raise ValueError(f"init must be {d + 1}x{d + 1}, got shape {T0.shape}")

    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    if title is None:
        verdict = "PASS" if s["quality_passed"] else "FAIL: " + "; ".join(s["quality_reasons"])
        title = (f"{s['variant'] or 'registration'} ({d}D): {s['stop_reason']}, {s['iterations']} iterations, "
                 f"fitness {s['fitness']:.3f}, RMSE {s['inlier_rmse']:.4g}, quality {verdict}")
    fig.suptitle(title, fontsize=11)
    if src is None:
        _convergence(fig.add_subplot(1, 1, 1), s)
    else:
        marker = max(0.2, min(4.0, 4000.0 / max(len(src) + len(tgt), 1)))
        before, after = _transform(T0, src), _transform(s["T"], src)
        what = "identity" if init is None else "initial guess"
        if d == 2:
            gs = fig.add_gridspec(2, 2, height_ratios=[3, 2])
            _overlay(fig.add_subplot(gs[0, 0]), before, tgt, (0, 1), f"before ({what})", marker)
            _overlay(fig.add_subplot(gs[0, 1]), after, tgt, (0, 1), "after (T_target_source)", marker)
        else:
            gs = fig.add_gridspec(3, 2, height_ratios=[3, 2, 2])
            _overlay(fig.add_subplot(gs[0, 0]), before, tgt, (0, 1), f"before ({what}), top-down", marker)
            _overlay(fig.add_subplot(gs[0, 1]), after, tgt, (0, 1), "after, top-down", marker)
            _overlay(fig.add_subplot(gs[1, 0]), before, tgt, (0, 2), f"before ({what}), side", marker, equal=False)
            _overlay(fig.add_subplot(gs[1, 1]), after, tgt, (0, 2), "after, side", marker, equal=False)
        _convergence(fig.add_subplot(gs[-1, :]), s)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    out = Path(path)
    fig.savefig(out, dpi=dpi, format="png")
    return out
