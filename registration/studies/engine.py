"""The study engine: run specs executed once each, recorded in a resumable results file.

The engine knows nothing about what a run does. A *run spec* is a JSON-ready mapping with

``run_id``
    Unique within the study; the results file is keyed by it.
``spec_hash``
    ``spec_hash`` of everything that defines the run (a changed definition reruns it).
``order``
    A list, the run's position in the sorted table.

and whatever the run function (a module-level function, so that it pickles by reference) needs.
The function returns the run's *row*, a JSON-ready mapping with the spec's ``run_id``,
``spec_hash`` and ``order``; a run that raises should record that in its row, not raise.

Results file
------------
``<output>/runs.jsonl`` (JSON Lines): one row per finished run, appended, flushed and synced as
soon as the run finishes. A later call skips the runs whose row is there with the same spec hash,
so an interrupted study resumes; the last row of a run id wins, and a line cut by an interruption
(the last one) is ignored and its run redone.

Execution
---------
In this process (``workers=1``), on a local pool of ``spawn`` processes (``workers``, default the
CPU count), or on a Dask distributed cluster (``scheduler``). A run that kills its worker process
(a library that crashes) is recorded as ``status="crashed"``: after two broken pools each remaining
run gets a process of its own, so one crashing run cannot take the others with it; on Dask the
scheduler's error (e.g. ``KilledWorker``) is recorded. Rows arrive in completion order;
``rows_to_frame`` sorts them by ``order``, so the table is the same either way apart from the
timing columns (``TIMING_COLUMNS``).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

from ..types import RegistrationError

__all__ = [
    "RESULTS_FILE",
    "TIMING_COLUMNS",
    "ResultsAppender",
    "StudyError",
    "crashed_row",
    "execute_all",
    "finished_and_todo",
    "read_results",
    "resume_and_execute",
    "rows_to_frame",
    "spec_hash",
]

TIMING_COLUMNS = ("time_s", "diag_time_s", "fps")
RESULTS_FILE = "runs.jsonl"


class StudyError(RegistrationError):
    """A study file that cannot be run (one-line message naming the problem)."""


def spec_hash(obj) -> str:
    """A short, stable hash of a JSON-ready object: the first 16 hex digits of the SHA-256 of its JSON.

    Keys are sorted and values JSON cannot encode are written as ``str(value)``, so the hash is the
    same in every process and on every machine. Run ids and spec hashes of existing results files
    depend on it: it must never change.
    """
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------- results file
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


class ResultsAppender:
    """Appends finished rows to a results file, one JSON line each, flushed and synced.

    A torn last line left by an interrupted write is terminated first, so that the next row does
    not glue to it (``read_results`` then skips it).
    """

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.is_file() and path.stat().st_size:
            with open(path, "rb+") as fh:
                fh.seek(-1, os.SEEK_END)
                if fh.read(1) != b"\n":
                    fh.write(b"\n")
        self.fh = open(path, "a")

    def __call__(self, row: dict) -> None:
        """Append one row."""
        self.fh.write(json.dumps(row, default=_json_default) + "\n")
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        """Close the file."""
        self.fh.close()


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")


EmptyRow = Callable[[dict], dict]


def crashed_row(spec: dict, why: str, empty_row: EmptyRow | None = None) -> dict:
    """The row of a run whose process died: ``status="crashed"`` and ``error=why``.

    ``empty_row(spec)`` gives the study's row before its run (all its columns, nothing measured);
    without one, the run's identifiers only.
    """
    if empty_row is not None:
        row = empty_row(spec)
    else:
        row = {k: spec[k] for k in ("run_id", "spec_hash", "order") if k in spec}
        if "study" in spec:
            row["study"] = spec["study"]
    row.update(status="crashed", error=why)
    return row


# ----------------------------------------------------------------------------- execution
OnCrash = Callable[[dict, str], dict]


def execute_all(specs: list[dict], fn, on_row, workers: int | None = None, scheduler=None,
                progress: bool = True, desc: str = "", empty_row: EmptyRow | None = None) -> None:
    """Run ``fn(spec)`` for every spec and hand each row to ``on_row`` as soon as it is finished.

    Parameters
    ----------
    specs : list of dict
        Run specs (each with a ``run_id`` and a ``spec_hash``).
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
    empty_row : callable, optional
        ``empty_row(spec)``: the study's row before a run, from which the row of a run that crashed
        its worker is made (``crashed_row``).
    """
    from tqdm.auto import tqdm

    if not specs:
        return
    def on_crash(spec: dict, why: str) -> dict:
        return crashed_row(spec, why, empty_row)

    bar = tqdm(total=len(specs), desc=desc, disable=not progress, unit="run", smoothing=0.05)
    try:
        if scheduler is not None:
            _run_dask(specs, fn, on_row, scheduler, bar, on_crash)
            return
        n = int(workers or os.cpu_count() or 1)
        n = max(1, min(n, len(specs)))
        if n == 1:
            for spec in specs:
                on_row(fn(spec))
                bar.update()
            return
        _run_pool(specs, fn, on_row, n, bar, on_crash)
    finally:
        bar.close()


def _run_isolated(specs, fn, on_row, bar, on_crash) -> None:
    import multiprocessing

    for spec in specs:
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as ex:
            try:
                row = ex.submit(fn, spec).result()
            except BrokenProcessPool:
                row = on_crash(spec, "the worker process died (a library crashed)")
        on_row(row)
        bar.update()


def _run_pool(specs, fn, on_row, n, bar, on_crash) -> None:
    import multiprocessing

    todo = {s["run_id"]: s for s in specs}
    breaks = 0
    while todo:
        if breaks >= 2:  # after two crashes of the pool, run each remaining run in its own process
            _run_isolated(list(todo.values()), fn, on_row, bar, on_crash)
            return
        try:
            with ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn")) as ex:
                futs = {ex.submit(fn, spec): spec["run_id"] for spec in todo.values()}
                for fut in as_completed(futs):
                    row = fut.result()
                    on_row(row)
                    todo.pop(futs[fut])
                    bar.update()
        except BrokenProcessPool:
            breaks += 1


def _run_dask(specs, fn, on_row, scheduler, bar, on_crash) -> None:
    from dask.distributed import Client
    from dask.distributed import as_completed as dask_completed

    own = not hasattr(scheduler, "submit")
    client = Client(scheduler) if own else scheduler
    try:
        futs = {}
        for spec in specs:
            key = f"{fn.__name__}-{spec['spec_hash']}-{spec_hash(spec['run_id'])}"
            futs[client.submit(fn, spec, key=key, pure=False)] = spec
        for fut in dask_completed(list(futs)):
            try:
                row = fut.result()
            except Exception as exc:  # e.g. KilledWorker: the run crashed its worker
                row = on_crash(futs[fut], f"{type(exc).__name__}: {exc}".splitlines()[0])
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
        The study's run specs.
    results : dict
        ``read_results`` of the results file.

    Returns
    -------
    done : list of dict
        Finished rows (with the study's current ``order``).
    todo : list of dict
        Specs to run: new, or whose definition changed since their row was written.
    """
    done, todo = [], []
    for s in specs:
        r = results.get(s["run_id"])
        if r is not None and r.get("spec_hash") == s["spec_hash"]:
            done.append(dict(r, order=s["order"]))  # the study's order may have changed, not the run
        else:
            todo.append(s)
    return done, todo


