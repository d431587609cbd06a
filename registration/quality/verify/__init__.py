"""Verification: signals that tell a right alignment from a wrong local minimum.

The quality gates (inliers, fitness, RMSE, condition, jump) cannot: a wrong minimum has plenty of
close pairs. Each signal here measures stronger evidence at the final pose, says in words why it
failed or was skipped, and is one module of ``verify.signals`` registered in ``SIGNALS``:

* ``free_space`` -- the share of aligned source points that lie in the target's observed free
  space (in front of a target return along its beam): a wrong alignment of real scans puts
  points through walls (the visibility test of occupancy mapping; e.g. Hähnel, Burgard & Thrun,
  *Learning compact 3D models of indoor and outdoor environments with a mobile robot*, RAS 2003).
* ``tight_fitness`` -- the share of source points within one resolution of the target: the
  residuals of a right alignment look like sensor noise, a wrong one has a wide, flat tail.
* ``reverse_overlap`` -- the share of target points explained by the aligned source.
* ``swap`` (thorough) -- target registered onto source from the inverse pose: ``T_ab T_ba = I``.
* ``restarts`` (thorough) -- registrations from perturbed guesses agree with the result, or one
  finds a better alignment (then it is taken, and the result says so).

``verify.mode`` chooses the set; the thresholds are ``ICPConfig.verify``'s and were chosen from
labelled studies (README, "Verification").
"""

from __future__ import annotations

from .base import SIGNALS, Signal, VerifyContext, combine, run_signals

__all__ = ["SIGNALS", "Signal", "VerifyContext", "combine", "run_signals"]
