"""Global alignment in 3D, side by side in one run: ours (tls, ransac) vs Open3D FPFH + RANSAC and KISS-Matcher.

Each pair (the bundled bunny neighbour pairs both ways, PCL's bun0 -> bun4, the LiDAR pair) is
registered with its source turned by random rotations (the LiDAR pair: any yaw and up to 4 m),
no initial guess. Methods, interleaved per case so machine load hits them alike:

- ``ours-tls`` / ``ours-ransac``: ``registration.align(init="global")``, our ICP refinement and
  verification included (the global step's own time is reported apart);
- ``open3d``: Open3D's tutorial pipeline as a user writes it -- voxel_down_sample, normals, FPFH,
  ``registration_ransac_based_on_feature_matching`` (mutual filter, edge-length 0.9 and distance
  checkers, 100,000 iterations / 0.999), then Open3D point-to-plane ICP; at our feature voxel;
- ``kiss-matcher``: ``KISSMatcher.estimate`` at our feature voxel (scaled for object scans), then
  Open3D point-to-plane ICP; skipped when not installed.

Prints per dataset: success (bunny 2 mm / 1 deg, PCL's bunny pair 2 mm / 2 deg, LiDAR 0.1 m / 1 deg),
median time of the global step (features included) and end to end, and the ratio of medians
against Open3D.

Run: python scripts/bench_global.py [--samples 8] [--threads 2]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

import registration as reg
from registration import lie
from registration.config.schema import GlobalOptions
from registration.globalreg.base import GLOBAL_METHODS
from registration.globalreg.features import auto_voxel
from registration.io import load_cloud
from registration.studies import baselines
from registration.studies.datasets import bunny_conf_poses
from registration.types import Cloud

DATA = Path(reg.__file__).resolve().parent / "resources" / "data"
THREADS = 2  # set from --threads in main
BUNNY = dict(voxel_size=[0.01, 0.005, 0.002], max_correspondence_distance=0.01, kernel="huber",
             kernel_scale_min=0.0002, max_iterations=100, verify={"sensor_origin": "none"})


def cases(samples: int, rng: np.random.Generator):
    """(dataset, source, target, truth, ICP options, Open3D ICP gate, success thresholds)."""
    d = DATA / "bunny-scans"
    poses = bunny_conf_poses(d / "bun.conf")
    scans = {n: load_cloud(d / f"{n}.ply.xz").points for n in ("bun000", "bun045", "bun090")}
    pcl = DATA / "bunny-pcl"
    T_pcl = np.array([[0.825336, 0, -0.564642, 0.037267], [0, 1, 0, 0], [0.564642, 0, 0.825336, 0.038325],
                      [0, 0, 0, 1]])
    pairs = [(f"bunny.{s[3:]}-{t[3:]}", scans[s], scans[t], lie.inverse(poses[t]) @ poses[s])
             for s, t in (("bun045", "bun000"), ("bun000", "bun045"), ("bun090", "bun045"), ("bun045", "bun090"))]
    pairs.append(("bunny.pcl", load_cloud(pcl / "bun0.pcd").points, load_cloud(pcl / "bun4.pcd").points, T_pcl))
    for name, src, tgt, T in pairs:
        for _ in range(samples):
            D = np.eye(4)
            D[:3, :3] = Rotation.random(random_state=rng).as_matrix()
            # PCL's bun0 / bun4: thinned to ~5 mm already, and a reference pose good to about a degree
            pcl = name == "bunny.pcl"
            opts = {**BUNNY, "voxel_size": [0.01, 0.005]} if pcl else BUNNY
            yield (name, lie.transform_points(lie.inverse(D), src), tgt, T @ D, opts, 0.005,
                   (0.002, 2.0 if pcl else 1.0))
    ld = DATA / "lidar-pair"
    src = load_cloud(ld / "source.ply").points
    src = src[np.any(src != 0, axis=1)]
    tgt = load_cloud(ld / "target.ply").points
    T = np.loadtxt(ld / "T_target_source.txt")
    for _ in range(samples):
        a = rng.uniform(0, 2 * np.pi)
        D = lie.exp(np.array([*(4.0 * np.sqrt(rng.uniform()) * np.array([np.cos(a), np.sin(a)])), 0.0,
                              0.0, 0.0, rng.uniform(-np.pi, np.pi)]))
        yield ("lidar-pair", lie.transform_points(lie.inverse(D), src), tgt, T @ D,
               dict(config="point_to_plane", verify={"sensor_origin": "none"}), 1.0, (0.1, 1.0))


def open3d_icp(src, tgt, T0, gate):
    """Open3D's point-to-plane ICP as the studies' baseline calls it (normals from 10 neighbours, 50 iterations)."""
    opts = {"max_correspondence_distance": gate, "max_iterations": 50}
    return baselines.open3d_icp(Cloud(src), Cloud(tgt), T0, opts, {"threads": THREADS}, "point_to_plane").T


def open3d_pipeline(src, tgt, voxel, gate):
    """Open3D's global-registration tutorial, timed as (global step, end to end)."""
    import open3d as o3d

    reg3 = o3d.pipelines.registration
    t0 = time.perf_counter()
    feats = []
    for p in (src, tgt):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(p))).voxel_down_sample(voxel)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        feats.append((pc, reg3.compute_fpfh_feature(pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel,
                                                                                           max_nn=100))))
    (ps, fs), (pt, ft) = feats
    d = 1.5 * voxel
    res = reg3.registration_ransac_based_on_feature_matching(
        ps, pt, fs, ft, True, d, reg3.TransformationEstimationPointToPoint(False), 3,
        [reg3.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg3.CorrespondenceCheckerBasedOnDistance(d)],
        reg3.RANSACConvergenceCriteria(100000, 0.999))
    t_global = time.perf_counter() - t0
    T = open3d_icp(src, tgt, np.asarray(res.transformation), gate)
    return T, t_global, time.perf_counter() - t0


