"""Sequence studies: odometry over a 2D log or a folder of 3D clouds, trajectories in KITTI / TUM, evo metrics.

A sequence study is a study file with ``kind: sequence``; its ``datasets`` are sequences:

``carmen``
    A CARMEN log (``log``), scans ``start``, ``start + step``, ... (``frames`` of them, ``max_range``
    no-return range). The reference trajectory is the log's own laser pose -- wheel odometry for
    ACES, *not* ground truth --; with a ``relations`` file the Kümmerle et al. (2009) relations whose
    two scans are in the sequence are scored as well (their relative pose on the trajectory), which
    is ground truth.
``folder``
    A folder of clouds in frame order (sorted by file name; any format ``load_cloud`` reads), with an
    optional ``poses.txt`` (KITTI: 12 numbers per line, ``T_world_sensor`` of each frame) as ground
    truth and ``times.txt`` (one timestamp per line; default 10 Hz). With ``simulate`` (the keyword
    arguments of ``simulate_sequence``) and no frames in ``path``, the folder is simulated first with
    ``registration.simulate`` (without ``path``: in a cache folder named by the simulation's hash).

Common keys: ``voxel_size`` (the shared voxel filter, as for pairs), ``init`` (``odometry`` -- the
log's odometry increment, ``constant_velocity`` -- the previous increment, or ``identity``; default
odometry where the sequence has it, else constant velocity), ``rpe_delta`` (m, default the study's
``rpe_delta`` or 1 m).

Methods: ours (any preset/options, as in pairs studies) run scan-to-scan: frame k is registered
onto frame k-1 from the ``init`` guess and the increments are chained. ``baseline: kiss_icp`` runs
the whole KISS-ICP pipeline (``KissICP(load_config(None))`` with the method's options,
``register_frame(points, timestamps)``, pose ``last_pose``); 2D scans are lifted to z = 0 and its
poses projected back to SE(2) -- it does run on them, but its 6-DoF estimate is free to tilt out of
the plane (reported as ``out_of_plane_m``/``_deg``, the largest over the sequence). Other baselines
run scan-to-scan like ours.

Every run writes ``trajectories/<sequence>/<method>.kitti`` and ``.tum`` (and the reference's) in the
output folder, each whole or not at all (temporary file + rename), with evo's own writers; metrics
are evo's: APE (translation, after ``PosePath3D.align``, SE(3) Umeyama without scale) and RPE
(translation and rotation angle, ``delta`` metres along the reference, all pairs). Where the
alignment is not defined (a straight-line reference: the rotation about the line is free) the
ATE columns are NaN and ``ate_note`` says why; the RPE needs no alignment and is kept.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import io
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .. import lie
from ..evaluation import pose_error
from ..icp.loop import ICP
from ..io import cloud_suffixes, load_cloud, read_carmen, read_relations, save_cloud, scan_to_cloud, write_atomic
from ..types import Cloud, RegistrationError
from .baselines import kiss_config, lift_points, lift_pose, orthonormalize, project_pose, run_baseline
from .datasets import prepare, resolve_path
from .engine import StudyError, output_lock, resume_and_execute, safe_name, spec_hash
from .pairs import method_for, our_config

if TYPE_CHECKING:
    from .schema import Study

__all__ = ["REQUIRED_COLUMNS", "Sequence", "ensure_sequence_data", "execute_sequence_run", "expand_sequence_runs",
           "load_sequence", "run_sequences", "scan_to_scan", "simulate_sequence", "trajectory_metrics",
           "write_trajectory"]



REQUIRED_COLUMNS = ("study", "sequence", "method", "status", "error", "frames", "poses", "stamps")
"""Columns every sequence row has had: a results line without them is not a row (skipped, its run redone)."""


@dataclass(frozen=True, eq=False)
class Sequence:
    """A loaded, preprocessed sequence.

    Attributes
    ----------
    name : str
        The dataset's name.
    frames : list of Cloud
        Preprocessed frames, in order.
    timestamps : (N,) array
        Seconds.
    reference : list of (d+1, d+1) arrays
        Reference poses of the frames in the first frame's coordinates (frame 0 at the identity).
    reference_label : str
        ``ground truth`` or ``odometry (log)``.
    odometry : list of arrays or None
        Odometry poses (first frame at the identity) when the source has them.
    relations : list of (int, int, array)
        Reference relations ``(i, j, T_i_j)`` between frames of the sequence.
    """

    name: str
    frames: list
    timestamps: np.ndarray
    reference: list
    reference_label: str
    odometry: list | None
    relations: list

    @property
    def dim(self) -> int:
        """Spatial dimension of the frames."""
        return self.frames[0].dim


# ----------------------------------------------------------------------------- simulation
def simulate_sequence(folder: str | Path, frames: int = 20, seed: int = 0, step: float = 1.0,
                      yaw_amplitude_deg: float = 6.0, beams: int = 32, cols: int = 900, noise: float = 0.01,
                      rate_hz: float = 10.0) -> Path:
    """Simulate a LiDAR drive down a street (``registration.simulate``) into a folder of clouds.

    Parameters
    ----------
    folder : path
        Created if needed; receives ``frame_000000.ply`` ..., ``poses.txt`` (KITTI, the exact
        ``T_world_sensor`` of each frame) and ``times.txt``.
    frames : int
        Number of scans.
    seed : int
        Scene and noise seed.
    step : float
        Distance driven between frames (m).
    yaw_amplitude_deg : float
        The heading swings sinusoidally with this amplitude (a gentle slalom).
    beams, cols, noise : optional
        Passed to ``simulate_lidar_scan``.
    rate_hz : float
        Frame rate written to ``times.txt``.

    Returns
    -------
    Path
        The folder.
    """
    from ..simulate import simulate_lidar_scan, street_scene

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    scene = street_scene(seed, length=max(120.0, frames * step + 60.0))
    x0 = -frames * step / 2.0
    poses, lines, times = [], [], []
    x, y = x0, 0.0
    for k in range(frames):
        yaw = math.radians(yaw_amplitude_deg) * math.sin(2 * math.pi * k / max(frames, 8))
        if k:
            x += step * math.cos(yaw)
            y += step * math.sin(yaw)
        T = np.eye(4)
        T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
        T[:2, 3] = [x, y]
        pts = simulate_lidar_scan(T, scene, beams=beams, cols=cols, noise=noise, seed=seed * 100003 + k)
        save_cloud(folder / f"frame_{k:06d}.ply", Cloud(pts), float32=True)
        T_sensor = T.copy()
        T_sensor[2, 3] += 1.8  # simulate_lidar_scan raises the sensor by its default height
        poses.append(T_sensor)
        lines.append(" ".join(f"{v:.9f}" for v in T_sensor[:3].ravel()))
        times.append(f"{k / rate_hz:.6f}")
    write_atomic(folder / "poses.txt", "\n".join(lines) + "\n")
    write_atomic(folder / "times.txt", "\n".join(times) + "\n")
    return folder


def _sim_folder(spec: dict) -> Path:
    if spec.get("path"):
        return resolve_path(spec, "path")
    sim = spec.get("simulate") or {}
    key = hashlib.sha256(json.dumps(sim, sort_keys=True).encode()).hexdigest()[:12]
    root = Path(os.environ.get("REGISTRATION_STUDY_CACHE", Path.home() / ".cache" / "registration-studies"))
    return root / f"{safe_name(spec['name'])}-{key}"  # a name is never a path (the schema refuses such names)


def _frame_files(folder: Path) -> list[Path]:
    skip = {"poses.txt", "times.txt"}
    suffixes = cloud_suffixes()  # every format load_cloud reads as a plain file, wrapped or not
    return sorted(p for p in folder.iterdir()
                  if p.is_file() and p.name not in skip and not p.name.startswith(".")
                  and p.name.lower().endswith(suffixes))


def ensure_sequence_data(spec: dict) -> dict:
    """A sequence spec with its data in place: simulates a ``folder`` with ``simulate`` when needed.

    Parameters
    ----------
    spec : dict
        A dataset of a sequence study.

    Returns
    -------
    dict
        The spec with an absolute ``path`` (for ``folder``), so that workers need not simulate.
    """
    spec = dict(spec)
    if spec.get("kind") == "folder":
        folder = _sim_folder(spec)
        if spec.get("simulate") and (not folder.is_dir() or not _frame_files(folder)):
            simulate_sequence(folder, **spec["simulate"])
        if not folder.is_dir():
            raise StudyError(f"sequence {spec['name']}: folder {folder} not found")
        spec["path"] = str(folder)
    return spec


# ----------------------------------------------------------------------------- loading
def _relative_to_first(poses: list) -> list:
    P0 = lie.inverse(poses[0])
    return [P0 @ P for P in poses]


@functools.lru_cache(maxsize=4)
def _carmen(path: str):
    return read_carmen(path)


def _n_frames(spec: dict, limit: int | None) -> int:
    n = int(spec.get("frames") or 10**9)
    return n if limit is None else min(n, int(limit))


def _load_carmen(spec: dict, limit: int | None) -> Sequence:
    scans = _carmen(str(resolve_path(spec, "log")))
    start, step = int(spec.get("start", 0)), int(spec.get("step", 1))
    sel = scans[start::step][: _n_frames(spec, limit)]
    if len(sel) < 2:
        raise StudyError(f"sequence {spec['name']}: fewer than 2 scans")
    max_range = float(spec.get("max_range", 50.0))
    frames = [scan_to_cloud(s, max_range=max_range) for s in sel]
    vox = spec.get("voxel_size")
    if vox:
        frames = [prepare(f, vox, None, f"frame {i}") for i, f in enumerate(frames)]
    odo = _relative_to_first([s.T_world_laser for s in sel])
    stamps = np.array([s.timestamp for s in sel])
    rels = []
    if spec.get("relations"):
        index = {round(s.timestamp, 6): i for i, s in enumerate(sel)}
        for r in read_relations(resolve_path(spec, "relations")):
            i, j = index.get(round(r.t1, 6)), index.get(round(r.t2, 6))
            if i is not None and j is not None:
                rels.append((i, j, r.T_t1_t2))
    return Sequence(spec["name"], frames, stamps, odo, "odometry (log)", odo, rels)


def _load_folder(spec: dict, limit: int | None) -> Sequence:
    folder = Path(spec["path"])
    files = _frame_files(folder)[: _n_frames(spec, limit)]
    if len(files) < 2:
        raise StudyError(f"sequence {spec['name']}: fewer than 2 frames in {folder}")
    if not (folder / "poses.txt").is_file():
        raise StudyError(f"sequence {spec['name']}: no poses.txt in {folder} (a reference is needed)")
    frames = [prepare(load_cloud(f), spec.get("voxel_size"), spec.get("max_range"), f.name) for f in files]
    rows = np.loadtxt(folder / "poses.txt", ndmin=2)[: len(files)]
    ref = _relative_to_first([orthonormalize(np.vstack([r.reshape(3, 4), [0, 0, 0, 1]])) for r in rows])
    if (folder / "times.txt").is_file():
        stamps = np.loadtxt(folder / "times.txt", ndmin=1)[: len(files)]
    else:
        stamps = np.arange(len(files)) / 10.0
    return Sequence(spec["name"], frames, np.asarray(stamps, float), ref, "ground truth", None, [])


_LOADERS = {"carmen": _load_carmen, "folder": _load_folder}


@functools.lru_cache(maxsize=8)
def _load_cached(spec_json: str, limit: int | None) -> Sequence:
    spec = json.loads(spec_json)
    kind = spec.get("kind")
    if kind not in _LOADERS:
        raise StudyError(f"sequence {spec.get('name')}: kind must be carmen or folder, not {kind!r}")
    return _LOADERS[kind](spec, limit)


def load_sequence(spec: dict, limit: int | None = None) -> Sequence:
    """Load and preprocess a sequence (cached per process).

    Parameters
    ----------
    spec : dict
        A dataset of a sequence study (after ``ensure_sequence_data``).
    limit : int, optional
        At most this many frames.

    Returns
    -------
    Sequence
    """
    return _load_cached(json.dumps(spec, sort_keys=True, default=str), limit)


# ----------------------------------------------------------------------------- running
def scan_to_scan(seq: Sequence, method: dict, init_mode: str, threads: int, inspector=None) -> tuple[list, dict]:
    d = seq.dim
    poses = [np.eye(d + 1)]
    prev = np.eye(d + 1)
    stats = {"n_failed": 0, "iterations": [], "quality_passed": 0}
    icp = None if "baseline" in method else ICP(our_config(method, threads), inspector=inspector)
    for k in range(1, len(seq.frames)):
        if init_mode == "odometry" and seq.odometry is not None:
            guess = lie.inverse(seq.odometry[k - 1]) @ seq.odometry[k]
        elif init_mode == "constant_velocity":
            guess = prev
        else:
            guess = np.eye(d + 1)
        guess = orthonormalize(guess)
        try:
            if icp is not None:
                if inspector is not None:  # one recording, a timeline per frame
                    inspector.start_pair(f"{method['name']}/frame{k:05d}")
                res = icp.register(seq.frames[k], seq.frames[k - 1], init=guess)
                T = res.T_target_source
                stats["iterations"].append(res.iterations)
                stats["quality_passed"] += int(res.quality.passed)
            else:
                ctx = {"threads": threads, "voxel_size": None, "perturbation": np.eye(d + 1)}
                out = run_baseline(method["baseline"], seq.frames[k], seq.frames[k - 1], guess,
                                   method.get("options") or {}, ctx)
                T = out.T
                stats["iterations"].append(out.iterations)
        except RegistrationError:
            T = guess
            stats["n_failed"] += 1
        prev = orthonormalize(T)
        poses.append(poses[-1] @ prev)
    return poses, stats


def _kiss_pipeline(seq: Sequence, method: dict, threads: int) -> tuple[list, dict]:
    from kiss_icp.kiss_icp import KissICP

    opts = dict(method.get("options") or {})
    odom = KissICP(kiss_config(opts, threads))
    poses, tilt_m, tilt_deg = [], 0.0, 0.0
    empty = np.zeros(0)
    for f in seq.frames:
        odom.register_frame(lift_points(f.points), empty)
        T, extra = project_pose(np.asarray(odom.last_pose, float), seq.dim)
        tilt_m = max(tilt_m, extra.get("out_of_plane_m", 0.0))
        tilt_deg = max(tilt_deg, extra.get("out_of_plane_deg", 0.0))
        poses.append(T)
    P0 = lie.inverse(poses[0])
    poses = [P0 @ P for P in poses]
    stats = {"n_failed": 0, "iterations": []}
    if seq.dim == 2:
        stats.update(out_of_plane_m=tilt_m, out_of_plane_deg=tilt_deg)
    return poses, stats


def _evo_trajectory(poses: list, stamps: np.ndarray):
    from evo.core.trajectory import PoseTrajectory3D

    return PoseTrajectory3D(poses_se3=[lift_pose(P) for P in poses], timestamps=np.asarray(stamps, float))


def trajectory_metrics(
    reference: list, estimate: list, stamps: np.ndarray, rpe_delta: float
) -> tuple[dict, np.ndarray]:
    """ATE after SE(3) alignment and RPE per distance, computed by evo.

    Parameters
    ----------
    reference, estimate : lists of (d+1, d+1) arrays
        Poses of the same frames.
    stamps : (N,) array
        Timestamps.
    rpe_delta : float
        RPE distance (m along the reference).

    Returns
    -------
    dict
        ``ate_rmse``, ``ate_mean``, ``ate_median``, ``ate_max`` (m), ``rpe_trans_mean`` (m),
        ``rpe_trans_pct`` (% of ``rpe_delta``), ``rpe_rot_deg_mean``, ``rpe_pairs``, ``path_length`` (m),
        as floats, and ``ate_note``: empty, or why the ATE is NaN -- the alignment is not defined
        (Umeyama's covariance is degenerate: a straight-line or motionless reference or estimate,
        about which the rotation is free).
    (N, 3) array
        The aligned estimate's positions (for plots); the estimate as it is when it cannot be aligned.
    """
    from evo.core import metrics
    from evo.core.filters import FilterException
    from evo.core.geometry import GeometryException

    ref = _evo_trajectory(reference, stamps)
    est = _evo_trajectory(estimate, stamps)
    aligned = copy.deepcopy(est)
    nan = float("nan")
    out: dict = {"path_length": float(ref.path_length), "rpe_delta_m": float(rpe_delta)}
    try:
        aligned.align(ref, correct_scale=False)
    except (GeometryException, np.linalg.LinAlgError) as exc:
        aligned = est
        out.update(ate_rmse=nan, ate_mean=nan, ate_median=nan, ate_max=nan, ate_note=_alignment_note(ref, est, exc))
    else:
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((ref, aligned))
        st = ape.get_all_statistics()
        out.update(ate_rmse=st["rmse"], ate_mean=st["mean"], ate_median=st["median"], ate_max=st["max"],
                   ate_note="")
    try:
        rt = metrics.RPE(metrics.PoseRelation.translation_part, delta=float(rpe_delta),
                         delta_unit=metrics.Unit.meters, all_pairs=True, pairs_from_reference=True)
        rt.process_data((ref, est))
        rr = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, delta=float(rpe_delta),
                         delta_unit=metrics.Unit.meters, all_pairs=True, pairs_from_reference=True)
        rr.process_data((ref, est))
        out.update(rpe_trans_mean=float(rt.get_statistic(metrics.StatisticsType.mean)),
                   rpe_rot_deg_mean=float(rr.get_statistic(metrics.StatisticsType.mean)),
                   rpe_pairs=int(len(rt.error)))
        out["rpe_trans_pct"] = 100.0 * out["rpe_trans_mean"] / float(rpe_delta)
    except (FilterException, metrics.MetricsException):
        out.update(rpe_trans_mean=float("nan"), rpe_rot_deg_mean=float("nan"), rpe_pairs=0,
                   rpe_trans_pct=float("nan"))
    return {k: v if k == "ate_note" else float(v) for k, v in out.items()}, aligned.positions_xyz


def _alignment_note(ref, est, exc: Exception) -> str:
    """Why the ATE alignment failed: a straight-line (or motionless) trajectory, or evo's message."""

    def straight(traj) -> bool:  # Umeyama needs both position sets to span a plane
        xyz = np.asarray(traj.positions_xyz, float)
        if len(xyz) < 3:
            return True
        sv = np.linalg.svd(xyz - xyz.mean(axis=0), compute_uv=False)
        return bool(sv[1] <= max(1e-12, 1e-9 * sv[0]))

    if straight(ref):
        return "alignment degenerate: straight-line trajectory"
    if straight(est):
        return "alignment degenerate: straight-line estimate"
    return f"alignment failed: {type(exc).__name__}: {exc}".splitlines()[0]


