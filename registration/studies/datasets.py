"""Datasets of a study: scan pairs with ground truth, loaded and preprocessed the same way for every method.

A dataset is a mapping in the study YAML with a ``name``, a ``kind`` and the keys of that kind
(checked by the models of ``registration.studies.schema``); relative paths are relative to the study
file's folder.

Kinds of pair datasets
----------------------
``pair``
    ``source``, ``target``: any file ``registration.io.load_cloud`` reads (``.ply``, ``.pcd``,
    ``.ply.xz``, ...); ``truth``: a text file with the 4x4 (3x3 in 2D) ``T_target_source``, or the
    matrix inline as a list of rows.
``bunny_conf``
    The Stanford scans: ``conf`` (``bun.conf``), ``source`` and ``target`` (``bunXXX.ply[.xz]``).
    A ``bmesh NAME tx ty tz qx qy qz qw`` line gives ``x_bun000 = R(q)^T x_scan + t`` (the conjugate
    quaternion: registration/resources/data/README), so ``T_target_source = P_target^-1 @ P_source`` with
    ``P = [[R(q)^T, t], [0, 1]]``.
``relations``
    A CARMEN log (``log``) and a relations file (``relations``, Kümmerle et al. 2009): one pair per
    relation ``(t1, t2)`` with ``t2 - t1 <= max_dt``, every ``every``-th one; the scan at ``t2`` is
    the source, the scan at ``t1`` the target, the relation is the ground truth and the odometry
    ``T_odo = T_world_laser(t1)^-1 @ T_world_laser(t2)`` is kept as an alternative nominal pose.
``simulated_pair``
    ``registration.simulate.lidar_pair(seed, beams, cols, motion)``: exact ground truth, for tests.
``simulated_objects``
    Turntable scans of random objects (``registration.simulate.objects``, like the Stanford scans):
    ``objects`` (object seeds, or a count: ``seed``, ``seed + 1``, ...), ``views`` (``[azimuth,
    elevation]`` in degrees; default ``DEFAULT_VIEWS``: eight 45 deg apart at elevation 0 and two at
    +40 deg), ``pairs`` (``neighbours``: each view with the views within ``max_view_angle`` deg,
    default 60, both directions; or ``all``), ``min_overlap`` (default 0.3: pairs below it are
    left out; the overlap of ``scan_overlap``, on the noise-free scans), and the scanner's
    ``distance``, ``spacing`` and ``noise`` (m). Ids ``obj7:a045e00->a000e00`` (source -> target).
``simulated_rooms``
    Depth frames or fused fragments in random furnished rooms (``registration.simulate.rooms``,
    like 3DMatch): ``rooms`` (room seeds, or a count), ``pairs_per_room`` (default 4), ``sensor``
    (``frame`` or ``fragment``), ``overlap`` (``[lo, hi]``, default ``[0.3, 0.6]``: each pair's
    cameras are drawn until its overlap falls in it), ``width``, ``height``, ``n_frames`` and
    ``fusion_voxel`` of the sensor. Ids ``room3:p2`` (the third pair of room 3).

Common keys
-----------
``init``
    ``truth`` (default) or ``odometry`` (``relations`` only) or ``identity``: the nominal pose the
    perturbations are applied to.
``voxel_size``
    Voxel downsampling (m) applied once, before any method sees the clouds (None: none; 2D scans keep
    their beam order only without it).
``max_range``
    Points farther than this from their sensor are dropped first (m).
``levels``, ``success``
    Per-dataset replacements of the study's perturbation levels and success thresholds (object-scale
    data need other magnitudes than street-scale data).
``diagnostics``
    The configuration (``{config: preset, ...options}``) with which the common quality verdict and
    degeneracy figures are computed at every method's final pose (default: ``point_to_line`` in 2D,
    ``point_to_plane`` in 3D).

Preprocessing shared by all methods (``prepare``): invalid points (NaN/inf, exact zeros) are dropped
with ``registration.preprocess.drop_invalid``, far points cropped, then the voxel filter applied.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .. import lie
from ..io import load_cloud, read_carmen, read_relations, scan_to_cloud
from ..preprocess import crop_range, drop_invalid, voxel_downsample
from ..types import Cloud, RegistrationError

__all__ = ["PAIR_KINDS", "Pair", "bunny_conf_poses", "load_pair", "pair_ids", "prepare", "resolve_path"]

PAIR_KINDS = ("pair", "bunny_conf", "relations", "simulated_pair", "simulated_objects", "simulated_rooms")


@dataclass(frozen=True, eq=False)
class Pair:
    """One scan pair with its ground truth.

    Attributes
    ----------
    id : str
        Identifier within its dataset (stable: run ids are built from it).
    source, target : Cloud
        The clouds, already preprocessed (``prepare``) when they come from ``load_pair``.
    T_truth : (d+1, d+1) array
        Ground-truth ``T_target_source``.
    T_nominal : (d+1, d+1) array
        The pose the perturbations are applied to (truth, odometry or identity).
    meta : dict
        Dataset-specific facts (timestamps, point counts before preprocessing), JSON-ready.
    """

    id: str
    source: Cloud
    target: Cloud
    T_truth: np.ndarray
    T_nominal: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def dim(self) -> int:
        """Spatial dimension (2 or 3)."""
        return self.source.dim


def resolve_path(spec: dict, key: str) -> Path:
    """``spec[key]`` as a path, relative paths taken from the study folder (``spec["_base"]``)."""
    p = Path(str(spec[key]))
    if not p.is_absolute():
        p = Path(spec.get("_base", ".")) / p
    return p


def _truth_matrix(spec: dict) -> np.ndarray:
    t = spec["truth"]
    if isinstance(t, list):
        T = np.asarray(t, dtype=float)
    else:
        T = np.loadtxt(resolve_path(spec, "truth"), ndmin=2)
    if not lie.is_rigid(T, atol=1e-4):
        raise RegistrationError(f"dataset {spec['name']}: truth is not a rigid transform")
    return T


def bunny_conf_poses(conf: Path) -> dict[str, np.ndarray]:
    """Scan poses ``P`` (``x_bun000 = P @ x_scan``) of a Stanford ``bun.conf``, keyed by scan name."""
    poses = {}
    for line in Path(conf).read_text().splitlines():
        p = line.split()
        if p and p[0] == "bmesh":
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat(np.array(p[5:9], float)).as_matrix().T
            T[:3, 3] = np.array(p[2:5], float)
            poses[p[1].removesuffix(".ply")] = T
    return poses


def _scan_name(path: Path) -> str:
    name = path.name
    for suf in (".xz", ".gz", ".bz2", ".ply"):
        name = name.removesuffix(suf)
    return name


@functools.lru_cache(maxsize=8)
def _log(path: str):
    scans = read_carmen(path)
    return scans, {round(s.timestamp, 6): s for s in scans}


@functools.lru_cache(maxsize=8)
def _relations(spec_json: str) -> list:
    spec = json.loads(spec_json)
    _, by_ts = _log(str(resolve_path(spec, "log")))
    max_dt = float(spec.get("max_dt", 5.0))
    min_dt = float(spec.get("min_dt", 0.0))
    rels = [r for r in read_relations(resolve_path(spec, "relations")) if min_dt < r.t2 - r.t1 <= max_dt]
    rels = [r for r in rels if round(r.t1, 6) in by_ts and round(r.t2, 6) in by_ts]
    return rels[:: int(spec.get("every", 1))]


def _key(spec: dict) -> str:
    return json.dumps(spec, sort_keys=True, default=str)


def _seeds(spec: dict, key: str) -> list[int]:
    """The object or room seeds of a simulated dataset: a list, or a count from ``seed`` on."""
    v, first = spec.get(key, 3), int(spec.get("seed", 0))
    return [int(x) for x in v] if isinstance(v, list) else list(range(first, first + int(v)))


def _object_views(spec: dict) -> list[tuple[float, float]]:
    from ..simulate.objects import DEFAULT_VIEWS

    return [(float(a), float(e)) for a, e in (spec.get("views") or DEFAULT_VIEWS)]


def _scanner(spec: dict) -> dict:
    return {"distance": float(spec.get("distance", 0.6)), "spacing": float(spec.get("spacing", 0.0005)),
            "noise": float(spec.get("noise", 0.0001))}


@functools.lru_cache(maxsize=4)
def _object_scans(seed: int, views: tuple, scanner_json: str) -> list:
    from ..simulate.objects import object_views

    return object_views(seed, list(views), **json.loads(scanner_json))


@functools.lru_cache(maxsize=8)
def _object_pairs(spec_json: str) -> dict[str, tuple[int, int, int, float]]:
    """``{pair id: (object seed, source view index, target view index, overlap)}`` of the pairs kept."""
    from ..simulate.objects import scan_overlap, view_label, view_pairs

    spec = json.loads(spec_json)
    views, scanner = _object_views(spec), _scanner(spec)
    pairs = view_pairs(views, spec.get("pairs", "neighbours"), float(spec.get("max_view_angle", 60.0)))
    labels = [view_label(v) for v in views]
    if len(set(labels)) != len(labels):
        raise RegistrationError(f"dataset {spec.get('name')}: two views have the same label ({', '.join(labels)})")
    out = {}
    for seed in _seeds(spec, "objects"):
        scans = _object_scans(seed, tuple(views), json.dumps(scanner, sort_keys=True))
        for i, j in pairs:
            T = lie.inverse(scans[j][2]) @ scans[i][2]
            ov = scan_overlap(scans[i][1], scans[j][1], T, scanner["spacing"])
            if ov >= float(spec.get("min_overlap", 0.3)):
                out[f"obj{seed}:{labels[i]}->{labels[j]}"] = (seed, i, j, ov)
    return out


def _objects_pair(spec: dict, pair_id: str):
    entry = _object_pairs(_key(spec)).get(pair_id)
    if entry is None:
        raise RegistrationError(f"dataset {spec.get('name')}: no pair {pair_id!r}")
    seed, i, j, ov = entry
    views, scanner = _object_views(spec), _scanner(spec)
    scans = _object_scans(seed, tuple(views), json.dumps(scanner, sort_keys=True))
    T = lie.inverse(scans[j][2]) @ scans[i][2]
    meta = {"object": seed, "view_source": list(views[i]), "view_target": list(views[j]), "overlap": ov}
    return Cloud(scans[i][0]), Cloud(scans[j][0]), T, None, meta


def _rooms_pair(spec: dict, pair_id: str):
    from ..simulate.rooms import draw_room_pair

    room, _, index = pair_id.removeprefix("room").partition(":p")
    if pair_id not in pair_ids(spec):
        raise RegistrationError(f"dataset {spec.get('name')}: no pair {pair_id!r}")
    lo, hi = (float(v) for v in spec.get("overlap", (0.3, 0.6)))
    kw = {k: spec[k] for k in ("width", "height", "n_frames") if k in spec}
    if "fusion_voxel" in spec:
        kw["voxel"] = float(spec["fusion_voxel"])
    pair = draw_room_pair(int(room), spec.get("sensor", "frame"), (lo, hi), index=int(index), **kw)
    meta = {"room": int(room), "overlap": pair.overlap, "T_world_source": pair.T_world_source.tolist(),
            "T_world_target": pair.T_world_target.tolist()}
    return Cloud(pair.source), Cloud(pair.target), pair.T_target_source, None, meta


def pair_ids(spec: dict) -> list[str]:
    """Identifiers of the pairs of a pair dataset, in their stable order."""
    kind = spec.get("kind", "pair")
    if kind == "relations":
        return [f"{r.t1:.6f}-{r.t2:.6f}" for r in _relations(_key(spec))]
    if kind == "simulated_pair":
        return [f"sim{int(spec.get('seed', 0))}"]
    if kind == "simulated_objects":
        return list(_object_pairs(_key(spec)))
    if kind == "simulated_rooms":
        return [f"room{r}:p{k}" for r in _seeds(spec, "rooms") for k in range(int(spec.get("pairs_per_room", 4)))]
    if kind in PAIR_KINDS:
        return [_scan_name(resolve_path(spec, "source")) + "->" + _scan_name(resolve_path(spec, "target"))]
    raise RegistrationError(f"dataset {spec.get('name')}: unknown kind {kind!r} (one of {', '.join(PAIR_KINDS)})")


def _raw_pair(spec: dict, pair_id: str) -> tuple[Cloud, Cloud, np.ndarray, np.ndarray | None, dict]:
    kind = spec.get("kind", "pair")
    if kind == "pair":
        src, tgt = load_cloud(resolve_path(spec, "source")), load_cloud(resolve_path(spec, "target"))
        return src, tgt, _truth_matrix(spec), None, {}
    if kind == "bunny_conf":
        poses = bunny_conf_poses(resolve_path(spec, "conf"))
        sp, tp = resolve_path(spec, "source"), resolve_path(spec, "target")
        T = lie.inverse(poses[_scan_name(tp)]) @ poses[_scan_name(sp)]
        return load_cloud(sp), load_cloud(tp), T, None, {}
    if kind == "simulated_pair":
        from ..simulate import lidar_pair

        kw = {k: spec[k] for k in ("beams", "cols", "noise") if k in spec}
        if "motion" in spec:
            kw["motion"] = tuple(float(v) for v in spec["motion"])
        src, tgt, T = lidar_pair(seed=int(spec.get("seed", 0)), **kw)
        return Cloud(src), Cloud(tgt), T, None, {}
    if kind == "simulated_objects":
        return _objects_pair(spec, pair_id)
    if kind == "simulated_rooms":
        return _rooms_pair(spec, pair_id)
    if kind == "relations":
        _, by_ts = _log(str(resolve_path(spec, "log")))
        rel = next(r for r in _relations(_key(spec)) if f"{r.t1:.6f}-{r.t2:.6f}" == pair_id)
        s1, s2 = by_ts[round(rel.t1, 6)], by_ts[round(rel.t2, 6)]
        max_range = float(spec.get("max_range", 50.0))
        T_odo = lie.inverse(s1.T_world_laser) @ s2.T_world_laser
        meta = {"t1": rel.t1, "t2": rel.t2}
        return scan_to_cloud(s2, max_range=max_range), scan_to_cloud(s1, max_range=max_range), rel.T_t1_t2, T_odo, meta
    raise RegistrationError(f"dataset {spec.get('name')}: unknown kind {kind!r}")


def prepare(cloud: Cloud, voxel_size: float | None, max_range: float | None, name: str) -> Cloud:
    """The preprocessing every method of a study shares: drop invalid points, crop, voxel filter.

    Parameters
    ----------
    cloud : Cloud
        Raw cloud.
    voxel_size : float or None
        Voxel filter (m); None or 0 keeps every point (and a 2D scan's beam order).
    max_range : float or None
        Drop points farther than this from the sensor (m).
    name : str
        For error messages.

    Returns
    -------
    Cloud
    """
    cloud, _ = drop_invalid(cloud, name, cloud.dim + 1)
    if max_range is not None:
        cloud, _ = crop_range(cloud, 0.0, float(max_range))
    if voxel_size:
        cloud = voxel_downsample(cloud, float(voxel_size))
    return cloud


@functools.lru_cache(maxsize=64)
def _load_pair_cached(spec_json: str, pair_id: str) -> Pair:
    spec = json.loads(spec_json)
    src, tgt, T_truth, T_odo, meta = _raw_pair(spec, pair_id)
    meta = {**meta, "n_source_raw": len(src), "n_target_raw": len(tgt)}
    vox = spec.get("voxel_size")
    rng = None if spec.get("kind") == "relations" else spec.get("max_range")  # relations: the no-return range
    src = prepare(src, vox, rng, "source")
    tgt = prepare(tgt, vox, rng, "target")
    init = spec.get("init", "truth")
    if init == "truth":
        T_nom = T_truth
    elif init == "odometry":
        if T_odo is None:
            raise RegistrationError(f"dataset {spec['name']}: init=odometry needs a relations dataset")
        T_nom = T_odo
    elif init == "identity":
        T_nom = np.eye(T_truth.shape[0])
    else:
        raise RegistrationError(f"dataset {spec['name']}: init must be truth, odometry or identity, not {init!r}")
    if T_odo is not None:
        meta["T_odometry"] = T_odo.tolist()
    return Pair(pair_id, src, tgt, np.asarray(T_truth, float), np.asarray(T_nom, float), meta)


def load_pair(spec: dict, pair_id: str) -> Pair:
    """Load and preprocess one pair of a dataset (cached per process: workers load each pair once).

    Parameters
    ----------
    spec : dict
        The dataset (a mapping of the study file, with ``_base``).
    pair_id : str
        One of ``pair_ids(spec)``.

    Returns
    -------
    Pair
    """
    return _load_pair_cached(_key(spec), pair_id)
