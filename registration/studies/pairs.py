"""The pairs study: datasets of scan pairs x perturbation levels x initial guesses x methods.

Each run (dataset, pair, level, sample, method) has a ``run_id``
(``dataset|pair|level|sample|method``); its initial guess is ``T_nominal @ D`` with ``D`` drawn
from ``run_seed(seed, dataset, pair, level, sample)`` (``registration.studies.perturb``, after
Pomerleau et al. 2013): the same for every method. A run records the translation / rotation error
against the ground truth (``registration.evaluation.pose_error``), iterations, time, convergence,
and -- for every method alike -- the quality-gate verdict and degeneracy figures of our diagnostics
at the method's final pose with the dataset's ``diagnostics`` configuration (``diagnose_at``; our
methods also keep their own verdict in the ``own_*`` columns). A run that raises records
``status="error"`` and the message; the study goes on.

The runs are executed, recorded and resumed by ``registration.studies.engine``; the study file's
format is in ``registration.studies.schema``, the datasets in ``registration.studies.datasets``
and the peer libraries in ``registration.studies.baselines``.
"""

from __future__ import annotations

import copy
import dataclasses
import fnmatch
import functools
import json
import time
import traceback
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .. import lie
from ..config import resolve_config
from ..evaluation import pose_error
from ..icp.loop import ICP
from ..quality.verify import SIGNALS
from ..types import RegistrationError
from .baselines import open3d_evaluation, orthonormalize, run_baseline
from .datasets import load_pair, pair_ids
from .engine import StudyError, output_lock, resume_and_execute, rows_to_frame, spec_hash
from .perturb import Level, parse_levels, perturbation, run_seed

if TYPE_CHECKING:
    from .schema import Study

__all__ = [
    "BOOL_COLUMNS",
    "REQUIRED_COLUMNS",
    "base_row",
    "dataset_levels",
    "diagnose_at",
    "execute_run",
    "expand_runs",
    "initial_guess",
    "method_for",
    "our_config",
    "run_pairs",
]

REQUIRED_COLUMNS = ("study", "dataset", "pair", "level", "sample", "method", "status", "error", "t_err", "r_err_deg",
                    "success")
"""Columns every row has had since the first results files: a results line without them is not a row
(skipped, its run redone). Columns added later (``global_*``) are not required, so that older files resume."""

BOOL_COLUMNS = ("converged", "quality_passed", "own_quality_passed", "success", "gates_passed", "global_ambiguous",
                "global_unambiguous_passed")


# ----------------------------------------------------------------------------- methods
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


# ----------------------------------------------------------------------------- the grid
def dataset_levels(study: Study, ds: dict) -> list[Level]:
    """The perturbation levels of a dataset: its own ``levels``, else the study's."""
    if ds.get("levels"):
        try:
            return parse_levels(ds["levels"])
        except ValueError as exc:
            raise StudyError(f"dataset {ds['name']}: {exc}") from None
    return study.levels


