"""Static figures of a registration with matplotlib (Agg; no display needed).

``plot_result`` draws, into one PNG of an exact pixel size:

* when both clouds are given, the "before" and "after" views of the source on the target, in the
  target frame (2D: one panel each; 3D: a top-down x-y view and a side x-z view of each). The source
  points are coloured by their distance to the nearest target point (the residual, in metres; the
  scale is clipped at a few times the result's inlier RMSE), so that a correction that is small
  against the size of the scene (0.5 m on an 80 m LiDAR scan) still shows; a third column zooms on
  the region where that distance improved most, with the source before and after in plain colours;
* the convergence curve: cost per iteration (log scale when positive) and the inlier count on a
  second axis, pyramid-level changes as dotted lines, the stop reason marked at the last iteration.

Whatever cannot be drawn (no clouds, no per-iteration history) is said in the figure and returned
by ``plot_notes`` as one-line notes, for a command line to print::

    import json
    from registration.viz.plots import plot_notes, plot_result

    doc = json.load(open("result.json"))
    plot_result(doc, path="fig.png")                                      # convergence only
    for note in plot_notes(doc):                                          # ... and why
        print("note:", note)
    plot_result(result, source=src, target=tgt, init=T0, path="fig.png")  # with the residual views

pyplot is not used: the figure is a ``matplotlib.figure.Figure`` on an Agg canvas, so calling this
from an interactive session neither opens a window nor changes pyplot's backend.
"""

from __future__ import annotations

import os
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from matplotlib.ticker import MaxNLocator

__all__ = ["plot_notes", "plot_result", "result_summary", "residual_scale", "MAX_PLOT_POINTS"]

_SOURCE_C = "#f58c1e"
_SOURCE_BEFORE_C = "#c7a27c"
_TARGET_C = "#4682dc"
_TARGET_GREY = "0.72"
_RESIDUAL_CMAP = "turbo"
#: At most this many points of each cloud are drawn (a random subset, the same on every call): a
#: 130k-point LiDAR pair then plots in about a second, and more points would only overplot.
MAX_PLOT_POINTS = 20_000
#: The residual colour scale ends at this many times the inlier RMSE (capped at the correspondence
#: gate): well-aligned points spread over the low colours, anything beyond reads as "off".
_RMSE_FACTOR = 3.0

_NO_CLOUDS = "no --source/--target given: only the convergence curve is drawn (pass both clouds for the overlay)"


def _num(v: Any) -> float:
    """A JSON number (``"inf"``/``"nan"`` strings included) or None as float."""
    if v is None:
        return float("nan")
    return float(v)


def result_summary(result: Any) -> dict:
    """The fields a figure needs, from a ``Result`` or its ``to_dict()`` (JSON) form.

    Parameters
    ----------
    result : Result or dict
        A ``Result``, or ``Result.to_dict()`` as written by ``registration align --output`` (extra
        keys such as ``"config"`` are ignored here).

    Returns
    -------
    dict
        ``T`` ((d+1, d+1) array), ``dim``, ``history`` (list of dicts with ``level``, ``cost``,
        ``n_inliers``, ``step_translation``, ``step_rotation``, ``kernel_scale``), ``stop_reason``,
        ``converged``, ``iterations``, ``variant``, ``backend``, ``fitness``, ``inlier_rmse`` (m),
        ``condition_number``, ``quality_passed``, ``quality_reasons``, ``max_distance`` (the gate
        of the finest level in m: the scene report's ``max_correspondence_distance``, else the
        dictionary's ``"config"``'s when it is a number, else NaN).
    """
    max_distance = float("nan")
    if isinstance(result, dict):
        get = result.get
        history = [dict(h) for h in (get("history") or [])]
        q = get("quality") or {}
        passed, reasons = bool(q.get("passed", False)), list(q.get("reasons", []))
        scene = get("scene")
        settings = {s.get("name"): s.get("value") for s in scene.get("settings", [])} if isinstance(scene, dict) else {}
        cfg = get("config")
        gate = settings.get("max_correspondence_distance")  # the gate that ran (the config may say auto)
        if gate is None and isinstance(cfg, dict):
            gate = cfg.get("max_correspondence_distance")
        max_distance = _num(gate) if isinstance(gate, (int, float, str)) and gate != "auto" else float("nan")
    else:
        def get(name: str, default: Any = None) -> Any:
            return getattr(result, name, default)

        history = [dict(h.__dict__) for h in result.history]
        passed, reasons = bool(result.quality.passed), list(result.quality.reasons)
        setting = None if result.scene is None else result.scene.setting("max_correspondence_distance")
        if setting is not None and isinstance(setting.value, (int, float)):
            max_distance = float(setting.value)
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
        "max_distance": max_distance,
    }