def base_row(spec: dict) -> dict:
    """A sequence run's row before it runs: identifiers, and every measured column empty."""
    ds, m = spec["dataset"], spec["method"]
    return {"run_id": spec["run_id"], "spec_hash": spec["spec_hash"], "study": spec["study"], "sequence": ds["name"],
            "method": m["name"], "method_kind": "baseline" if "baseline" in m else "ours", "order": spec["order"],
            "status": "ok", "error": "", "frames": 0, "dim": 0, "fps": float("nan"), "time_s": float("nan"),
            "n_failed": 0, "median_iterations": float("nan"), "reference": "", "n_relations": 0,
            "rel_t_err_mean": float("nan"), "rel_r_err_mean": float("nan"), "ate_note": "", "poses": [], "stamps": []}


def execute_sequence_run(spec: dict) -> dict:
    """Run one method over one sequence; the row carries the poses (for the trajectory files).

    Parameters
    ----------
    spec : dict
        ``dataset``, ``method``, ``threads``, ``limit``, ``rpe_delta`` and the run's identifiers.

    Returns
    -------
    dict
        Frames, fps, evo's ATE / RPE, relation errors, failures, status, and ``poses`` (KITTI rows)
        and ``stamps``.
    """
    ds, m = spec["dataset"], spec["method"]
    row = base_row(spec)
    try:
        seq = load_sequence(ds, spec.get("limit"))
    except Exception as exc:
        row.update(status="error", error=f"loading: {type(exc).__name__}: {exc}".splitlines()[0])
        return row
    row.update(frames=len(seq.frames), dim=seq.dim, reference=seq.reference_label)
    threads = int(spec.get("threads", 1))
    init_mode = ds.get("init") or ("odometry" if seq.odometry is not None else "constant_velocity")
    try:
        t0 = time.perf_counter()
        if m.get("baseline") == "kiss_icp":
            poses, stats = _kiss_pipeline(seq, m, threads)
        else:
            poses, stats = scan_to_scan(seq, m, init_mode, threads)
        row["time_s"] = time.perf_counter() - t0
    except Exception as exc:  # a method that fails is a result
        row.update(status="error", error=f"{type(exc).__name__}: {exc}".splitlines()[0])
        return row
    row["fps"] = len(seq.frames) / row["time_s"] if row["time_s"] > 0 else float("nan")
    its = [i for i in stats.pop("iterations") if i is not None and i >= 0]
    row["median_iterations"] = float(np.median(its)) if its else float("nan")
    row["n_failed"] = stats.pop("n_failed")
    row.update({k: float(v) for k, v in stats.items()})
    try:
        metrics_, _ = trajectory_metrics(seq.reference, poses, seq.timestamps, float(spec.get("rpe_delta", 1.0)))
    except Exception as exc:  # a metric evo cannot compute fails this run, not the study
        row.update(status="error", error=f"metrics: {type(exc).__name__}: {exc}".splitlines()[0])
        return row
    row.update(metrics_)
    if seq.relations:
        errs = [pose_error(lie.inverse(poses[i]) @ poses[j], T) for i, j, T in seq.relations]
        row.update(n_relations=len(errs), rel_t_err_mean=float(np.mean([e[0] for e in errs])),
                   rel_r_err_mean=float(np.mean([e[1] for e in errs])))
    row["poses"] = [np.asarray(lift_pose(P))[:3].ravel().round(12).tolist() for P in poses]
    row["stamps"] = [float(s) for s in seq.timestamps]
    return row


