"""Reverse overlap: the share of target points that have an aligned source point within the gate.

The gates' fitness asks how much of the source the target explains; this asks the converse. A
wrong alignment that slides one scan onto a part of the other leaves most of the target
unexplained, while a right one explains the overlap from both sides.
"""

from __future__ import annotations

import numpy as np

from .... import lie
from ....types import Check
from ..base import SIGNALS, Signal, VerifyContext, sample_indices

NAME = "reverse_overlap"


def measure(ctx: VerifyContext) -> Check:
    opts = ctx.cfg.verify
    gate = ctx.gate if np.isfinite(ctx.gate) else 3.0 * ctx.resolution
    # the share over at most SAMPLE target points, as for the source's statistics; searched in the
    # source's own tree with the target points taken into the source frame (distances are the same)
    d = ctx.source.dim
    Ti = lie.inverse(ctx.T)
    q = ctx.target.points[sample_indices(len(ctx.target))] @ Ti[:d, :d].T + Ti[:d, d]
    _, idx = ctx.source_tree().match(q, gate)
    share = float(np.mean(idx >= 0))
    ok = share >= opts.min_reverse_overlap
    detail = "" if ok else (f"only {100 * share:.0f} % of the target points have an aligned source point within "
                            f"{gate:.3g} m (at least {100 * opts.min_reverse_overlap:.0f} % accepted)")
    return Check(NAME, share, opts.min_reverse_overlap, ok, detail)


SIGNALS.register(Signal(
    name=NAME,
    description="share of target points with an aligned source point within the distance gate",
    order=3,
    thorough=False,
    measure=measure,
))
