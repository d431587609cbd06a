"""Swap (round-trip) consistency: the target registered onto the source must give the inverse pose.

``T_ab`` from registering a onto b and ``T_ba`` from registering b onto a (started from
``T_ab^-1``) must compose to the identity. A right alignment is found from both sides; a wrong
local minimum often is not (the two problems have different correspondences and basins).
"""

from __future__ import annotations

import numpy as np

from .... import lie
from ....types import Check
from ..base import SIGNALS, Signal, VerifyContext, skipped

NAME = "swap"


def measure(ctx: VerifyContext) -> Check:
    opts = ctx.cfg.verify
    if ctx.swap is None:
        return skipped(NAME, "no registration to swap (registration.diagnose judges a pose it did not find)")
    T_ba, converged = ctx.swap(ctx.T_original)
    if not converged:
        return Check(NAME, float("inf"), opts.swap_tolerance, False,
                     "swap: registering the target onto the source did not converge")
    t_m, r = lie.pose_error(ctx.T_original @ T_ba, np.eye(T_ba.shape[0]))
    t = t_m / ctx.resolution
    ok = t <= opts.swap_tolerance and r <= opts.swap_tolerance_deg
    detail = "" if ok else (f"swap: registering the target onto the source does not give the inverse pose "
                            f"(round trip {t * ctx.resolution:.3g} m / {r:.2g} deg, at most "
                            f"{opts.swap_tolerance * ctx.resolution:.3g} m / {opts.swap_tolerance_deg:g} deg accepted)")
    return Check(NAME, t, opts.swap_tolerance, ok, detail)


SIGNALS.register(Signal(
    name=NAME,
    description="target registered onto source gives the inverse pose (round trip, resolutions)",
    order=10,
    thorough=True,
    measure=measure,
    higher_passes=False,
))
