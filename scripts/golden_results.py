"""Golden results: run a fixed matrix of registrations and store or compare every ``Result`` field.

A refactor that should not change any number (moving code between modules, new registries, new
contracts) is checked by capturing the matrix on the old code and on the new code and comparing:

    PYTHONPATH=/path/to/old/checkout python scripts/golden_results.py capture /tmp/before.pkl
    python scripts/golden_results.py capture /tmp/after.pkl
    python scripts/golden_results.py compare /tmp/before.pkl /tmp/after.pkl

The matrix uses only the public API (``align``, ``ICP``, ``resolve_config``, ``load_cloud``, the
simulator, the study diagnostics) so that it runs on both sides. It covers 2D (ACES pairs from
odometry under every 2D preset and variant, a synthetic 2D curve, a corridor with Tikhonov,
a prior pose, projective matching, an inspector), 3D (the lidar pair from perturbed guesses under
every 3D preset on every backend, the bunny pair, normal gate + mutual check, range-image
correspondences on a simulated pair) and the study diagnostics at fixed poses.

Poses are compared to an absolute 1e-9; every other float field to 1e-9 relative (or absolute
below 1e-6), integers and strings exactly. Nothing is written except the capture file.
"""

from __future__ import annotations

import argparse
import math
import pickle
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _data(rel: str) -> Path:
    for root in (REPO / "registration" / "resources" / "data", REPO / "tests" / "data"):
        if (root / rel).exists():
            return root / rel
    raise FileNotFoundError(rel)


_DIAG = ("T", "n_inliers", "fitness", "inlier_rmse", "hessian", "eigenvalues", "condition_number", "rotation_scale",
         "n_degenerate", "covariance", "sigma2", "quality", "n_source", "n_target")


def _diag_fields(res) -> dict:
    """The diagnostics' fields only (a ``Result`` before, a ``Diagnostics`` after)."""
    res = _Defaults(res)
    return {k: v for k, v in _fields(res).items() if k in _DIAG}


class _Defaults:
    """Attribute access with neutral values for the convergence fields a ``Diagnostics`` lacks."""

    def __init__(self, obj) -> None:
        self._obj = obj

    def __getattr__(self, name):
        neutral = {"converged": False, "stop_reason": "", "iterations": 0, "history": ()}
        return getattr(self._obj, name, neutral.get(name))


def _fields(res) -> dict:
    out = {
        "T": np.array(res.T_target_source),
        "converged": bool(res.converged),
        "stop_reason": str(getattr(res.stop_reason, "value", res.stop_reason)),
        "iterations": int(res.iterations),
        "n_inliers": int(res.n_inliers),
        "fitness": float(res.fitness),
        "inlier_rmse": float(res.inlier_rmse),
        "hessian": np.array(res.hessian),
        "eigenvalues": np.array(res.eigenvalues),
        "condition_number": float(res.condition_number),
        "rotation_scale": float(np.sqrt(np.mean(np.square(res.rotation_scale)))),
        "n_degenerate": int(res.degenerate_directions.shape[0]),
        "covariance": np.array(res.covariance),
        "sigma2": float(res.sigma2),
        "quality": (bool(res.quality.passed), tuple(res.quality.reasons)),
        "n_source": int(res.n_source),
        "n_target": int(res.n_target),
        "history": [(r.level, r.cost, r.n_inliers, r.step_translation, r.step_rotation, r.kernel_scale)
                    for r in res.history],
    }
    return out


def _perturb(rng, d: int, t: float, r_deg: float) -> np.ndarray:
    from registration import lie

    if d == 2:
        v = rng.normal(size=2)
        v *= t / np.linalg.norm(v)
        return lie.from_xytheta(v[0], v[1], math.radians(r_deg) * rng.choice([-1, 1]))
    v = rng.normal(size=3)
    v *= t / np.linalg.norm(v)
    a = rng.normal(size=3)
    a *= math.radians(r_deg) / np.linalg.norm(a)
    return lie.exp(np.concatenate([v, a]))


def _recorder(out: dict) -> Callable:
    """A ``run(key, fn, fields)`` that stores ``fields(fn())`` under ``key`` in ``out``, or the error it raised."""

    def run(key, fn, fields=_fields):
        try:
            out[key] = fields(fn())
        except Exception as exc:  # noqa: BLE001 - an error is a result too, compared by message
            out[key] = {"error": f"{type(exc).__name__}: {exc}"}

    return run