def residual_scale(summary: dict) -> float | None:
    """Upper end of the residual colour scale (m), from a ``result_summary``.

    ``3 x inlier_rmse``, capped at the correspondence gate (``max_correspondence_distance``) when
    the result carries its configuration; the gate alone when the RMSE is not a positive number;
    None when neither is known (the caller then takes it from the data).
    """
    rmse, gate = summary["inlier_rmse"], summary["max_distance"]
    gate_ok = np.isfinite(gate) and gate > 0
    if np.isfinite(rmse) and rmse > 0:
        clip = _RMSE_FACTOR * rmse
        return float(min(clip, gate)) if gate_ok else float(clip)
    return float(gate) if gate_ok else None


def _finite_points(cloud: Any) -> np.ndarray | None:
    """(N, d) points of a Cloud or array that registration uses, None for None.

    Finite and not exactly at the origin: the points ``registration.preprocess.valid_mask`` keeps (a
    sensor's "no return" rows would otherwise pile up at the origin and dominate the zoom).
    """
    if cloud is None:
        return None
    pts = np.asarray(getattr(cloud, "points", cloud), dtype=float)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise ValueError(f"clouds must be (N, 2) or (N, 3) arrays or Clouds, got shape {pts.shape}")
    sq = np.einsum("ij,ij->i", pts, pts)  # NaN/inf when any coordinate is, 0 only at the origin
    return pts[np.isfinite(sq) & (sq > 0)]


def _subsample(pts: np.ndarray, n_max: int = MAX_PLOT_POINTS) -> np.ndarray:
    """At most ``n_max`` rows, a seeded random subset in the original order.

    Random rather than every k-th point: LiDAR clouds are stored ring by ring, and a fixed stride
    aliases with the ring length (whole columns vanish).
    """
    if len(pts) <= n_max:
        return pts
    idx = np.sort(np.random.default_rng(0).choice(len(pts), n_max, replace=False))
    return pts[idx]


