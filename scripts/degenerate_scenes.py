"""The degeneracy-aware solve on the corridor, the tunnel and the floor: the README's table.

For each scene (``registration.simulate.degenerate_scene``) and variant on its default settings,
over ``--seeds`` samplings, from an initial guess that is wrong only along the degenerate
directions (0.3 m along the corridor / tunnel; 0.3 m, -0.2 m and 3 deg in the floor's plane):
the largest motion along the degenerate directions (it should be none), the largest error in the
constrained ones, the first step, whether the directions were flagged, and the smallest ratio of
the covariance's variance along a degenerate axis to the largest constrained one. With
``--no-remap`` the same without the remapping (``remap_degenerate=False``), for comparison.

    python scripts/degenerate_scenes.py [--seeds 5] [--no-remap]
"""

from __future__ import annotations

import argparse

import numpy as np

import registration as reg
from registration import lie
from registration.simulate import degenerate_offset, degenerate_scene

SCENES = (("corridor", 800, ("point_to_line", "gicp", "point_to_point"), [0], []),
          ("tunnel", 20000, ("point_to_plane", "gicp", "point_to_point"), [0], []),
          ("floor", 4000, ("point_to_plane", "gicp", "point_to_point"), [0, 1], [2]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--no-remap", action="store_true")
    args = ap.parse_args()
    print("| scene | variant | along degenerate (mm, deg) | constrained error (mm, deg) | first step (m) | "
          "flagged | var ratio |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for kind, n, variants, deg_t, deg_r in SCENES:
        for variant in variants:
            mv_t = mv_r = er_t = er_r = first = 0.0
            ratio, flagged = np.inf, 0
            for seed in range(args.seeds):
                src, tgt, T = degenerate_scene(kind, n=n, seed=seed)
                d = src.shape[1]
                init = degenerate_offset(kind) @ T
                res = reg.align(src, tgt, variant=variant, init=init, remap_degenerate=not args.no_remap)
                moved = lie.log(res.T_target_source @ lie.inverse(init))
                err = lie.log(res.T_target_source @ lie.inverse(T))
                rot_deg = [d + (0 if d == 2 else a) for a in deg_r]
                con_t = [i for i in range(d) if i not in deg_t]
                con_r = [i for i in range(d, lie.dof(d)) if i not in rot_deg]
                mv_t = max(mv_t, float(np.abs(moved[deg_t]).max()))
                mv_r = max(mv_r, float(np.degrees(np.abs(moved[rot_deg])).max()) if rot_deg else 0.0)
                er_t = max(er_t, float(np.abs(err[con_t]).max()))
                er_r = max(er_r, float(np.degrees(np.abs(err[con_r])).max()))
                first = max(first, res.history[0].step_translation)
                flagged += int(res.degenerate_directions.shape[0] == len(deg_t) + len(deg_r))
                var = np.diag(res.covariance)
                ratio = min(ratio, float(var[deg_t].min() / var[con_t].max()))
            print(f"| {kind} | {variant} | {1e3 * mv_t:.3f}, {mv_r:.3f} | {1e3 * er_t:.2f}, {er_r:.3f} | "
                  f"{first:.3g} | {flagged}/{args.seeds} | {ratio:.3g} |")


if __name__ == "__main__":
    main()