_CONFIGS_2D = {
    "scan2d_robust": dict(config="scan2d_robust"),
    "lesson_2d": dict(config="lesson_2d"),
    "c2f": dict(config="scan2d_coarse_to_fine"),
    "trimmed": dict(config="trimmed_partial_overlap"),
    "p2p": dict(variant="point_to_point"),
    "gicp2d": dict(variant="gicp"),
    "p2l_none": dict(variant="point_to_line", kernel="none"),
    "projective": dict(variant="point_to_line", correspondence="projective"),
    "tukey": dict(variant="point_to_line", kernel="tukey"),
    "gm_mutual": dict(variant="point_to_line", kernel="geman_mcclure", mutual=True),
    "welsch_gate": dict(variant="point_to_line", kernel="welsch", normal_gate_deg=30.0),
    "huber_fixed": dict(variant="point_to_point", kernel="huber", kernel_scale=0.05),
}

_PRESETS_3D = [
    ("point_to_plane", {}), ("point_to_plane_robust", {}), ("gicp", {}), ("lidar_fast", {}),
    ("lidar_vgicp", {}),
    ("point_to_plane", {"backend": "open3d"}), ("point_to_plane", {"backend": "open3d_tensor", "threads": 1}),
    ("point_to_plane", {"backend": "small_gicp", "kernel": "none"}), ("gicp", {"backend": "open3d"}),
    ("gicp", {"backend": "small_gicp"}),
]


def _aces_pairs() -> list[tuple]:
    """(source, target, odometry guess) of the ACES scan pairs used by the 2D blocks."""
    from registration import lie
    from registration.io import read_carmen, read_relations, scan_to_cloud

    scans = read_carmen(_data("carmen-2d/aces.clf.bz2"))
    rels = [r for r in read_relations(_data("carmen-2d/aces.relations")) if r.t2 - r.t1 <= 5.0][::60]
    stamps = np.array([s.timestamp for s in scans])
    pairs = []
    for r in rels:
        i, j = int(np.argmin(abs(stamps - r.t1))), int(np.argmin(abs(stamps - r.t2)))
        T0 = lie.inverse(scans[i].T_world_laser) @ scans[j].T_world_laser
        pairs.append((scan_to_cloud(scans[j]), scan_to_cloud(scans[i]), T0))
    return pairs


def _capture_aces(run, pairs) -> None:
    """2D: the ACES pairs from odometry under every 2D preset and variant."""
    import registration as reg

    for name, kw in _CONFIGS_2D.items():
        for k, (s, t, T0) in enumerate(pairs):
            run(("aces", name, k), lambda s=s, t=t, T0=T0, kw=kw: reg.align(s, t, init=T0, **kw))


def _capture_synthetic_2d(run) -> None:
    """2D: a synthetic curve (2 cos t + 0.3 cos 5t, sin t + 0.2 sin 3t) under each variant, and a corridor
    with Tikhonov and with a prior pose."""
    import registration as reg
    from registration import lie

    # the synthetic curve
    tt = np.linspace(0.0, 2.0 * np.pi, 300, endpoint=False)
    ref = np.column_stack([2 * np.cos(tt) + 0.3 * np.cos(5 * tt), np.sin(tt) + 0.2 * np.sin(3 * tt)])
    T_true = lie.from_xytheta(0.8, -0.4, 0.25)
    rng = np.random.default_rng(7)
    src = lie.transform_points(lie.inverse(T_true), ref) + rng.normal(scale=0.01, size=ref.shape)
    for v in ("point_to_point", "point_to_line", "gicp"):
        run(("lesson", v), lambda v=v: reg.align(src, ref, config="lesson_2d", variant=v))
    # a corridor with Tikhonov, and a prior pose
    x = np.linspace(-10, 10, 400)
    corridor = np.vstack([np.column_stack([x, np.full_like(x, 1.0)]), np.column_stack([x, np.full_like(x, -1.0)])])
    corridor = corridor + np.random.default_rng(3).normal(scale=0.005, size=corridor.shape)
    T_c = lie.from_xytheta(0.3, 0.02, 0.01)
    c_src = lie.transform_points(lie.inverse(T_c), corridor)
    run(("corridor", "tikhonov"), lambda: reg.align(c_src, corridor, variant="point_to_line", tikhonov=1e-3))
    run(("corridor", "prior"), lambda: reg.align(c_src, corridor, variant="point_to_line",
                                                 prior_pose=np.eye(3), prior_information=np.eye(3) * 10.0))


class _Counter:
    """An inspector that counts what it is handed (levels x 1000, iterations x 1, results x 10**6)."""

    def __init__(self):
        self.n = 0

    def on_level(self, *a, **k):
        self.n += 1000

    def on_iteration(self, state):
        self.n += 1

    def on_result(self, result):
        self.n += 10**6


def _capture_inspector(run, out: dict, pairs) -> None:
    """2D: the first ACES pair with a counting inspector; stores the result and the count."""
    import registration as reg

    cnt = _Counter()
    s, t, T0 = pairs[0]
    run(("inspector", "p2l"), lambda: reg.align(s, t, init=T0, config="scan2d_coarse_to_fine", inspector=cnt))
    out[("inspector", "count")] = cnt.n