# ----------------------------------------------------------------------------- files
def _poses_from_row(flat: list) -> list:
    return [np.vstack([np.asarray(r, float).reshape(3, 4), [0, 0, 0, 1]]) for r in flat]


def write_trajectory(stem: str | Path, poses: list, stamps) -> tuple[Path, Path]:
    """Write ``<stem>.kitti`` and ``<stem>.tum`` with evo's writers, each whole or not at all.

    Parameters
    ----------
    stem : path
        Path without suffix.
    poses : list of (d+1, d+1) arrays
        Poses (2D ones lifted to z = 0).
    stamps : (N,) array
        Timestamps (TUM's first column).

    Returns
    -------
    (Path, Path)
        The KITTI and TUM files.
    """
    from evo.tools import file_interface

    traj = _evo_trajectory(poses, np.asarray(stamps, float))
    stem = Path(stem)
    kitti, tum = stem.with_name(stem.name + ".kitti"), stem.with_name(stem.name + ".tum")
    for path, writer in ((kitti, file_interface.write_kitti_poses_file),
                         (tum, file_interface.write_tum_trajectory_file)):
        buf = io.StringIO()
        writer(buf, traj)
        write_atomic(path, buf.getvalue())
    return kitti, tum


_safe = safe_name  # every name that becomes a path goes through it


