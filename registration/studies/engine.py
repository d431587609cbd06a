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
(the last one) is dropped and its run redone. Any other line that is not a row (not JSON, or JSON
of the wrong shape: not a mapping, no string ``run_id`` / ``spec_hash``, no ``order`` list, a
column the study requires missing) is skipped, its run redone, and one warning line per resume
names those lines on stderr.

One writer per folder
---------------------
A study holds an exclusive ``flock`` on ``<output>/.lock`` while it reads, runs and reports
(``output_lock``): a second study on the same folder fails at once with a ``StudyError`` instead of
running the same runs again. The OS releases the lock when its process dies, so a killed study
never leaves a stale lock; the file is removed when the study ends. A reduced run (``--limit``)
into a folder that holds runs of the fuller study that it would not include is refused, so that
its report cannot overwrite the fuller one (``resume_and_execute(fuller=...)``).

Execution
---------
In this process (``workers=1``), on a local pool of ``spawn`` processes (``workers``, default the
CPU count), or on a Dask distributed cluster (``scheduler``). A run that kills its worker process
(a library that crashes) is recorded as ``status="crashed"``: after two broken pools each remaining
run gets a process of its own, so one crashing run cannot take the others with it; on Dask the
scheduler's error (e.g. ``KilledWorker``) is recorded. A run function that raises (it should not)
is recorded as ``status="error"``. Local workers end themselves when the study process dies, even
by SIGKILL (``_exit_with_parent``: ``PR_SET_PDEATHSIG`` on Linux, and a thread that watches the
parent process everywhere), so no orphan keeps computing. Rows arrive in completion order;
``rows_to_frame`` sorts them by ``order``, so the table is the same either way apart from the
timing columns (``TIMING_COLUMNS``).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

from ..types import RegistrationError

__all__ = [
    "LOCK_FILE",
    "RESULTS_FILE",
    "ROW_KEYS",
    "TIMING_COLUMNS",
    "ResultsAppender",
    "StudyError",
    "crashed_row",
    "execute_all",
    "finished_and_todo",
    "output_lock",
    "read_results",
    "resume_and_execute",
    "rows_to_frame",
    "safe_name",
    "scan_results",
    "spec_hash",
]

TIMING_COLUMNS = ("time_s", "diag_time_s", "fps")
RESULTS_FILE = "runs.jsonl"
LOCK_FILE = ".lock"
ROW_KEYS = ("run_id", "spec_hash", "order")
"""The keys of every row (the engine's own): a results line without them is not a row."""


class StudyError(RegistrationError):
    """A study file that cannot be run (one-line message naming the problem)."""


def spec_hash(obj) -> str:
    """A short, stable hash of a JSON-ready object: the first 16 hex digits of the SHA-256 of its JSON.

    Keys are sorted and values JSON cannot encode are written as ``str(value)``, so the hash is the
    same in every process and on every machine. Run ids and spec hashes of existing results files
    depend on it: it must never change.
    """
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def safe_name(name: object) -> str:
    """``name`` as one safe path component: the folder or file name a study, dataset or method gets.

    ASCII letters, digits, ``-``, ``_`` and ``.`` are kept, every other character becomes ``_``;
    runs of dots (``..``) and a leading dot become ``_`` too, so ``../../x`` is ``______x`` and no
    name is hidden or reaches a parent folder. Empty names become ``_``; at most 120 characters.
    The schema only accepts names that this leaves unchanged; it is applied anyway wherever a
    name becomes a path (report files, trajectories, the simulation cache).
    """
    s = re.sub(r"[^A-Za-z0-9._-]", "_", str(name))
    s = re.sub(r"\.{2,}", lambda m: "_" * len(m.group()), s)
    if s.startswith("."):
        s = "_" + s[1:]
    return s[:120] or "_"


# ----------------------------------------------------------------------------- results file
def _is_row(row, required: Iterable[str]) -> bool:
    return (isinstance(row, dict) and isinstance(row.get("run_id"), str) and bool(row["run_id"])
            and isinstance(row.get("spec_hash"), str) and isinstance(row.get("order"), list)
            and all(k in row for k in required))