def resume_and_execute(specs: list[dict], fn, out: Path, workers=None, scheduler=None, progress: bool = True,
                       desc: str = "", empty_row: EmptyRow | None = None) -> tuple[list[dict], int, int]:
    """Run the specs not yet in ``out/runs.jsonl`` with ``fn``, appending each finished row to it.

    Parameters
    ----------
    specs : list of dict
        The study's run specs.
    fn : callable
        The run function (see ``execute_all``).
    out : Path
        The output folder (created if needed).
    workers, scheduler, progress, desc, empty_row
        As for ``execute_all``.

    Returns
    -------
    rows : list of dict
        Reused and new rows together.
    n_done, n_todo : int
        Rows reused from the file, and runs executed now.
    """
    results_path = Path(out) / RESULTS_FILE
    done, todo = finished_and_todo(specs, read_results(results_path))
    rows = list(done)
    appender = ResultsAppender(results_path)
    try:
        def on_row(row):
            appender(row)
            rows.append(row)

        execute_all(todo, fn, on_row, workers=workers, scheduler=scheduler, progress=progress, desc=desc,
                    empty_row=empty_row)
    finally:
        appender.close()
    return rows, len(done), len(todo)


def rows_to_frame(rows: list[dict], bool_columns: Iterable[str] = ()):
    """The sorted table of a study (by each row's ``order``).

    Parameters
    ----------
    rows : list of dict
        Rows with an ``order`` key.
    bool_columns : iterable of str
        Flag columns to store as nullable booleans (they may hold None).

    Returns
    -------
    pandas.DataFrame
        Sorted, ``order`` dropped.
    """
    import pandas as pd

    df = pd.DataFrame(rows)
    if df.empty:
        return df
    df["_order"] = df["order"].apply(tuple)
    df = df.sort_values("_order", kind="stable").drop(columns=["_order", "order"]).reset_index(drop=True)
    for col in bool_columns:
        if col in df:
            df[col] = df[col].astype("boolean")
    return df