def kiss_pipeline(src, tgt, voxel, gate):
    from registration.config import resolve_config
    from registration.globalreg.base import SearchWindow

    t0 = time.perf_counter()
    out = GLOBAL_METHODS.get("kiss_matcher").run(Cloud(src), Cloud(tgt), SearchWindow.make(3),
                                                 resolve_config(dim=3, global_alignment={"feature_voxel": voxel}))
    t_global = time.perf_counter() - t0
    T0 = out.hypotheses[0].T if out.hypotheses else np.eye(4)
    return open3d_icp(src, tgt, T0, gate), t_global, time.perf_counter() - t0


def ours(src, tgt, opts, method):
    t0 = time.perf_counter()
    res = reg.align(src, tgt, init="global", global_alignment={"method": method}, **opts)
    return res.T_target_source, res.global_alignment.time_s, time.perf_counter() - t0, res.ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=12)
    args = ap.parse_args()
    import open3d as o3d

    global THREADS
    THREADS = args.threads
    o3d.utility.set_max_threads(args.threads)
    o3d.utility.random.seed(args.seed)
    have_kiss = GLOBAL_METHODS.get("kiss_matcher").missing() is None
    rng = np.random.default_rng(args.seed)
    rows: dict[str, dict[str, list]] = {}
    for name, src, tgt, T, opts, gate, (t_ok, r_ok) in cases(args.samples, rng):
        voxel = auto_voxel(tgt, GlobalOptions().feature_points)
        runs = {"ours-tls": (ours, (src, tgt, opts, "tls")), "ours-ransac": (ours, (src, tgt, opts, "ransac")),
                "open3d": (open3d_pipeline, (src, tgt, voxel, gate))}
        if have_kiss:
            runs["kiss-matcher"] = (kiss_pipeline, (src, tgt, voxel, gate))
        for m, (fn, fargs) in runs.items():
            out = fn(*fargs)
            T_est, tg, te = out[:3]
            ok = out[3] if len(out) > 3 else None
            dt, dr = lie.pose_error(T_est, T)
            r = rows.setdefault(name, {}).setdefault(m, [])
            r.append((dt < t_ok and dr < r_ok, tg, te, ok))
    print(f"{'dataset':14s} {'method':13s} {'success':>8s} {'verified':>9s} {'global ms':>10s} {'end-to-end ms':>14s} "
          f"{'global / open3d':>16s} {'e2e / open3d':>13s}")
    for name, by in rows.items():
        ref_g = np.median([r[1] for r in by["open3d"]])
        ref_e = np.median([r[2] for r in by["open3d"]])
        for m, r in by.items():
            succ = sum(x[0] for x in r)
            ver = "" if r[0][3] is None else f"{sum(bool(x[3]) for x in r)}/{len(r)}"
            g, e = np.median([x[1] for x in r]), np.median([x[2] for x in r])
            print(f"{name:14s} {m:13s} {succ:>4d}/{len(r):<3d} {ver:>9s} {1000 * g:10.0f} {1000 * e:14.0f} "
                  f"{g / ref_g:16.2f} {e / ref_e:13.2f}")


if __name__ == "__main__":
    main()