def _run_spec(study: Study, ds: dict, pid: str, lv: Level, k: int, seed: int, rm: dict, success: dict) -> dict:
    spec = {
        "study": study.name,
        "dataset": ds,
        "pair": pid,
        "level": lv.as_dict(),
        "sample": k,
        "seed": seed,
        "method": rm,
        "threads": study.threads,
        "success": success,
    }
    spec["run_id"] = "|".join([ds["name"], pid, lv.name, str(k), rm["name"]])
    # the study folder (_base) is not part of a run's definition: a moved study resumes
    spec["spec_hash"] = spec_hash({k2: v for k2, v in spec.items() if k2 != "dataset"}
                                  | {"dataset": {a: b for a, b in ds.items() if a != "_base"}})
    return spec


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
        Specs for ``execute_run``; each has ``run_id``, ``spec_hash`` and an ``order`` key
        (dataset, pair, method, level, sample).
    """
    runs = []
    n_samples = study.samples if limit is None else min(study.samples, int(limit))
    for di, ds in enumerate(study.datasets):
        ids = pair_ids(ds)
        if limit is not None:
            ids = ids[: int(limit)]
        methods = [(mi, method_for(m, ds["name"])) for mi, m in enumerate(study.methods)]
        methods = [(mi, rm) for mi, rm in methods if rm is not None]
        success = {**study.success, **(ds.get("success") or {})}
        for pi, pid in enumerate(ids):
            for li, lv in enumerate(dataset_levels(study, ds)):
                n_level = n_samples if lv.samples is None else min(n_samples, lv.samples)
                for k in range(n_level):
                    seed = run_seed(study.seed, ds["name"], pid, lv.name, k)
                    for mi, rm in methods:
                        spec = _run_spec(study, ds, pid, lv, k, seed, copy.deepcopy(rm), success)
                        spec["order"] = [di, pi, mi, li, k]
                        runs.append(spec)
    return runs


# ----------------------------------------------------------------------------- shared diagnostics
def diagnose_at(source, target, T: np.ndarray, config):
    """Our diagnostics (fitness, RMSE, Hessian, degeneracy, quality verdict) at pose ``T``.

    ``registration.diagnose``: exactly what our loop computes at its own final pose, for any
    method's estimate.

    Parameters
    ----------
    source, target : Cloud
        The pair's (preprocessed) clouds.
    T : (d+1, d+1) array
        The estimate ``T_target_source`` to diagnose (orthonormalised first).
    config : ICPConfig
        Variant, gate and quality thresholds of the diagnostics (a single level).

    Returns
    -------
    Diagnostics
    """
    return ICP(config).diagnose(source, target, orthonormalize(T))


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


# ----------------------------------------------------------------------------- one run
def _finite_or_inf(x) -> float:
    x = float(x)
    return x if np.isfinite(x) else float("inf")


def base_row(spec: dict) -> dict:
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
        "gates_passed": None, "resolution": float("nan"), "o3d_fitness": float("nan"),
        "o3d_inlier_rmse": float("nan"), "global_time_s": float("nan"), "global_margin": float("nan"),
        "global_ambiguous": None, "global_hypotheses": -1, "global_method": "", "global_unambiguous_passed": None,
        **{f"check_{name}": float("nan") for name in SIGNALS.names()},
    }


def initial_guess(spec: dict, pair) -> tuple[np.ndarray, np.ndarray]:
    """The run's perturbation ``D`` and initial guess ``T_nominal @ D`` (orthonormalised)."""
    D = perturbation(pair.dim, Level(**spec["level"]), spec["seed"])
    if spec["level"].get("apply_to") == "source":
        return D, orthonormalize(pair.T_nominal)
    return D, orthonormalize(pair.T_nominal @ D)


def _moved_source(spec: dict, pair, D: np.ndarray):
    """The pair with its source cloud moved by ``D^-1`` and the truth ``T D`` (``apply_to: source``)."""
    if spec["level"].get("apply_to") != "source":
        return pair
    Dinv = lie.inverse(D)
    d = pair.dim
    src = pair.source
    moved = src.with_(points=lie.transform_points(Dinv, src.points),
                      normals=None if src.normals is None else src.normals @ Dinv[:d, :d].T,
                      covariances=None if src.covariances is None else
                      Dinv[:d, :d] @ src.covariances @ Dinv[:d, :d].T)
    return dataclasses.replace(pair, source=moved, T_truth=pair.T_truth @ D)


def _register(spec: dict, pair, D: np.ndarray, init: np.ndarray, row: dict) -> np.ndarray:
    """Run the spec's method from ``init``; fill the row's method columns and return its estimate."""
    m, ds = spec["method"], spec["dataset"]
    threads = int(spec.get("threads", 1))
    if "baseline" in m:
        ctx = {"threads": threads, "voxel_size": ds.get("voxel_size"), "perturbation": D, "seed": spec["seed"]}
        t0 = time.perf_counter()
        out = run_baseline(m["baseline"], pair.source, pair.target, init, m.get("options") or {}, ctx)
        row["time_s"] = time.perf_counter() - t0
        row.update(iterations=out.iterations, converged=out.converged, extras=json.dumps(out.extras))
        return out.T
    cfg = our_config(m, threads)
    t0 = time.perf_counter()
    if m.get("init") == "global" or m.get("search"):
        from ..globalreg.base import SearchWindow
        from ..globalreg.pipeline import register_global

        window = SearchWindow.make(pair.dim, None if m.get("init") == "global" else init, m.get("search"))
        res = register_global(ICP(cfg), pair.source, pair.target, window)
        g = res.global_alignment
        assert g is not None
        row.update(global_time_s=g.time_s, global_margin=float(g.margin), global_ambiguous=bool(g.ambiguous),
                   global_hypotheses=len(g.candidates), global_method=g.method,
                   # the verdict without the ambiguity test: what the ambiguity threshold is calibrated on
                   global_unambiguous_passed=bool(res.converged) and not any(
                       not r.startswith("ambiguous") for r in res.quality.reasons))
    else:
        res = ICP(cfg).register(pair.source, pair.target, init=init)
    row["time_s"] = time.perf_counter() - t0
    row.update(
        iterations=res.iterations, converged=bool(res.converged), stop_reason=res.stop_reason,
        own_quality_passed=bool(res.quality.passed), own_condition_number=_finite_or_inf(res.condition_number),
        own_n_degenerate=int(res.degenerate_directions.shape[0]), extras=json.dumps(res.extras),
    )
    return res.T_target_source