def _transform(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    d = T.shape[0] - 1
    return p @ T[:d, :d].T + T[:d, d]


def plot_notes(result: Any, source: Any = None, target: Any = None) -> list[str]:
    """What ``plot_result`` cannot draw for these inputs, and how to get it, one line each.

    Parameters
    ----------
    result : Result or dict
        As for ``plot_result``.
    source, target : Cloud or (N, d) array, optional
        As for ``plot_result``.

    Returns
    -------
    list of str
        Empty when everything is drawn as described. Otherwise, in this order: a missing cloud (only
        the convergence curve is drawn), a missing per-iteration history (no convergence curve),
        clouds drawn subsampled, a residual colour scale taken from the data. The same lines are
        written in the figure; a command line prints them (``note: ...``).

    Raises
    ------
    ValueError
        As ``plot_result`` does for malformed inputs (pose or cloud shapes).
    """
    s = result_summary(result)
    src, tgt = _finite_points(source), _finite_points(target)
    notes = []
    if src is None and tgt is None:
        notes.append(_NO_CLOUDS)
    elif src is None or tgt is None:
        missing, given = ("--source", "--target") if src is None else ("--target", "--source")
        notes.append(f"no {missing} given (only {given}): only the convergence curve is drawn "
                     f"(pass both clouds for the overlay)")
    else:
        empty = [name for name, p in (("source", src), ("target", tgt)) if len(p) == 0]
        if empty:
            notes.append(f"the {' and the '.join(empty)} {'has' if len(empty) == 1 else 'have'} no finite point "
                         f"off the origin: only the convergence curve is drawn")
            src = tgt = None
    if not s["history"]:
        notes.append(f"the result has no per-iteration history (backend {s['backend'] or '?'}): no convergence "
                     f"curve is drawn (the native backend records one)")
    if src is not None and tgt is not None:
        d = s["dim"]
        if src.shape[1] != d or tgt.shape[1] != d:
            raise ValueError(f"the result is {d}D but the clouds are {src.shape[1]}D / {tgt.shape[1]}D")
        big = [f"{name} {min(len(p), MAX_PLOT_POINTS):,} of {len(p):,}"
               for name, p in (("source", src), ("target", tgt)) if len(p) > MAX_PLOT_POINTS]
        if big:
            notes.append(f"clouds drawn subsampled ({', '.join(big)} points, a random subset); the residual "
                         f"colours are distances to the full target")
        if residual_scale(s) is None:
            notes.append("the result has no inlier RMSE and no config: the residual colour scale ends at the "
                         "95th percentile of the after-residuals")
    return notes


# ----------------------------------------------------------------------------- panels
def _scatter(ax: Axes, x: np.ndarray, y: np.ndarray, **kw: Any) -> Any:
    """``ax.scatter`` without edges, left out of the layout computation.

    The points lie inside the axes anyway; measuring tens of thousands of markers for the
    constrained layout took longer than drawing them.
    """
    sc = ax.scatter(x, y, linewidths=0, **kw)
    sc.set_in_layout(False)
    return sc


def _equal(ax: Axes) -> None:
    # adjustable="datalim": the panel keeps its grid cell and the limits grow, instead of the box
    # shrinking into a thin strip around a long, narrow scan
    ax.set_aspect("equal", adjustable="datalim")


def _residual_panel(ax: Axes, src: np.ndarray, dist: np.ndarray, tgt: np.ndarray, axes: tuple[int, int], title: str,
                    marker: float, clip: float, equal: bool) -> Any:
    """Target in grey, source coloured by its distance to the nearest target point; the scatter."""
    i, j = axes
    _scatter(ax, tgt[:, i], tgt[:, j], s=marker, c=_TARGET_GREY)
    order = np.argsort(dist, kind="stable")  # the worst points on top
    sc = _scatter(ax, src[order, i], src[order, j], s=marker * 1.6, c=dist[order], cmap=_RESIDUAL_CMAP, vmin=0.0,
                  vmax=clip)
    names = "xyz"
    ax.set_xlabel(f"{names[i]} (m)")
    ax.set_ylabel(f"{names[j]} (m)")
    ax.set_title(title, fontsize=10)
    if equal:
        _equal(ax)
    ax.grid(True, lw=0.3, alpha=0.5)
    return sc


def _zoom_window(after: np.ndarray, gain: np.ndarray, axes: tuple[int, int], side: float) -> np.ndarray:
    """Centre of the ``side`` x ``side`` square (in the ``axes`` projection) where the residual dropped most.

    ``gain`` is before-residual minus after-residual per drawn source point (m): the square whose
    points sum the largest positive gain. Without any gain (the result is the initial guess), the
    densest square.
    """
    p = after[:, list(axes)]
    cell = np.floor((p - p.min(axis=0)) / side).astype(np.int64)
    key = cell[:, 0] * (int(cell[:, 1].max()) + 1) + cell[:, 1]
    weight = np.clip(gain, 0.0, None)
    if not np.any(weight > 0):
        weight = np.ones(len(p))
    score = np.bincount(key, weights=weight)
    best = key == int(np.argmax(score))
    return np.average(p[best], axis=0, weights=weight[best] + 1e-12)


def _zoom_panel(ax: Axes, before: np.ndarray, after: np.ndarray, tgt: np.ndarray, axes: tuple[int, int],
                bounds: dict[int, tuple[float, float]], title: str, equal: bool) -> None:
    """Target, source before and after, the points within ``bounds`` drawn on ``axes``.

    The points come from the full clouds (at most ``MAX_PLOT_POINTS`` of each inside the window),
    so the close-up has the detail the subsampled overviews lack.

    ``bounds`` maps a coordinate index to its (low, high) range in m; the drawn axes' ranges are the
    panel's limits, the others only select points (the top-down zoom's y range for its side view).
    """
    i, j = axes
    # the drawn axes select a margin too: with an equal aspect the limits grow to fill the panel
    grow = 0.75 if equal else 0.0
    sel = {k: (lo, hi) if k not in axes else (lo - grow * (hi - lo), hi + grow * (hi - lo))
           for k, (lo, hi) in bounds.items()}

    def inside(p: np.ndarray) -> np.ndarray:
        keep = np.ones(len(p), dtype=bool)
        for k, (lo, hi) in sel.items():
            keep &= (p[:, k] >= lo) & (p[:, k] <= hi)
        return _subsample(p[keep])

    t, b, a = inside(tgt), inside(before), inside(after)
    m = max(0.8, min(9.0, 2e4 / max(len(t) + len(a), 1)))
    _scatter(ax, b[:, i], b[:, j], s=m, c=_SOURCE_BEFORE_C, alpha=0.6, label="source before")
    _scatter(ax, a[:, i], a[:, j], s=m, c=_SOURCE_C, label="source after")
    # the target last and a little smaller: where "after" is right it sits inside the target's trace
    _scatter(ax, t[:, i], t[:, j], s=0.6 * m, c=_TARGET_C, label="target")
    # auto=None keeps autoscaling on, so that the equal aspect may widen either range to the panel
    ax.set_xlim(*bounds[i], auto=None if equal else False)
    ax.set_ylim(*bounds[j], auto=None if equal else False)
    if equal:
        _equal(ax)
    names = "xyz"
    ax.set_xlabel(f"{names[i]} (m)")
    ax.set_ylabel(f"{names[j]} (m)")
    ax.set_title(title, fontsize=10)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="upper right", fontsize=7, markerscale=max(1.0, 5.0 / np.sqrt(m)), framealpha=0.8)


