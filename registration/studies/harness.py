"""Comparison studies: a grid of datasets x methods x initial perturbations, run, recorded and resumable.

A study is a YAML file (see ``studies/*.yaml``)::

    name: pairs_3d
    kind: pairs                # or "sequence" (registration.studies.sequences)
    seed: 0                    # every initial guess derives from it (perturb.run_seed)
    samples: 10                # initial guesses per pair and level
    threads: 1                 # threads per run, for every library
    levels:                    # Pomerleau et al. 2013: fixed magnitudes, random directions
      easy:   {translation: 0.1, rotation_deg: 2}
      medium: {translation: 0.5, rotation_deg: 10}
      hard:   {translation: 1.0, rotation_deg: 20}
    success: {t_ok: 0.2, r_ok: 2.0}   # a run succeeds with t_err < t_ok (m) and r_err < r_ok (deg)
    datasets: [...]            # registration.studies.datasets
    methods:
      - {name: ours-p2plane, config: point_to_plane}                 # any preset + options
      - {name: ours-p2plane-o3d, config: point_to_plane, backend: open3d}
      - {name: kiss-icp, baseline: kiss_icp, options: {...}}         # registration.studies.baselines
      - name: ours-robust
        config: point_to_plane_robust
        by_dataset:            # per-dataset replacements (fnmatch patterns on the dataset name)
          "bun*": {config: partial_overlap_3d, options: {max_iterations: 100}}

A method may also name ``datasets: [patterns]`` to run on those only, or ``skip: true`` in a
``by_dataset`` entry. Top-level keys starting with ``x-`` are ignored (they hold YAML anchors).

Each run (dataset, pair, level, sample, method) has a ``run_id``; its initial guess is
``T_nominal @ D`` with ``D`` drawn from ``run_seed(seed, dataset, pair, level, sample)``: the same
for every method. A run records the translation / rotation error against the ground truth
(``registration.evaluation.pose_error``), iterations, time, convergence, and -- for every method
alike -- the quality-gate verdict and degeneracy figures of our diagnostics at the method's final
pose with the dataset's ``diagnostics`` configuration (our methods also keep their own verdict in
the ``own_*`` columns). A run that raises records ``status="error"`` and the message; the study
goes on.

Finished runs are appended to ``<output>/runs.jsonl`` one line each, keyed by ``run_id`` and the
hash of everything that defines the run; a later call skips them (an interrupted study resumes).
Runs execute in a local process pool (``workers``), in this process (``workers=1``), or on a Dask
distributed cluster (``scheduler=ADDRESS``); the table is sorted, so it is identical either way
apart from the timing columns (``TIMING_COLUMNS``).
"""

from __future__ import annotations

import copy
import fnmatch
import functools
import hashlib
import json
import os
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from ..config import resolve_config
from ..evaluation import pose_error
from ..icp import ICP
from ..icp.loop import LevelOutcome
from ..types import RegistrationError
from .baselines import BASELINES, orthonormalize, run_baseline
from .datasets import PAIR_DATASET_KEYS, check_dataset, load_pair, pair_ids
from .perturb import Level, parse_levels, perturbation, run_seed

__all__ = [
    "Study",
    "StudyError",
    "TIMING_COLUMNS",
    "diagnose_at",
    "execute_run",
    "expand_runs",
    "load_study",
    "run_study",
]

TIMING_COLUMNS = ("time_s", "diag_time_s", "fps")
RESULTS_FILE = "runs.jsonl"

_STUDY_KEYS = {"name", "kind", "description", "seed", "samples", "threads", "levels", "success", "datasets",
               "methods", "rpe_delta", "diagnostics"}
_METHOD_KEYS = {"name", "variant", "config", "backend", "baseline", "options", "by_dataset", "datasets",
                "description", "skip"}
_OVERRIDE_KEYS = {"variant", "config", "backend", "options", "skip"}


class StudyError(RegistrationError):
    """A study file that cannot be run (one-line message naming the problem)."""


