"""Basin check: restarts from perturbed guesses agree with the result, or one finds a better one.

``verify.restarts`` registrations start from the result moved by ``restart_translation``
resolutions and ``restart_rotation_deg`` degrees in fixed pseudo-random directions (the same
every run). Each end pose is scored by its tight fitness. A restart that scores clearly better
(by more than ``BETTER`` of the source points) is taken as the result, and the result says so
(``registration.diagnose``, which judges a given pose, fails it instead: it is a local minimum); one
that ends elsewhere (beyond ``AGREE_T`` resolutions or ``AGREE_DEG``) with a score within ``RIVAL``
of ours makes the result ambiguous (two minima the data
cannot tell apart), which fails the check.
"""

from __future__ import annotations

import numpy as np

from .... import lie
from ....types import Check
from ..base import SIGNALS, Signal, VerifyContext, skipped

NAME = "restarts"
#: a restart is better when its tight fitness exceeds ours by this share of the source points
BETTER = 0.05
#: ... and a rival (the result is ambiguous) when it is within this share of ours
RIVAL = 0.02
#: two end poses are distinct minima beyond this many resolutions or degrees apart (the verification
#: study: restarts of right results end within a few resolutions of them)
AGREE_T, AGREE_DEG = 5.0, 2.0


def perturbations(d: int, n: int, translation: float, rotation_deg: float) -> list[np.ndarray]:
    """``n`` fixed perturbations of exactly ``translation`` (m) and ``rotation_deg`` in pseudo-random directions."""
    rng = np.random.default_rng(20161)
    out = []
    for _ in range(n):
        v = rng.normal(size=d)
        v *= translation / np.linalg.norm(v)
        if d == 2:
            w = np.array([np.radians(rotation_deg) * rng.choice([-1.0, 1.0])])
        else:
            w = rng.normal(size=3)
            w *= np.radians(rotation_deg) / np.linalg.norm(w)
        out.append(lie.exp(np.r_[v, w]))
    return out


def _apart(A: np.ndarray, B: np.ndarray, res: float) -> bool:
    t, r = lie.pose_error(B, A)
    return t > AGREE_T * res or r > AGREE_DEG


def measure(ctx: VerifyContext) -> Check:
    opts = ctx.cfg.verify
    if ctx.rerun is None:
        return skipped(NAME, "no registration to restart (registration.diagnose judges a pose it did not find)")
    if opts.restarts == 0:
        return skipped(NAME, "verify.restarts is 0")
    ours = ctx.score(ctx.T)
    d = ctx.source.dim
    best, best_score, n_agree, rivals = None, ours, 0, []
    for D in perturbations(d, opts.restarts, opts.restart_translation * ctx.resolution, opts.restart_rotation_deg):
        out = ctx.rerun(D @ ctx.T)
        if not np.all(np.isfinite(out.T)):
            continue
        if not _apart(out.T, ctx.T, ctx.resolution):
            n_agree += 1
            continue
        sc = ctx.score(out.T)
        if sc > best_score + BETTER:
            best, best_score = out, sc
        elif sc >= ours - RIVAL:
            rivals.append(sc)
    share = n_agree / opts.restarts
    if best is not None:
        if ctx.adopt:
            ctx._cache["better"] = best
            return Check(NAME, share, 0.0, True,
                         f"restarts: a restart found a better alignment (tight fitness {best_score:.2f} > "
                         f"{ours:.2f}); it was taken")
        return Check(NAME, share, 0.0, False,
                     f"restarts: a registration from a nearby guess finds a better alignment (tight fitness "
                     f"{best_score:.2f} > {ours:.2f}): this pose is a local minimum")
    if rivals:
        return Check(NAME, share, 0.0, False,
                     f"restarts: {len(rivals)} of {opts.restarts} restarts ended at another pose that fits as well "
                     f"(tight fitness {max(rivals):.2f} against {ours:.2f}): the alignment is ambiguous")
    return Check(NAME, share, 0.0, True, "")


SIGNALS.register(Signal(
    name=NAME,
    description="restarts from perturbed guesses agree, or the best of them is taken",
    order=11,
    thorough=True,
    measure=measure,
))