def expand_sequence_runs(study: Study, limit: int | None = None, ensure_data: bool = True) -> list[dict]:
    """Every run of a sequence study (one per sequence and method) as a JSON-ready spec.

    Parameters
    ----------
    study : Study
        A loaded sequence study.
    limit : int, optional
        At most ``limit`` frames per sequence (part of the run id: a reduced study is another run).
    ensure_data : bool
        Simulate the ``folder`` sequences that need it first (``ensure_sequence_data``) and give
        the specs their absolute ``path``. Without it the specs are not runnable, but their ids and
        hashes are the same (a folder's path is not part of a run's definition).

    Returns
    -------
    list of dict
        Specs for ``execute_sequence_run``, with ``run_id``, ``spec_hash`` and ``order``
        (sequence, method).
    """
    specs = []
    for di, ds0 in enumerate(study.datasets):
        ds = ensure_sequence_data(ds0) if ensure_data else dict(ds0)
        rpe_delta = float(ds["rpe_delta"] if ds.get("rpe_delta") is not None else study.rpe_delta)
        for mi, m in enumerate(study.methods):
            rm = method_for(m, ds["name"])
            if rm is None:
                continue
            spec = {"study": study.name, "dataset": ds, "method": rm, "threads": study.threads, "limit": limit,
                    "rpe_delta": rpe_delta}
            spec["run_id"] = f"{ds['name']}|{rm['name']}|{limit if limit is not None else 'all'}"
            # the study folder and the (possibly simulated) folder's path do not define the run
            spec["spec_hash"] = spec_hash({k: v for k, v in spec.items() if k != "dataset"}
                                          | {"dataset": {a: b for a, b in ds.items() if a not in ("_base", "path")}})
            spec["order"] = [di, mi]
            specs.append(spec)
    return specs


