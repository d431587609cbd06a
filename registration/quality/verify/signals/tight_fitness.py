"""Tight fitness: the share of source points within one resolution of the target at the pose
(the resolution at each point's range: ``VerifyContext.local_resolution``).

The inlier residuals of a right alignment look like sensor noise and sampling: nearly every
overlapping point has a target point within the scene's resolution. A wrong local minimum still
has plenty of pairs inside the (loose) distance gate, but their distances spread flat up to the
gate, so few are that close.
"""

from __future__ import annotations

import numpy as np

from ....types import Check
from ..base import SIGNALS, Signal, VerifyContext

NAME = "tight_fitness"


def measure(ctx: VerifyContext) -> Check:
    opts = ctx.cfg.verify
    dist = ctx.nn_distance()
    share = float(np.mean(dist <= ctx.local_resolution())) if dist.size else 0.0
    ok = share >= opts.min_tight_fitness
    detail = "" if ok else (f"only {100 * share:.0f} % of the source points are within one resolution "
                            f"({ctx.resolution:.3g} m at the target's median range) of the target (at least "
                            f"{100 * opts.min_tight_fitness:.0f} % accepted): the residuals do not look like sensor "
                            "noise")
    return Check(NAME, share, opts.min_tight_fitness, ok, detail)


SIGNALS.register(Signal(
    name=NAME,
    description="share of source points within one resolution of the target",
    order=2,
    thorough=False,
    measure=measure,
))