def _mark_window(ax: Axes, box: tuple[float, float, float, float]) -> None:
    x0, x1, y0, y1 = box
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="black", lw=1.2, ls="--", zorder=5))


def _cost_label(variant: str) -> str:
    if "gicp" in variant.lower():  # Mahalanobis residuals: no unit
        return "cost: mean sq. Mahalanobis (unitless)"
    return "cost: weighted MSE (m²)"


def _convergence(ax: Axes, s: dict) -> None:
    hist = s["history"]
    ax.set_xlabel("iteration")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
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
    fin = cost[np.isfinite(cost)]
    if fin.size and np.all(fin > 0) and fin.max() > 5.0 * fin.min():  # log only when it spans a range
        ax.set_yscale("log")
    ax.set_ylabel(_cost_label(s["variant"]), color="#c0392b", fontsize=9)
    ax2 = ax.twinx()
    ax2.plot(it, inl, "-s", ms=3, color="#2471a3", label="inliers")
    ax2.set_ylabel("inliers (correspondences)", color="#2471a3", fontsize=9)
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
    # above the axes, left: never on the curves, clear of the level labels inside the top edge
    ax.legend(h1 + h2, l1 + l2, loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=8, ncol=2, frameon=False,
              borderaxespad=0.1)


def _note_panel(ax: Axes, notes: list[str], width_chars: int) -> None:
    ax.set_axis_off()
    text = "\n".join(textwrap.fill("note: " + n, width_chars, break_on_hyphens=False) for n in notes)
    ax.text(0.5, 0.5, text, ha="center", va="center", fontsize=10, color="#7b241c", transform=ax.transAxes,
            bbox=dict(boxstyle="round,pad=0.6", fc="#fdf2e9", ec="#e59866"))