def scan_results(path: Path, required: Iterable[str] = ()) -> tuple[dict[str, dict], list[int]]:
    """Rows of a results file keyed by run id, and the numbers of the lines that are not rows.

    Parameters
    ----------
    path : Path
        A ``runs.jsonl`` file (missing: no rows).
    required : iterable of str
        Columns a row must have besides ``ROW_KEYS`` (the study's own: a line without them is
        skipped and its run redone).

    Returns
    -------
    rows : dict
        ``{run_id: row}``; the last row of an id wins.
    skipped : list of int
        1-based numbers of the lines skipped: not JSON, or JSON that is not a row (``_is_row``). A
        last line cut by an interruption (not JSON, no final newline) is not counted: it is the
        expected trace of a killed study, and ``ResultsAppender`` drops it.
    """
    out: dict[str, dict] = {}
    skipped: list[int] = []
    if not path.is_file():
        return out, skipped
    required = tuple(required)
    with open(path, encoding="utf-8", errors="replace") as fh:
        for i, raw in enumerate(fh, 1):
            line = raw.strip()
            if not line:
                continue
            try:
                row = json.loads(line)
            except ValueError:  # JSONDecodeError, or a number too large for Python's int conversion
                if raw.endswith("\n"):  # only the last line can lack its newline: that one is torn
                    skipped.append(i)
                continue
            except RecursionError:  # [[[[... nested beyond the parser's depth
                skipped.append(i)
                continue
            if _is_row(row, required):
                out[row["run_id"]] = row
            else:
                skipped.append(i)
    return out, skipped


def read_results(path: Path, required: Iterable[str] = ()) -> dict[str, dict]:
    """Rows of a results file keyed by run id (``scan_results`` without the skipped lines).

    Parameters
    ----------
    path : Path
        A ``runs.jsonl`` file (missing: no rows).
    required : iterable of str
        Columns a row must have besides ``ROW_KEYS``.

    Returns
    -------
    dict
        ``{run_id: row}``; the last row of an id wins, lines that are not rows are skipped.
    """
    return scan_results(path, required)[0]


def _skipped_message(path: Path, skipped: list[int]) -> str:
    shown = ", ".join(map(str, skipped[:10])) + (", ..." if len(skipped) > 10 else "")
    what = "line" if len(skipped) == 1 else "lines"
    return (f"{path}: {len(skipped)} unreadable {what} skipped ({what} {shown}); "
            f"{'its run is' if len(skipped) == 1 else 'their runs are'} re-run")


def _torn_tail(fh) -> int | None:
    """The offset where a torn last line of ``fh`` (opened ``rb+``) starts, or None when it is whole.

    The last line without a final newline is torn unless it is a whole JSON row (then only its
    newline is missing).
    """
    size = fh.seek(0, os.SEEK_END)
    if not size:
        return None
    fh.seek(size - 1)
    if fh.read(1) == b"\n":
        return None
    pos, start = size, 0
    while pos > 0:  # back to the previous newline, a block at a time (a sequence row can be long)
        step = min(1 << 16, pos)
        pos -= step
        fh.seek(pos)
        nl = fh.read(step).rfind(b"\n")
        if nl >= 0:
            start = pos + nl + 1
            break
    fh.seek(start)
    text = fh.read()
    try:
        json.loads(text)
    except ValueError:
        return start
    return None


class ResultsAppender:
    """Appends finished rows to a results file, one JSON line each, flushed and synced.

    A torn last line left by an interrupted write (not a whole JSON row) is cut off first, so that
    the next row does not glue to it and later resumes do not report it; a whole last row without
    its newline gets one.
    """

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.is_file() and path.stat().st_size:
            with open(path, "rb+") as fh:
                start = _torn_tail(fh)
                if start is not None:
                    fh.truncate(start)
                else:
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


# ----------------------------------------------------------------------------- one writer per folder
_held_lock = threading.Lock()
_held: dict[str, tuple[int, int]] = {}  # folder -> (thread id, depth): output_lock is re-entrant per thread


def _busy(out: Path) -> StudyError:
    return StudyError(f"{out}: another study is writing this folder (it holds {out / LOCK_FILE}); "
                      "wait for it to end or choose another output folder")


