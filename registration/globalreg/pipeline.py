"""Global alignment, then refinement and verification: hypotheses -> ICP from each -> the verified best.

``propose`` runs the configured global method on the cleaned clouds (``ICP.prepare``'s cleaning:
invalid points, crop, outliers) in their own frames and keeps the hypotheses inside the search
window. ``register_global`` refines the best ``global_alignment.hypotheses`` of them with the
configured variant and backend on one prepared pair (its pyramid is prepared once), ranks the
refined poses by their ``evidence`` (tight fitness minus the share in free space) and compares the
best with the best *distinct* alternative whose verification signals pass: when that one reaches
``global_alignment.ambiguity`` of the best's evidence, the scene has several equally good answers
(a square room, a corridor) and the verdict fails with that reason instead of picking one silently.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from .. import lie
from ..config.schema import GlobalOptions, ICPConfig
from ..icp.loop import ICP, PreparedPair
from ..scene.distances import Guess
from ..types import Cloud, GlobalCandidate, GlobalReport, QualityVerdict, RegistrationError, Result
from .base import GLOBAL_METHODS, GlobalAlignment, GlobalMethod, Hypothesis, SearchWindow

__all__ = ["SLIDE_PROBES_2D", "evidence", "method_for", "propose", "register_global"]

#: the 2D default of ``global_alignment.slide_probes`` (resolutions); 3D: none (see the schema)
SLIDE_PROBES_2D = 6.0


def method_for(opts: GlobalOptions, dim: int) -> GlobalMethod:
    """The configured global method (``auto``: ``correlative`` in 2D, ``tls`` in 3D), checked to run here."""
    name = opts.method if opts.method != "auto" else ("correlative" if dim == 2 else "tls")
    m = GLOBAL_METHODS.get(name)
    if dim not in m.dims:
        others = [e.name for e in GLOBAL_METHODS.entries() if dim in e.dims]
        raise RegistrationError(f"global method {name} is for {'/'.join(map(str, m.dims))}D data; this is {dim}D "
                                f"(choose one of {', '.join(others)})")
    why = m.missing()
    if why is not None:
        raise RegistrationError(f"global method {name} cannot run: {why}")
    return m


def _own_frame(cloud: Cloud, centroid: np.ndarray) -> Cloud:
    return cloud.with_(points=cloud.points + centroid)


def propose(pair: PreparedPair, window: SearchWindow, cfg: ICPConfig) -> GlobalAlignment:
    """The global method's hypotheses for a prepared pair, inside ``window``, best first.

    Parameters
    ----------
    pair : PreparedPair
        From ``ICP.prepare`` (cleaned, centred clouds and their centroids).
    window : SearchWindow
        Where to look, in the clouds' own frames.
    cfg : ICPConfig
        The registration's configuration (``global_alignment``: the method and its options).

    Returns
    -------
    GlobalAlignment
        Poses between the clouds' own frames.
    """
    dim = pair.source.dim
    m = method_for(cfg.global_alignment, dim)
    src = _own_frame(pair.source, pair.frame.source_centroid)
    tgt = _own_frame(pair.target, pair.frame.target_centroid)
    t0 = time.perf_counter()
    out = m.run(src, tgt, window, cfg)
    elapsed = time.perf_counter() - t0
    hyps = tuple(h for h in out.hypotheses if window.contains(h.T))
    details = dict(out.details)
    if len(hyps) < len(out.hypotheses):
        details["outside_window"] = len(out.hypotheses) - len(hyps)
    return GlobalAlignment(m.name, hyps, window, elapsed, details)


def _refinable(hyps: tuple[Hypothesis, ...], opts: GlobalOptions) -> int:
    """How many of the best hypotheses are refined: at most ``hypotheses``, and only those scoring
    at least ``min_relative_score`` of the best."""
    if not hyps:
        return 0
    floor = opts.min_relative_score * hyps[0].score
    n = sum(1 for h in hyps[:opts.hypotheses] if h.score >= floor)
    return max(n, 1)


def _signals_pass(res: Result) -> bool:
    """Converged and no verification signal failed (the gates aside): a credible alternative."""
    return bool(res.converged and all(c.passed is not False for c in res.verification))


def evidence(res: Result) -> float:
    """How well a refined hypothesis explains the data: the tight fitness (share of source points
    within one resolution of the target; the fitness when the verification is off) minus the share
    of source points in the target's observed free space (0 when not measured).

    Both are shares of the source points, so the difference ranks poses on one scale: a pose that
    lays more of the scan onto target points but puts others through walls (a turn in place onto
    parallel walls) ranks below the one that explains less but contradicts nothing.
    """
    c = res.check("tight_fitness")
    tight = float(c.value) if c is not None and np.isfinite(c.value) else float(res.fitness)
    f = res.check("free_space")
    free = float(f.value) if f is not None and np.isfinite(f.value) else 0.0
    return tight - free


def _distinct(a: np.ndarray, b: np.ndarray, metres: float, degrees: float) -> bool:
    dt, dr = lie.pose_error(a, b)
    return dt > metres or dr > degrees


def _second_pass(icp: ICP, pair: PreparedPair, source: Cloud, target: Cloud, window: SearchWindow,
                 found: GlobalAlignment, refined: list[Result]) -> tuple[GlobalAlignment, tuple[Hypothesis, ...],
                                                                   list[Result]]:
    """No refined hypothesis passed: propose again down to ``retry_relative_score`` of the best and
    refine the new, distinct ones too (a scan whose right pose the method scores well below a wrong
    one: a turn in place onto parallel walls)."""
    opts = icp.cfg.global_alignment
    wide = opts.model_copy(update={"min_relative_score": opts.retry_relative_score})
    more = propose(pair, window, icp.cfg.model_copy(update={"global_alignment": wide}))
    scale = float(found.details.get("resolution") or found.details.get("feature_voxel") or 0.0)
    kept = list(found.hypotheses[:len(refined)])
    new = [h for h in more.hypotheses
           if all(_distinct(h.T, o.T, opts.separation * scale, opts.separation_deg) for o in kept)]
    new = new[:_refinable(tuple(new), wide)] if new else []
    refined = refined + [icp.register_prepared(pair, source, target, h.T) for h in new]
    details = {**found.details, "second_pass": {"min_relative_score": wide.min_relative_score,
                                                "hypotheses": len(more.hypotheses), "refined": len(new)}}
    both = GlobalAlignment(found.method, tuple(kept + new), window, found.time_s + more.time_s, details)
    return both, both.hypotheses, refined


def _slide_probes(icp: ICP, pair: PreparedPair, source: Cloud, target: Cloud, best: Result) -> list[Result]:
    """The registration again from the best pose shifted both ways along its least constrained
    translation (the smallest eigenvector of the Hessian's translation block), by
    ``slide_probes`` resolutions (default ``SLIDE_PROBES_2D`` in 2D, none in 3D).

    A corridor that is not quite degenerate has several ICP minima along it, and the hypotheses
    need not land in more than one: a probe that settles elsewhere with almost the same evidence
    is a rival for the ambiguity test; one that comes back is not.
    """
    d = best.dim
    probe = icp.cfg.global_alignment.slide_probes
    distance = (SLIDE_PROBES_2D if d == 2 else 0.0) if probe is None else probe
    if distance <= 0 or not np.isfinite(best.resolution):
        return []
    _, vecs = np.linalg.eigh(best.hessian[:d, :d])
    step = distance * best.resolution * vecs[:, 0]
    out = []
    for sign in (1.0, -1.0):
        shifted = np.array(best.T_target_source, dtype=float)
        shifted[:d, d] += sign * step
        out.append(icp.register_prepared(pair, source, target, shifted))
    return out


def register_global(icp: ICP, source: Cloud, target: Cloud, window: SearchWindow) -> Result:
    """Global alignment, the configured ICP from the best hypotheses, verification and ambiguity.

    Parameters
    ----------
    icp : ICP
        The configured registration (variant, backend, verification).
    source, target : Cloud
        Clouds in their own frames.
    window : SearchWindow

    Returns
    -------
    Result
        The refinement of the chosen hypothesis, with ``global_alignment`` filled in. When the
        method proposes nothing, a registration from the window's centre whose verdict fails.
    """
    opts = icp.cfg.global_alignment
    # the refinements start from hypotheses: the pyramid and gates follow their accuracy (scene.distances)
    pair = icp.prepare(source, target, window.center, Guess("hypothesis"))
    found = propose(pair, window, icp.cfg)
    hyps = found.hypotheses
    refined = [icp.register_prepared(pair, source, target, h.T) for h in hyps[:_refinable(hyps, opts)]]
    retry = opts.retry_relative_score
    if retry is not None and retry < opts.min_relative_score and hyps and not any(r.ok for r in refined):
        found, hyps, refined = _second_pass(icp, pair, source, target, window, found, refined)
    if not refined:
        res = icp.register_prepared(pair, source, target, window.center)
        why = found.details.get("why", "no hypothesis inside the search window")
        quality = QualityVerdict(False, (*res.quality.reasons, f"global alignment ({found.method}) found no "
                                         f"hypothesis: {why}; the pose is ICP from the window's centre"))
        report = GlobalReport(found.method, window.describe(), found.time_s, (), -1, window.center,
                              details=found.details)
        return _finish(icp, dataclasses.replace(res, quality=quality, global_alignment=report))
    # the best evidence wins, verified or not: a poorer fit that happens to pass must not replace
    # a better one that fails (a 180-deg twin in a corridor); the verdict then says what failed
    order = sorted(range(len(refined)), key=lambda i: (-evidence(refined[i]), i))
    best_i = order[0]
    best = refined[best_i]
    metres = opts.ambiguity_separation * best.resolution if np.isfinite(best.resolution) else np.inf
    probes = _slide_probes(icp, pair, source, target, best)
    rivals = sorted([refined[i] for i in order[1:]] + probes, key=lambda r: -evidence(r))
    margin = float("nan")
    for other in rivals:
        if _signals_pass(other) and _distinct(other.T_target_source, best.T_target_source, metres,
                                              opts.separation_deg):
            margin = min(1.0, evidence(other) / max(evidence(best), 1e-12))
            rival = other
            break
    ambiguous = bool(np.isfinite(margin) and margin >= opts.ambiguity)
    quality = best.quality
    if ambiguous:
        dt, dr = lie.pose_error(rival.T_target_source, best.T_target_source)
        quality = QualityVerdict(False, (*quality.reasons, (
            f"ambiguous: another alignment {dt:.3g} m / {dr:.0f} deg away fits almost as well ({100 * margin:.0f} % "
            f"of the best's evidence, {100 * opts.ambiguity:.0f} % makes it ambiguous): the scene has several "
            "answers")))
    candidates = tuple(
        GlobalCandidate(h.T, h.score, refined[i].T_target_source if i < len(refined) else None,
                        evidence(refined[i]) if i < len(refined) else float("nan"),
                        refined[i].ok if i < len(refined) else None)
        for i, h in enumerate(hyps))
    report = GlobalReport(found.method, window.describe(), found.time_s, candidates, best_i, hyps[best_i].T,
                          margin, ambiguous, found.details)
    return _finish(icp, dataclasses.replace(best, quality=quality, global_alignment=report))


def _finish(icp: ICP, result: Result) -> Result:
    if icp.inspector is not None:
        icp.inspector.on_result(result)
    return result