def _title(s: dict, d: int, width_chars: int) -> str:
    if s["quality_passed"]:
        verdict = "PASS"
    else:
        reasons = s["quality_reasons"]
        verdict = "FAIL: " + (reasons[0] if reasons else "?") + (f" (+{len(reasons) - 1} more)" if len(reasons) > 1
                                                                 else "")
    text = (f"{s['variant'] or 'registration'} ({d}D): {s['stop_reason']}, {s['iterations']} iterations, "
            f"fitness {s['fitness']:.3f}, inlier RMSE {s['inlier_rmse']:.4g} m, quality {verdict}")
    lines = textwrap.wrap(text, width_chars)
    if len(lines) > 2:  # two lines at most: the reasons are in the JSON and the CLI's summary
        lines = [lines[0], textwrap.shorten(" ".join(lines[1:]), width_chars, placeholder=" …")]
    return "\n".join(lines)


def _views(fig: Figure, s: dict, full_src: np.ndarray, full_tgt: np.ndarray, T0: np.ndarray, what: str,
           notes: list[str], chars: int) -> None:
    """The residual views, the zoom, the convergence curve and the notes, on a constrained-layout ``fig``."""
    from scipy.spatial import cKDTree

    d = s["dim"]
    src, tgt = _subsample(full_src), _subsample(full_tgt)
    marker = max(0.3, min(6.0, 6000.0 / max(len(src) + len(tgt), 1)))
    before, after = _transform(T0, src), _transform(s["T"], src)
    tree = cKDTree(full_tgt)
    d_before, d_after = tree.query(before)[0], tree.query(after)[0]
    clip = residual_scale(s)
    if clip is None:
        clip = float(np.percentile(d_after, 95)) or 1.0
    # zoom window: an eighth of the scene, but at least ten colour-scale widths so that a correction
    # of the size of the residuals is a visible fraction of it
    lo, hi = np.percentile(full_tgt[:, :2], [2, 98], axis=0)
    side = max(float(np.max(hi - lo)) / 8.0, 10.0 * clip)
    cx, cy = _zoom_window(after, d_before - d_after, (0, 1), side)
    box = {0: (cx - side / 2, cx + side / 2), 1: (cy - side / 2, cy + side / 2)}
    b_full, a_full = _transform(T0, full_src), _transform(s["T"], full_src)
    n_rows = 2 if d == 2 else 3
    ratios = [3.0, 1.4] if d == 2 else [3.0, 1.6, 1.6]
    if notes:
        ratios.append(0.12 * len(notes) + 0.1)
    gs = fig.add_gridspec(len(ratios), 3, height_ratios=ratios)
    top = [fig.add_subplot(gs[0, k]) for k in range(3)]
    view = "" if d == 2 else ", top-down"
    sc = _residual_panel(top[0], before, d_before, tgt, (0, 1), f"before ({what}){view}", marker, clip, True)
    _residual_panel(top[1], after, d_after, tgt, (0, 1), f"after (T_target_source){view}", marker, clip, True)
    _zoom_panel(top[2], b_full, a_full, full_tgt, (0, 1), box, f"zoom on the dashed square{view}", True)
    for ax in top[:2]:
        _mark_window(ax, box[0] + box[1])
    bars = top[:2]
    if d == 3:
        side_axes = [fig.add_subplot(gs[1, k]) for k in range(3)]
        _residual_panel(side_axes[0], before, d_before, tgt, (0, 2), f"before ({what}), side (z stretched)", marker,
                        clip, False)
        _residual_panel(side_axes[1], after, d_after, tgt, (0, 2), "after, side (z stretched)", marker, clip, False)
        zlo, zhi = np.percentile(full_tgt[:, 2], [0.5, 99.5])
        pad = 0.05 * max(float(zhi - zlo), 1e-3)
        _zoom_panel(side_axes[2], b_full, a_full, full_tgt, (0, 2), {**box, 2: (zlo - pad, zhi + pad)},
                    "zoom, side (the square's points)", False)
        bars += side_axes[:2]
    cb = fig.colorbar(sc, ax=bars, extend="max", shrink=0.7, aspect=35, pad=0.01)
    cb.set_label(f"distance to nearest target point (m; clipped at {clip:.3g} m)", fontsize=9)
    _convergence(fig.add_subplot(gs[n_rows - 1, :]), s)
    if notes:
        ax = fig.add_subplot(gs[n_rows, :])
        ax.set_axis_off()
        ax.text(0.0, 0.5, "\n".join(textwrap.shorten("note: " + n, int(chars * 1.4)) for n in notes), fontsize=8,
                color="#7b241c", ha="left", va="center", transform=ax.transAxes)