def _capture_lidar(run) -> tuple:
    """3D: the lidar pair from perturbed guesses, every preset on every backend; returns (source, target, guesses)."""
    import registration as reg
    from registration.io import load_cloud

    ls, lt = load_cloud(_data("lidar-pair/source.ply")), load_cloud(_data("lidar-pair/target.ply"))
    T_truth = np.loadtxt(_data("lidar-pair/T_target_source.txt"))
    rng = np.random.default_rng(11)
    guesses = [T_truth @ _perturb(rng, 3, 0.3, 6.0) for _ in range(3)]
    for name, kw in _PRESETS_3D:
        for k, G in enumerate(guesses):
            run(("lidar", name, tuple(sorted(kw.items())), k),
                lambda G=G, name=name, kw=kw: reg.align(ls, lt, init=G, config=name, **kw))
    for backend in ("native", "open3d", "small_gicp", "open3d_tensor"):
        # Open3D's tensor reductions are not deterministic on several threads
        run(("lidar-p2p", backend), lambda b=backend: reg.align(ls, lt, init=guesses[0], variant="point_to_point",
                                                                backend=b, voxel_size=[1.0, 0.5], threads=1))
    run(("lidar", "gate+mutual"), lambda: reg.align(ls, lt, init=guesses[1], variant="point_to_plane",
                                                    voxel_size=0.5, normal_gate_deg=30.0, mutual=True))
    run(("lidar", "fullres-p2plane"), lambda: reg.align(ls, lt, init=guesses[2], variant="point_to_plane",
                                                        max_correspondence_distance=0.5, max_iterations=15))
    run(("lidar", "o3d-tukey"), lambda: reg.align(ls, lt, init=guesses[0], config="point_to_plane",
                                                  backend="open3d", kernel="tukey"))
    for kern in ("cauchy", "geman_mcclure", "welsch"):
        run(("lidar", "tensor", kern), lambda kern=kern: reg.align(ls, lt, init=guesses[1], config="point_to_plane",
                                                                   backend="open3d_tensor", kernel=kern, threads=1))
    return ls, lt, guesses


def _capture_bunny(run) -> None:
    """3D: the bunny pair (object scale) under the partial-overlap preset and point-to-point."""
    import registration as reg
    from registration.io import load_cloud

    b0, b4 = load_cloud(_data("bunny-pcl/bun0.pcd")), load_cloud(_data("bunny-pcl/bun4.pcd"))
    run(("bunny", "partial_overlap_3d"), lambda: reg.align(b0, b4, config="partial_overlap_3d"))
    run(("bunny", "p2p"), lambda: reg.align(b0, b4, variant="point_to_point", max_correspondence_distance=0.02))


def _capture_simulated(run) -> None:
    """3D: a simulated pair with range-image and kd-tree correspondences, and through a reused ``ICP``."""
    import registration as reg
    from registration import ICP, resolve_config
    from registration.simulate import lidar_pair

    sim = lidar_pair(seed=1, beams=32, cols=900)
    s_sim, t_sim = sim[0], sim[1]
    run(("sim", "projective"), lambda: reg.align(s_sim, t_sim, variant="point_to_plane", voxel_size=0.25,
                                                 correspondence="projective", projective_rows=32,
                                                 projective_cols=900))
    run(("sim", "kdtree"), lambda: reg.align(s_sim, t_sim, config="point_to_plane_robust"))
    icp = ICP(resolve_config(variant="point_to_plane", voxel_size=0.5))
    run(("sim", "reused-icp"), lambda: icp.register(reg.Cloud(s_sim), reg.Cloud(t_sim)))


def _diagnose_fn() -> Callable:
    """``diagnose(source, target, T, config)``: the public function, or the studies' helper before it existed."""
    try:
        from registration import diagnose as new_diag  # the public function

        def diag_fn(s, t, T, cfg):
            return new_diag(s, t, T, config=cfg)
    except ImportError:  # before it existed: the studies' helper
        from registration.studies.harness import diagnose_at as diag_fn
    return diag_fn


def _capture_diagnostics(run, ls, lt, guesses, pairs) -> None:
    """The study diagnostics at fixed poses: the lidar guesses (rotations made proper) and the first ACES pairs."""
    from registration import resolve_config

    diag_fn = _diagnose_fn()
    dcfg = resolve_config(variant="point_to_plane", max_correspondence_distance=1.0, kernel="none")
    for k, G in enumerate(guesses):
        U, _, Vt = np.linalg.svd(G[:3, :3])  # the reference pose file carries 7 digits: a proper rotation first
        G = G.copy()
        G[:3, :3] = U @ Vt
        run(("diag", k), lambda G=G: diag_fn(ls, lt, G, dcfg), _diag_fields)
    dcfg2 = resolve_config(config="scan2d_robust")
    for k, (s, t, T0) in enumerate(pairs[:4]):
        run(("diag2d", k), lambda s=s, t=t, T0=T0: diag_fn(s, t, T0, dcfg2), _diag_fields)