@dataclass
class Study:
    """A parsed study file.

    Attributes
    ----------
    path : Path
        The YAML file.
    name, kind : str
        The study's name (output folder) and ``pairs`` or ``sequence``.
    seed, samples, threads : int
        Base seed, initial guesses per pair and level, threads per run.
    levels : list of Level
        Perturbation levels, by increasing magnitude.
    success : dict
        ``{"t_ok": m, "r_ok": deg}``.
    datasets, methods : list of dict
        As in the file, dataset paths made absolute through ``_base``.
    raw : dict
        The whole file.
    """

    path: Path
    name: str
    kind: str
    seed: int
    samples: int
    threads: int
    levels: list[Level]
    success: dict
    datasets: list[dict]
    methods: list[dict]
    raw: dict = field(default_factory=dict)


def load_study(path: str | Path) -> Study:
    """Read and check a study file.

    Parameters
    ----------
    path : path
        The YAML file (``studies/*.yaml``); relative dataset paths are taken from its folder.

    Returns
    -------
    Study

    Raises
    ------
    StudyError
        Missing file, invalid YAML, unknown keys, duplicate names, a method that is neither ours nor
        a known baseline, or a configuration that does not validate.
    """
    p = Path(path)
    if not p.is_file():
        raise StudyError(f"{path}: study file not found")
    try:
        raw = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as exc:
        raise StudyError(f"{p}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(raw, dict):
        raise StudyError(f"{p}: a study file holds a mapping")
    unknown = {k for k in raw if not str(k).startswith("x-")} - _STUDY_KEYS  # x-...: YAML anchors
    if unknown:
        raise StudyError(f"{p}: unknown key(s) {', '.join(sorted(unknown))}")
    kind = raw.get("kind", "pairs")
    if kind not in ("pairs", "sequence"):
        raise StudyError(f"{p}: kind must be pairs or sequence, not {kind!r}")
    base = str(p.resolve().parent)
    datasets = [dict(d, _base=base) for d in raw.get("datasets") or []]
    methods = [dict(m) for m in raw.get("methods") or []]
    if not datasets or not methods:
        raise StudyError(f"{p}: a study needs datasets and methods")
    for what, items in (("dataset", datasets), ("method", methods)):
        names = [it.get("name") for it in items]
        if any(not isinstance(n, str) or not n or "|" in n for n in names):
            raise StudyError(f"{p}: every {what} needs a name (a string without '|')")
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise StudyError(f"{p}: duplicate {what} name(s) {', '.join(sorted(dup))}")
    for m in methods:
        bad = set(m) - _METHOD_KEYS
        if bad:
            raise StudyError(f"{p}: method {m['name']}: unknown key(s) {', '.join(sorted(bad))}")
        if "baseline" in m and m["baseline"] not in BASELINES:
            raise StudyError(f"{p}: method {m['name']}: unknown baseline {m['baseline']!r} "
                             f"(one of {', '.join(BASELINES)})")
        for pattern, over in (m.get("by_dataset") or {}).items():
            bad = set(over or {}) - _OVERRIDE_KEYS
            if bad:
                raise StudyError(f"{p}: method {m['name']}, by_dataset {pattern!r}: unknown key(s) "
                                 f"{', '.join(sorted(bad))}")
    try:
        levels = parse_levels(raw.get("levels") or {"none": {"translation": 0.0, "rotation_deg": 0.0}})
    except ValueError as exc:
        raise StudyError(f"{p}: {exc}") from None
    success = {"t_ok": 0.1, "r_ok": 1.0, **(raw.get("success") or {})}
    study = Study(
        path=p, name=str(raw.get("name") or p.stem), kind=kind, seed=int(raw.get("seed", 0)),
        samples=int(raw.get("samples", 5)), threads=int(raw.get("threads", 1)), levels=levels,
        success=success, datasets=datasets, methods=methods, raw=raw,
    )
    if kind == "pairs":
        kinds = PAIR_DATASET_KEYS
    else:
        from .sequences import SEQUENCE_DATASET_KEYS as kinds
    for ds in datasets:
        try:
            check_dataset(ds, kinds)
        except RegistrationError as exc:
            raise StudyError(f"{p}: {exc}") from None
        for m in methods:
            rm = method_for(m, ds["name"])
            if rm is not None and "baseline" not in rm:
                try:
                    our_config(rm, study.threads)
                except RegistrationError as exc:
                    raise StudyError(f"{p}: method {m['name']} on {ds['name']}: {exc}") from None
    return study


def method_for(method: dict, dataset: str) -> dict | None:
    """The method as it runs on ``dataset`` (``by_dataset`` overrides applied), or None when skipped.

    Parameters
    ----------
    method : dict
        A method of the study file.
    dataset : str
        The dataset's name, matched against the ``datasets`` filter and ``by_dataset`` patterns.

    Returns
    -------
    dict or None
        The resolved method (``options`` merged), None when the method does not run on the dataset.
    """
    pats = method.get("datasets")
    if pats and not any(fnmatch.fnmatchcase(dataset, pt) for pt in pats):
        return None
    m = {k: copy.deepcopy(v) for k, v in method.items() if k not in ("by_dataset", "datasets", "description")}
    m["options"] = dict(m.get("options") or {})
    for pattern, over in (method.get("by_dataset") or {}).items():
        if fnmatch.fnmatchcase(dataset, pattern):
            over = dict(over or {})
            m["options"].update(over.pop("options", None) or {})
            m.update(over)
    if m.get("skip"):
        return None
    m.pop("skip", None)
    return m


def our_config(method: dict, threads: int):
    """The ``ICPConfig`` of one of our methods (preset + variant + backend + options; ``threads`` set).

    Cached per process (a preset file is read once, not once per run).
    """
    return _our_config_cached(json.dumps(method, sort_keys=True, default=str), int(threads))


@functools.lru_cache(maxsize=256)
def _our_config_cached(method_json: str, threads: int):
    method = json.loads(method_json)
    over = dict(method.get("options") or {})
    if method.get("backend"):
        over["backend"] = method["backend"]
    over.setdefault("threads", threads)
    return resolve_config(variant=method.get("variant"), config=method.get("config"), **over)


def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _dataset_levels(study: Study, ds: dict) -> list[Level]:
    if ds.get("levels"):
        try:
            return parse_levels(ds["levels"])
        except ValueError as exc:
            raise StudyError(f"dataset {ds['name']}: {exc}") from None
    return study.levels


def expand_runs(study: Study, limit: int | None = None) -> list[dict]:
    """Every run of a pairs study as a JSON-ready spec, in the table's order.

    Parameters
    ----------
    study : Study
        The parsed study.
    limit : int, optional
        At most ``limit`` pairs per dataset and ``limit`` samples per level (a reduced study whose
        runs are a subset of the full study's, with the same ids and initial guesses).

    Returns
    -------
    list of dict
        Specs for ``execute_run``; each has ``run_id``, ``spec_hash`` and an ``order`` key.
    """
    runs = []
    n_samples = study.samples if limit is None else min(study.samples, int(limit))
    for di, ds in enumerate(study.datasets):
        ids = pair_ids(ds)
        if limit is not None:
            ids = ids[: int(limit)]
        levels = _dataset_levels(study, ds)
        success = {**study.success, **(ds.get("success") or {})}
        for pi, pid in enumerate(ids):
            for li, lv in enumerate(levels):
                for k in range(n_samples):
                    seed = run_seed(study.seed, ds["name"], pid, lv.name, k)
                    for mi, m in enumerate(study.methods):
                        rm = method_for(m, ds["name"])
                        if rm is None:
                            continue
                        spec = {
                            "study": study.name,
                            "dataset": ds,
                            "pair": pid,
                            "level": {"name": lv.name, "translation": lv.translation, "rotation_deg": lv.rotation_deg},
                            "sample": k,
                            "seed": seed,
                            "method": rm,
                            "threads": study.threads,
                            "success": success,
                        }
                        spec["run_id"] = "|".join([ds["name"], pid, lv.name, str(k), rm["name"]])
                        spec["spec_hash"] = _hash({k2: v for k2, v in spec.items() if k2 != "dataset"}
                                                  | {"dataset": {a: b for a, b in ds.items() if a != "_base"}})
                        spec["order"] = [di, pi, mi, li, k]
                        runs.append(spec)
    return runs


# ----------------------------------------------------------------------------- one run
class _AtPose:
    """A 'backend' that leaves the pose where it is: our diagnostics at a given pose."""

    @staticmethod
    def run_level(icp, level_index, level, source, target, T):
        return LevelOutcome(T=T, stop_reason="step_size", records=[], iterations=0)


def diagnose_at(source, target, T: np.ndarray, config) -> object:
    """Our ``Result`` diagnostics (fitness, RMSE, Hessian, degeneracy, quality verdict) at pose ``T``.

    The loop runs with a backend that does not move the pose, so the diagnostics are exactly those
    our loop computes at its own final pose, for any method's estimate.

    Parameters
    ----------
    source, target : Cloud
        The pair's (preprocessed) clouds.
    T : (d+1, d+1) array
        The estimate ``T_target_source`` to diagnose.
    config : ICPConfig
        Variant, gate and quality thresholds of the diagnostics (a single level).

    Returns
    -------
    Result
        With ``iterations = 0`` and ``T_target_source`` equal to ``T`` (orthonormalised).
    """
    icp = ICP(config)
    icp.backend = _AtPose
    return icp.register(source, target, init=orthonormalize(T))


def _diag_config(ds: dict, dim: int, threads: int):
    return _diag_config_cached(json.dumps(ds.get("diagnostics") or {}, sort_keys=True), dim, threads)


@functools.lru_cache(maxsize=64)
def _diag_config_cached(spec_json: str, dim: int, threads: int):
    spec = json.loads(spec_json)
    variant = spec.pop("variant", None)
    config = spec.pop("config", None)
    if variant is None and config is None:
        variant = "point_to_line" if dim == 2 else "point_to_plane"
    spec.update(voxel_size=None, pyramid=None, backend="native", threads=threads)
    return resolve_config(variant=variant, config=config, **spec)


def _finite_or_inf(x) -> float:
    x = float(x)
    return x if np.isfinite(x) else float("inf")


def _base_row(spec: dict) -> dict:
    """A run's row before it runs: identifiers, and every measured column empty."""
    ds, m, lv = spec["dataset"], spec["method"], spec["level"]
    return {
        "run_id": spec["run_id"], "spec_hash": spec["spec_hash"], "study": spec["study"],
        "dataset": ds["name"], "pair": spec["pair"], "method": m["name"],
        "method_kind": "baseline" if "baseline" in m else "ours",
        "variant": m.get("baseline") or m.get("variant") or m.get("config"),
        "backend": m.get("baseline") or m.get("backend", "native"),
        "config": m.get("config"), "level": lv["name"], "level_translation": lv["translation"],
        "level_rotation_deg": lv["rotation_deg"], "sample": spec["sample"], "seed": spec["seed"],
        "t_ok": spec["success"]["t_ok"], "r_ok": spec["success"]["r_ok"], "order": spec["order"],
        "status": "ok", "error": "", "t_err": float("nan"), "r_err_deg": float("nan"), "success": False,
        "init_t_err": float("nan"), "init_r_err_deg": float("nan"), "iterations": -1, "converged": None,
        "stop_reason": "", "time_s": float("nan"), "diag_time_s": float("nan"), "quality_passed": None,
        "quality_reasons": "", "condition_number": float("nan"), "n_degenerate": -1, "fitness": float("nan"),
        "inlier_rmse": float("nan"), "own_quality_passed": None, "own_condition_number": float("nan"),
        "own_n_degenerate": -1, "n_source": -1, "n_target": -1, "T_est": "", "extras": "{}",
    }


def initial_guess(spec: dict, pair) -> tuple[np.ndarray, np.ndarray]:
    """The run's perturbation ``D`` and initial guess ``T_nominal @ D`` (orthonormalised)."""
    lv = spec["level"]
    D = perturbation(pair.dim, Level(lv["name"], lv["translation"], lv["rotation_deg"]), spec["seed"])
    return D, orthonormalize(pair.T_nominal @ D)


def execute_run(spec: dict) -> dict:
    """Run one registration of a study and return its table row (picklable; runs in any worker).

    Parameters
    ----------
    spec : dict
        One element of ``expand_runs``.

    Returns
    -------
    dict
        The row: identifiers, initial and final errors, success, iterations, time, convergence,
        quality verdict and degeneracy figures, status and error message.
    """
    ds, m = spec["dataset"], spec["method"]
    row = _base_row(spec)
    try:
        pair = load_pair(ds, spec["pair"])
    except Exception as exc:  # recorded, the study goes on
        row.update(status="error", error=f"loading: {type(exc).__name__}: {exc}".splitlines()[0])
        return row
    dim = pair.dim
    D, init = initial_guess(spec, pair)
    row["init_t_err"], row["init_r_err_deg"] = pose_error(init, pair.T_truth)
    row["n_source"], row["n_target"] = len(pair.source), len(pair.target)
    threads = int(spec.get("threads", 1))
    try:
        if "baseline" in m:
            ctx = {"threads": threads, "voxel_size": ds.get("voxel_size"), "perturbation": D}
            t0 = time.perf_counter()
            out = run_baseline(m["baseline"], pair.source, pair.target, init, m.get("options") or {}, ctx)
            row["time_s"] = time.perf_counter() - t0
            T_est = out.T
            row.update(iterations=out.iterations, converged=out.converged, extras=json.dumps(out.extras))
        else:
            cfg = our_config(m, threads)
            t0 = time.perf_counter()
            res = ICP(cfg).register(pair.source, pair.target, init=init)
            row["time_s"] = time.perf_counter() - t0
            T_est = res.T_target_source
            row.update(
                iterations=res.iterations, converged=bool(res.converged), stop_reason=res.stop_reason,
                own_quality_passed=bool(res.quality.passed), own_condition_number=_finite_or_inf(res.condition_number),
                own_n_degenerate=int(res.degenerate_directions.shape[0]), extras=json.dumps(res.extras),
            )
    except Exception as exc:  # a method that fails is a result, not a crash
        msg = f"{type(exc).__name__}: {exc}".splitlines()[0]
        if not isinstance(exc, RegistrationError):
            msg += " @ " + traceback.extract_tb(exc.__traceback__)[-1].name
        row.update(status="error", error=msg)
        return row
    te, re = pose_error(T_est, pair.T_truth)
    row.update(t_err=te, r_err_deg=re, success=bool(te < row["t_ok"] and re < row["r_ok"]),
               T_est=json.dumps(np.asarray(T_est).round(12).tolist()))
    try:
        t0 = time.perf_counter()
        diag = diagnose_at(pair.source, pair.target, T_est, _diag_config(ds, dim, threads))
        row["diag_time_s"] = time.perf_counter() - t0
        row.update(
            quality_passed=bool(diag.quality.passed), quality_reasons="; ".join(diag.quality.reasons),
            condition_number=_finite_or_inf(diag.condition_number),
            n_degenerate=int(diag.degenerate_directions.shape[0]), fitness=float(diag.fitness),
            inlier_rmse=_finite_or_inf(diag.inlier_rmse),
        )
    except Exception as exc:
        row["quality_reasons"] = f"diagnostics failed: {type(exc).__name__}: {exc}".splitlines()[0]
    return row


# ----------------------------------------------------------------------------- bookkeeping
def read_results(path: Path) -> dict[str, dict]:
    """Rows of a results file keyed by run id (the last row of an id wins; a torn last line is ignored).

    Parameters
    ----------
    path : Path
        A ``runs.jsonl`` file (missing: no rows).

    Returns
    -------
    dict
        ``{run_id: row}``.
    """
    out: dict[str, dict] = {}
    if not path.is_file():
        return out
    with open(path) as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by an interruption
            out[row["run_id"]] = row
    return out


class _Appender:
    """Appends finished rows to the results file, one JSON line each, flushed and synced."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.is_file() and path.stat().st_size:
            with open(path, "rb+") as fh:  # a torn last line (interrupted write) would glue to the next
                fh.seek(-1, os.SEEK_END)
                if fh.read(1) != b"\n":
                    fh.write(b"\n")
        self.fh = open(path, "a")

    def __call__(self, row: dict) -> None:
        self.fh.write(json.dumps(row, default=_json_default) + "\n")
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        self.fh.close()


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")


def _crashed_row(spec: dict, why: str) -> dict:
    row = _base_row(spec)
    row.update(status="crashed", error=why)
    return row


def execute_all(specs: list[dict], fn, on_row, workers: int | None = None, scheduler=None,
                progress: bool = True, desc: str = "") -> None:
    """Run ``fn(spec)`` for every spec and hand each row to ``on_row`` as soon as it is finished.

    Parameters
    ----------
    specs : list of dict
        Run specs (each with a ``run_id``).
    fn : callable
        A module-level function (picklable by reference).
    on_row : callable
        Receives each finished row, in completion order.
    workers : int, optional
        Local worker processes (default: the CPU count); 1 runs in this process.
    scheduler : str or dask Client, optional
        A Dask scheduler address (``tcp://host:8786``) or Client: run there instead.
    progress : bool
        A tqdm progress bar.
    desc : str
        The bar's label.
    """
    from tqdm.auto import tqdm

    if not specs:
        return
    bar = tqdm(total=len(specs), desc=desc, disable=not progress, unit="run", smoothing=0.05)
    try:
        if scheduler is not None:
            _run_dask(specs, fn, on_row, scheduler, bar)
            return
        n = int(workers or os.cpu_count() or 1)
        n = max(1, min(n, len(specs)))
        if n == 1:
            for spec in specs:
                on_row(fn(spec))
                bar.update()
            return
        _run_pool(specs, fn, on_row, n, bar)
    finally:
        bar.close()


def _run_pool(specs, fn, on_row, n, bar) -> None:
    import multiprocessing

    todo = {s["run_id"]: s for s in specs}
    breaks = 0
    while todo:
        isolate = breaks >= 2  # after two crashes of the pool, run each remaining run in its own process
        batch = list(todo.values())
        try:
            if isolate:
                for spec in batch:
                    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as ex:
                        try:
                            row = ex.submit(fn, spec).result()
                        except BrokenProcessPool:
                            row = _crashed_row(spec, "the worker process died (a library crashed)")
                    on_row(row)
                    todo.pop(spec["run_id"])
                    bar.update()
                return
            with ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn")) as ex:
                futs = {ex.submit(fn, spec): spec["run_id"] for spec in batch}
                for fut in as_completed(futs):
                    row = fut.result()
                    on_row(row)
                    todo.pop(futs[fut])
                    bar.update()
        except BrokenProcessPool:
            breaks += 1


def _run_dask(specs, fn, on_row, scheduler, bar) -> None:
    from dask.distributed import Client
    from dask.distributed import as_completed as dask_completed

    own = not hasattr(scheduler, "submit")
    client = Client(scheduler) if own else scheduler
    try:
        futs = {}
        for spec in specs:
            key = f"{fn.__name__}-{spec['spec_hash']}-{_hash(spec['run_id'])}"
            futs[client.submit(fn, spec, key=key, pure=False)] = spec
        for fut in dask_completed(list(futs)):
            try:
                row = fut.result()
            except Exception as exc:  # e.g. KilledWorker: the run crashed its worker
                row = _crashed_row(futs[fut], f"{type(exc).__name__}: {exc}".splitlines()[0])
            on_row(row)
            bar.update()
    finally:
        if own:
            client.close()


def finished_and_todo(specs: list[dict], results: dict[str, dict]) -> tuple[list[dict], list[dict]]:
    """Split specs into rows already in the results file (same spec hash) and specs still to run.

    Parameters
    ----------
    specs : list of dict
        The grid's run specs.
    results : dict
        ``read_results`` of the results file.

    Returns
    -------
    done : list of dict
        Finished rows (with the grid's current ``order``).
    todo : list of dict
        Specs to run: new, or whose definition changed since their row was written.
    """
    done, todo = [], []
    for s in specs:
        r = results.get(s["run_id"])
        if r is not None and r.get("spec_hash") == s["spec_hash"]:
            done.append(dict(r, order=s["order"]))  # the grid's order may have changed, not the run
        else:
            todo.append(s)
    return done, todo


def rows_to_frame(rows: list[dict]):
    """The sorted table of a study (grid order: dataset, pair, method, level, sample).

    Parameters
    ----------
    rows : list of dict
        Rows with an ``order`` key.

    Returns
    -------
    pandas.DataFrame
        Sorted, ``order`` dropped, flag columns as nullable booleans.
    """
    import pandas as pd

    df = pd.DataFrame(rows)
    if df.empty:
        return df
    df["_order"] = df["order"].apply(tuple)
    df = df.sort_values("_order", kind="stable").drop(columns=["_order", "order"]).reset_index(drop=True)
    for col in ("converged", "quality_passed", "own_quality_passed", "success"):
        if col in df:
            df[col] = df[col].astype("boolean")
    return df


def resume_and_execute(specs: list[dict], fn, out: Path, workers, scheduler, progress: bool, desc: str):
    """Run the specs not yet in ``out/runs.jsonl`` with ``fn``, appending each finished row to it.

    Returns
    -------
    rows : list of dict
        Reused and new rows together.
    n_done, n_todo : int
        Rows reused from the file, and runs executed now.
    """
    results_path = out / RESULTS_FILE
    done, todo = finished_and_todo(specs, read_results(results_path))
    rows = list(done)
    appender = _Appender(results_path)
    try:
        def on_row(row):
            appender(row)
            rows.append(row)

        execute_all(todo, fn, on_row, workers=workers, scheduler=scheduler, progress=progress, desc=desc)
    finally:
        appender.close()
    return rows, len(done), len(todo)


def run_study(study_yaml, output_dir=None, limit: int | None = None, workers: int | None = None,
              scheduler=None, progress: bool = True):
    """Run a study (pairs or sequence), resuming from its results file, and write its report.

    Parameters
    ----------
    study_yaml : path
        The study file.
    output_dir : path, optional
        Where ``runs.jsonl``, the tables, ``summary.md`` and the plots go (default:
        ``docs/studies/<name>`` under the current directory).
    limit : int, optional
        A reduced study: at most ``limit`` pairs per dataset and samples per level (sequence
        studies: at most ``limit`` frames per sequence).
    workers : int, optional
        Local worker processes (default: the CPU count; 1: in this process).
    scheduler : str, optional
        Address of a Dask distributed scheduler: run there (``dask.distributed.Client(address)``).
    progress : bool
        Show a tqdm progress bar.

    Returns
    -------
    pandas.DataFrame
        One row per run, sorted; ``df.attrs`` holds ``executed`` (runs run by this call) and
        ``reused`` (runs found in the results file).

    Notes
    -----
    Local workers are started with the ``spawn`` method (Open3D's OpenMP runtime is not fork-safe),
    which imports the calling script's main module in every worker: a script that calls
    ``run_study`` with more than one worker needs the usual ``if __name__ == "__main__":`` guard
    (the ``registration`` command and ``python -m registration`` have it).
    """
    study = load_study(study_yaml)
    out = Path(output_dir) if output_dir is not None else Path("docs") / "studies" / study.name
    if study.kind == "sequence":
        from .sequences import run_sequence

        return run_sequence(study_yaml, out, limit=limit, workers=workers, scheduler=scheduler, progress=progress)
    from .report import write_report

    specs = expand_runs(study, limit)
    rows, n_done, n_todo = resume_and_execute(specs, execute_run, out, workers, scheduler, progress, study.name)
    df = rows_to_frame(rows)
    df.attrs.update(executed=n_todo, reused=n_done)
    write_report(df, study, out)
    return df