def _write_trajectories(rows: list[dict], specs: list[dict], out: Path, limit: int | None) -> dict:
    """Trajectory files of every finished run (and each sequence's reference); the plots' inputs."""
    by_id = {s["run_id"]: s for s in specs}
    plots: dict = {}
    seqs: dict = {}
    for row in rows:
        if row["status"] != "ok":
            continue
        spec = by_id[row["run_id"]]
        name = row["sequence"]
        if name not in seqs:
            seqs[name] = load_sequence(spec["dataset"], limit)
        seq = seqs[name]
        folder = out / "trajectories" / _safe(name)
        poses = _poses_from_row(row["poses"])
        kitti, tum = write_trajectory(folder / _safe(row["method"]), poses, row["stamps"])
        row["kitti_path"] = str(kitti.relative_to(out))
        row["tum_path"] = str(tum.relative_to(out))
        if name not in plots:
            write_trajectory(folder / "reference", seq.reference, seq.timestamps)
            ref_xyz = np.array([lift_pose(P)[:3, 3] for P in seq.reference])
            plots[name] = (ref_xyz, seq.reference_label, {})
        _, aligned = trajectory_metrics(seq.reference, poses, seq.timestamps, spec["rpe_delta"])
        plots[name][2][row["method"]] = aligned
    return plots