def capture() -> dict:
    """Run the whole matrix: 2D ACES, synthetic 2D, inspector, 3D lidar, bunny, simulated, diagnostics."""
    out: dict = {}
    run = _recorder(out)
    pairs = _aces_pairs()
    _capture_aces(run, pairs)
    _capture_synthetic_2d(run)
    _capture_inspector(run, out, pairs)
    ls, lt, guesses = _capture_lidar(run)
    _capture_bunny(run)
    _capture_simulated(run)
    _capture_diagnostics(run, ls, lt, guesses, pairs)
    return out


def _close_dict(a: dict, b: dict, key, path, bad: list) -> None:
    """Compare two dicts key by key; a key on one side only is a difference."""
    for k in sorted(set(a) | set(b), key=str):
        if k not in a or k not in b:
            bad.append(f"{key} {path}/{k}: missing on one side")
            continue
        _close(a[k], b[k], key, f"{path}/{k}", bad)


def _close_seq(a, b, key, path, bad: list) -> None:
    """Compare two lists / tuples element by element, after their lengths."""
    if len(a) != len(b):
        bad.append(f"{key} {path}: length {len(a)} != {len(b)}")
        return
    for i, (x, y) in enumerate(zip(a, b, strict=True)):
        _close(x, y, key, f"{path}[{i}]", bad)


def _close_array(a, b, key, path, bad: list) -> None:
    """Compare two arrays: poses (``/T``) to 1e-9 absolute, others to ``1e-9 * max(|a|, 1e-3)``; NaN equals NaN."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        bad.append(f"{key} {path}: shape {a.shape} != {b.shape}")
        return
    tol = 1e-9 if path.endswith("/T") else 1e-9 * np.maximum(np.abs(a), 1e-3)
    both_nan = np.isnan(a) & np.isnan(b)
    same_inf = np.isinf(a) & (a == b)
    diff = np.where(both_nan | same_inf, 0.0, np.abs(a - b))
    if not np.all(diff <= tol):
        bad.append(f"{key} {path}: max diff {np.nanmax(diff):.3g}")


def _close_float(a, b, key, path, bad: list) -> None:
    """Compare two floats to ``1e-9 * max(|a|, 1e-3)``; NaN equals NaN, None equals only None."""
    if a is None or b is None:
        if a is not b:
            bad.append(f"{key} {path}: {a} != {b}")
        return
    fa, fb = float(a), float(b)
    if (math.isnan(fa) and math.isnan(fb)) or fa == fb:
        return
    if not abs(fa - fb) <= 1e-9 * max(abs(fa), 1e-3):
        bad.append(f"{key} {path}: {fa!r} != {fb!r}")


def _close(a, b, key, path, bad: list) -> None:
    """Append to ``bad`` every difference between ``a`` and ``b``, dispatching on their types."""
    if isinstance(a, dict) and isinstance(b, dict):
        _close_dict(a, b, key, path, bad)
    elif isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        _close_seq(a, b, key, path, bad)
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        _close_array(a, b, key, path, bad)
    elif isinstance(a, float) or isinstance(b, float):
        _close_float(a, b, key, path, bad)
    elif a != b:
        bad.append(f"{key} {path}: {a!r} != {b!r}")


def compare(a: dict, b: dict) -> list[str]:
    bad: list[str] = []
    for key in sorted(set(a) | set(b), key=str):
        if key not in a or key not in b:
            bad.append(f"{key}: only in {'before' if key in a else 'after'}")
            continue
        _close(a[key], b[key], key, "", bad)
    return bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("capture")
    c.add_argument("out", type=Path)
    k = sub.add_parser("compare")
    k.add_argument("before", type=Path)
    k.add_argument("after", type=Path)
    args = ap.parse_args(argv)
    if args.cmd == "capture":
        res = capture()
        args.out.write_bytes(pickle.dumps(res))
        n_err = sum(1 for v in res.values() if isinstance(v, dict) and "error" in v)
        print(f"captured {len(res)} entries ({n_err} raised) into {args.out}")
        return 0
    a, b = pickle.loads(args.before.read_bytes()), pickle.loads(args.after.read_bytes())
    bad = compare(a, b)
    for line in bad:
        print(line)
    print(f"{len(a)} / {len(b)} entries; {len(bad)} differences")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