@contextlib.contextmanager
def output_lock(out: Path) -> Iterator[None]:
    """Hold the output folder for one study: an exclusive, non-blocking ``flock`` on ``out/.lock``.

    Re-entrant within a thread (``run_pairs`` holds it around ``resume_and_execute``, which takes it
    too). The OS releases the lock when the process dies, however it dies; the file is removed on
    release. Without ``fcntl`` (Windows) nothing is locked.

    Parameters
    ----------
    out : Path
        The output folder (created if needed).

    Raises
    ------
    StudyError
        When another process (or another thread of this one) holds the folder.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    key = str(out.resolve())
    me = threading.get_ident()
    with _held_lock:
        owner = _held.get(key)
        if owner is not None:
            if owner[0] != me:
                raise _busy(out)
            _held[key] = (me, owner[1] + 1)
    if owner is not None:
        try:
            yield
        finally:
            with _held_lock:
                _held[key] = (me, _held[key][1] - 1)
        return
    fh = _acquire(out)
    with _held_lock:
        _held[key] = (me, 1)
    try:
        yield
    finally:
        with _held_lock:
            del _held[key]
        _release(out, fh)


def _acquire(out: Path):
    try:
        import fcntl
    except ImportError:  # no flock on this platform: one writer is the user's business
        return None
    path = out / LOCK_FILE
    while True:
        fh = open(path, "a+")
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # BlockingIOError: held by another study
            fh.close()
            raise _busy(out) from None
        try:  # the holder we waited on may have removed the file: our lock must be on the current one
            same = os.path.samestat(os.fstat(fh.fileno()), os.stat(path))
        except FileNotFoundError:
            same = False
        if same:
            return fh
        fh.close()


def _release(out: Path, fh) -> None:
    if fh is None:
        return
    with contextlib.suppress(OSError):
        os.unlink(out / LOCK_FILE)  # while still locked: whoever opened the old file retries
    fh.close()


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")


EmptyRow = Callable[[dict], dict]


def crashed_row(spec: dict, why: str, empty_row: EmptyRow | None = None, status: str = "crashed") -> dict:
    """The row of a run whose process died: ``status="crashed"`` (or ``status``) and ``error=why``.

    ``empty_row(spec)`` gives the study's row before its run (all its columns, nothing measured);
    without one, the run's identifiers only.
    """
    if empty_row is not None:
        row = empty_row(spec)
    else:
        row = {k: spec[k] for k in ROW_KEYS if k in spec}
        if "study" in spec:
            row["study"] = spec["study"]
    row.update(status=status, error=why)
    return row


# ----------------------------------------------------------------------------- execution
OnCrash = Callable[[dict, str], dict]

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_WATCH_PERIOD_S = 0.5


def _exit_with_parent(parent: int) -> None:
    """Pool initializer: end this worker as soon as the study process ``parent`` is gone.

    A study killed by SIGKILL cannot shut its pool down, and its idle workers would wait on their
    task queue forever (they hold its write end themselves) while busy ones finish their runs for
    nobody. On Linux the kernel kills the worker when its parent dies (``PR_SET_PDEATHSIG``, even in
    the middle of a C call that holds the GIL); everywhere a daemon thread checks the parent every
    half second (a dead parent's children are re-parented) and calls ``os._exit``. Never raises: a
    failing initializer would break the pool.
    """
    try:
        if sys.platform.startswith("linux"):
            import ctypes
            import signal

            with contextlib.suppress(OSError, AttributeError):
                ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the signal was armed
            os._exit(1)
        threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="exit-with-parent").start()
    except Exception:  # the watch is a safety net; a worker without it still runs
        pass


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(_WATCH_PERIOD_S)
    os._exit(1)


def _pool(n: int) -> ProcessPoolExecutor:
    """``n`` spawn workers (Open3D's OpenMP runtime is not fork-safe) that die with this process."""
    import multiprocessing

    return ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_exit_with_parent, initargs=(os.getpid(),))


def _why(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".splitlines()[0]


def execute_all(specs: list[dict], fn, on_row, workers: int | None = None, scheduler=None,
                progress: bool = True, desc: str = "", empty_row: EmptyRow | None = None) -> None:
    """Run ``fn(spec)`` for every spec and hand each row to ``on_row`` as soon as it is finished.

    Parameters
    ----------
    specs : list of dict
        Run specs (each with a ``run_id`` and a ``spec_hash``).
    fn : callable
        A module-level function (picklable by reference). One that raises gets a
        ``status="error"`` row (``crashed_row``) instead of ending the study.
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

    def on_error(spec: dict, why: str) -> dict:
        return crashed_row(spec, why, empty_row, status="error")

    bar = tqdm(total=len(specs), desc=desc, disable=not progress, unit="run", smoothing=0.05)
    try:
        if scheduler is not None:
            _run_dask(specs, fn, on_row, scheduler, bar, on_crash)
            return
        n = int(workers or os.cpu_count() or 1)
        n = max(1, min(n, len(specs)))
        if n == 1:
            for spec in specs:
                try:
                    row = fn(spec)
                except Exception as exc:
                    row = on_error(spec, _why(exc))
                on_row(row)
                bar.update()
            return
        _run_pool(specs, fn, on_row, n, bar, on_crash, on_error)
    finally:
        bar.close()


def _run_isolated(specs, fn, on_row, bar, on_crash, on_error) -> None:
    for spec in specs:
        with _pool(1) as ex:
            try:
                row = ex.submit(fn, spec).result()
            except BrokenProcessPool:
                row = on_crash(spec, "the worker process died (a library crashed)")
            except Exception as exc:
                row = on_error(spec, _why(exc))
        on_row(row)
        bar.update()


def _run_pool(specs, fn, on_row, n, bar, on_crash, on_error) -> None:
    todo = {s["run_id"]: s for s in specs}
    breaks = 0
    while todo:
        if breaks >= 2:  # after two crashes of the pool, run each remaining run in its own process
            _run_isolated(list(todo.values()), fn, on_row, bar, on_crash, on_error)
            return
        try:
            with _pool(n) as ex:
                futs = {ex.submit(fn, spec): spec["run_id"] for spec in todo.values()}
                for fut in as_completed(futs):
                    try:
                        row = fut.result()
                    except BrokenProcessPool:
                        raise
                    except Exception as exc:  # the run function raised (or its row did not pickle)
                        row = on_error(todo[futs[fut]], _why(exc))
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
                row = on_crash(futs[fut], _why(exc))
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


def _refuse_reduced_over_fuller(out: Path, specs: list[dict], fuller: list[dict], results: dict[str, dict]) -> None:
    """A reduced run must not replace the report of a fuller one: refuse when the folder holds runs
    of the fuller study that the reduced one does not include."""
    mine = {s["run_id"] for s in specs}
    study = next((s["study"] for s in specs if "study" in s), None)
    beyond = [rid for rid in {s["run_id"] for s in fuller} - mine
              if rid in results and results[rid].get("study", study) == study]
    if beyond:
        raise StudyError(
            f"{out}: holds {len(beyond)} run{'' if len(beyond) == 1 else 's'} of "
            f"{'study ' + str(study) if study else 'the study'} that this "
            f"reduced run (limit) does not include; its report would replace theirs: write the reduced "
            f"run to another folder")


def resume_and_execute(specs: list[dict], fn, out: Path, workers=None, scheduler=None, progress: bool = True,
                       desc: str = "", empty_row: EmptyRow | None = None, required: Iterable[str] = (),
                       fuller: list[dict] | None = None) -> tuple[list[dict], int, int]:
    """Run the specs not yet in ``out/runs.jsonl`` with ``fn``, appending each finished row to it.

    The folder is held (``output_lock``) meanwhile. Lines of the file that are not rows are
    skipped (``scan_results``) and named in one ``warning: ...`` line on stderr.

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
    required : iterable of str
        Columns of the study's rows besides ``ROW_KEYS``: a line without them is not a row.
    fuller : list of dict, optional
        When ``specs`` are a reduced run: the specs of the whole study. The folder may not hold
        runs of it that ``specs`` leave out (a fuller run, whose report this one would overwrite).

    Returns
    -------
    rows : list of dict
        Reused and new rows together.
    n_done, n_todo : int
        Rows reused from the file, and runs executed now.

    Raises
    ------
    StudyError
        When another study holds the folder, or (``fuller``) it holds a fuller run.
    """
    out = Path(out)
    results_path = out / RESULTS_FILE
    with output_lock(out):
        results, skipped = scan_results(results_path, required)
        if fuller is not None:
            _refuse_reduced_over_fuller(out, specs, fuller, results)
        if skipped:
            print(f"warning: {_skipped_message(results_path, skipped)}", file=sys.stderr, flush=True)
        done, todo = finished_and_todo(specs, results)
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