def _diagnose(spec: dict, pair, T_est: np.ndarray, row: dict) -> None:
    """Fill the row's shared-diagnostics columns (a failure is noted in ``quality_reasons``)."""
    try:
        t0 = time.perf_counter()
        cfg = _diag_config(spec["dataset"], pair.dim, int(spec.get("threads", 1)))
        diag = diagnose_at(pair.source, pair.target, T_est, cfg)
        row["diag_time_s"] = time.perf_counter() - t0
        n_failed_checks = sum(c.passed is False for c in diag.verification)
        row.update(
            quality_passed=bool(diag.quality.passed), quality_reasons="; ".join(diag.quality.reasons),
            condition_number=_finite_or_inf(diag.condition_number),
            n_degenerate=int(diag.degenerate_directions.shape[0]), fitness=float(diag.fitness),
            inlier_rmse=_finite_or_inf(diag.inlier_rmse),
            # the gates alone (today's verdict before verification): no reason besides the failed checks
            gates_passed=len(diag.quality.reasons) == n_failed_checks, resolution=float(diag.resolution),
            **{f"check_{c.name}": float(c.value) for c in diag.verification},
        )
    except Exception as exc:
        row["quality_reasons"] = f"diagnostics failed: {type(exc).__name__}: {exc}".splitlines()[0]
        return
    try:  # the peers' verdict figures: Open3D's evaluate_registration at the diagnostics' gate
        row["o3d_fitness"], row["o3d_inlier_rmse"] = open3d_evaluation(pair.source, pair.target, T_est, cfg)
    except Exception as exc:  # Open3D missing or failing: the columns stay empty
        row["quality_reasons"] += f" (open3d evaluation failed: {type(exc).__name__})"


def execute_run(spec: dict) -> dict:
    """Run one registration of a study and return its table row (picklable; runs in any worker).

    Parameters
    ----------
    spec : dict
        One element of ``expand_runs``.

    Returns
    -------
    dict
        The row (``base_row``): identifiers, initial and final errors, success, iterations, time,
        convergence, quality verdict and degeneracy figures, status and error message.
    """
    row = base_row(spec)
    try:
        pair = load_pair(spec["dataset"], spec["pair"])
    except Exception as exc:  # recorded, the study goes on
        row.update(status="error", error=f"loading: {type(exc).__name__}: {exc}".splitlines()[0])
        return row
    D, init = initial_guess(spec, pair)
    pair = _moved_source(spec, pair, D)
    row["init_t_err"], row["init_r_err_deg"] = pose_error(init, pair.T_truth)
    row["n_source"], row["n_target"] = len(pair.source), len(pair.target)
    try:
        T_est = _register(spec, pair, D, init, row)
    except Exception as exc:  # a method that fails is a result, not a crash
        msg = f"{type(exc).__name__}: {exc}".splitlines()[0]
        if not isinstance(exc, RegistrationError):
            msg += " @ " + traceback.extract_tb(exc.__traceback__)[-1].name
        row.update(status="error", error=msg)
        return row
    te, re = pose_error(T_est, pair.T_truth)
    row.update(t_err=te, r_err_deg=re, success=bool(te < row["t_ok"] and re < row["r_ok"]),
               T_est=json.dumps(np.asarray(T_est).round(12).tolist()))
    _diagnose(spec, pair, T_est, row)
    return row


# ----------------------------------------------------------------------------- the study
def run_pairs(study: Study, output_dir: str | Path, limit: int | None = None, workers: int | None = None,
              scheduler=None, progress: bool = True):
    """Run a pairs study, resuming from ``output_dir/runs.jsonl``, and write its report there.

    Parameters
    ----------
    study : Study
        A loaded pairs study (``registration.studies.schema.load_study``).
    output_dir : path
        Where ``runs.jsonl``, the tables, ``summary.md`` and the plots go.
    limit : int, optional
        At most ``limit`` pairs per dataset and samples per level.
    workers, scheduler, progress
        As for ``registration.studies.engine.execute_all``.

    Returns
    -------
    pandas.DataFrame
        One row per run, sorted; ``df.attrs`` holds ``executed`` and ``reused``.

    Raises
    ------
    StudyError
        When another study is writing ``output_dir``, or a reduced run (``limit``) would overwrite
        the report of a fuller one there.
    """
    from .report import write_report

    out = Path(output_dir)
    specs = expand_runs(study, limit)
    with output_lock(out):  # held until the report is written: one study per folder
        rows, n_done, n_todo = resume_and_execute(
            specs, execute_run, out, workers, scheduler, progress, study.name, empty_row=base_row,
            required=REQUIRED_COLUMNS, fuller=None if limit is None else expand_runs(study, None))
        df = rows_to_frame(rows, BOOL_COLUMNS)
        df.attrs.update(executed=n_todo, reused=n_done)
        write_report(df, study, out, limit=limit)
    return df