# ----------------------------------------------------------------------------- the figure
def plot_result(
    result: Any,
    source: Any = None,
    target: Any = None,
    path: str | os.PathLike = "fig.png",
    width: int = 1400,
    height: int = 900,
    *,
    init: np.ndarray | None = None,
    dpi: int = 100,
    title: str | None = None,
) -> Path:
    """Save a PNG of a registration: residual views and a zoom (when clouds are given) and convergence.

    Parameters
    ----------
    result : Result or dict
        A ``Result`` or the JSON dictionary of ``registration align --output`` (``Result.to_dict()``
        plus ``"config"``, whose ``max_correspondence_distance`` caps the residual colour scale).
    source, target : Cloud or (N, d) array, optional
        The clouds in their own frames (m). Both are needed for the before/after views; with one or
        none only the convergence curve is drawn, and the figure says so where the views would be
        (``plot_notes`` returns the same lines).
    path : str or Path
        Output PNG.
    width, height : int
        Size of the image in pixels (exactly).
    init : (d+1, d+1) array, optional
        The initial guess, for the "before" views; default the dictionary's ``"init"`` entry when it
        has one, else the identity.
    dpi : int
        Resolution used to lay out fonts (the pixel size does not depend on it).
    title : str, optional
        Figure title; default a summary (variant, stop reason, fitness, RMSE in m, quality).

    Returns
    -------
    Path
        ``path``. The notes on what is not drawn are ``plot_notes(result, source, target)``.

    Notes
    -----
    Each cloud is drawn as at most ``MAX_PLOT_POINTS`` random points; the residuals of the drawn
    source points are measured against the whole target (``scipy.spatial.cKDTree``), and the zoom
    panel draws the points inside its window from the full clouds (again at most ``MAX_PLOT_POINTS``).
    """
    s = result_summary(result)
    d = s["dim"]
    notes = plot_notes(result, source, target)
    full_src, full_tgt = _finite_points(source), _finite_points(target)
    both = full_src is not None and full_tgt is not None and len(full_src) > 0 and len(full_tgt) > 0
    if init is None and isinstance(result, dict) and result.get("init") is not None:
        init = result["init"]
    T0 = np.eye(d + 1) if init is None else np.asarray(init, dtype=float)
    if T0.shape != (d + 1, d + 1):
        raise ValueError(f"init must be {d + 1}x{d + 1}, got shape {T0.shape}")

    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    chars = max(40, int(width / (0.6 * 11 * dpi / 72)))  # characters of 11 pt text across the figure
    fig.suptitle(title if title is not None else _title(s, d, chars), fontsize=11)
    if not both:
        gs = fig.add_gridspec(2, 1, height_ratios=[1, 2])
        _note_panel(fig.add_subplot(gs[0, 0]), notes, int(chars * 0.9))
        _convergence(fig.add_subplot(gs[1, 0]), s)
    else:
        assert full_src is not None and full_tgt is not None
        _views(fig, s, full_src, full_tgt, T0, "identity" if init is None else "initial guess", notes, chars)
    out = Path(path)
    fig.savefig(out, dpi=dpi, format="png")
    return out