def run_sequences(study: Study, output_dir: str | Path, limit: int | None = None, workers: int | None = None,
                  scheduler=None, progress: bool = True):
    """Run a sequence study, resuming from ``output_dir/runs.jsonl``; write trajectories and the report.

    Parameters
    ----------
    study : Study
        A loaded study with ``kind: sequence`` (``registration.studies.schema.load_study``).
    output_dir : path
        Output folder.
    limit : int, optional
        At most ``limit`` frames per sequence.
    workers, scheduler, progress
        As for ``registration.studies.engine.execute_all``: one task per (sequence, method).

    Returns
    -------
    pandas.DataFrame
        One row per (sequence, method), sorted, without the poses; ``attrs`` holds ``executed`` and
        ``reused``.

    Raises
    ------
    StudyError
        For a pairs study; when another study is writing ``output_dir``; or when a reduced run
        (``limit``) would overwrite the report of a fuller one there.
    """
    import pandas as pd

    from .report import write_sequence_report

    if study.kind != "sequence":
        raise StudyError(f"{study.path}: not a sequence study (kind: {study.kind})")
    out = Path(output_dir)
    with output_lock(out):  # held until the trajectories and the report are written: one study per folder
        specs = expand_sequence_runs(study, limit)
        fuller = None if limit is None else expand_sequence_runs(study, None, ensure_data=False)
        rows, n_done, n_todo = resume_and_execute(specs, execute_sequence_run, out, workers, scheduler, progress,
                                                  study.name, empty_row=base_row, required=REQUIRED_COLUMNS,
                                                  fuller=fuller)
        rows.sort(key=lambda r: tuple(r["order"]))
        plots = _write_trajectories(rows, specs, out, limit)
        df = pd.DataFrame([{k: v for k, v in r.items() if k not in ("poses", "stamps", "order")} for r in rows])
        df.attrs.update(executed=n_todo, reused=n_done)
        write_sequence_report(df, study, out, plots, limit=limit)
    return df
