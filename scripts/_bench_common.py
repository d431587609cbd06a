"""Helpers shared by the speed benchmarks in ``scripts/``: environment header, timing, tables.

Nothing here knows about ICP; ``bench_2d.py`` (and any later benchmark) builds its workloads on top.
Timing rules used throughout: ``time.perf_counter``, medians over repeats, methods interleaved
(see ``interleaved``) so that slow phases of the machine hit every method alike.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import scipy
from scipy.spatial import cKDTree

REPO = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- environment
def _git_revision() -> str:
    try:
        out = subprocess.run(
            ["git", "-C", str(REPO), "describe", "--always", "--dirty"],
            capture_output=True, text=True, timeout=5, check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "unknown"


def environment() -> list[tuple[str, str]]:
    """(key, value) rows for the header: cores, library versions, interpreter, revision."""
    try:
        import registration

        reg_version = getattr(registration, "__version__", "?")
    except ImportError:  # pragma: no cover - the benchmark imports it anyway
        reg_version = "not importable"
    threads = {k: os.environ[k] for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
               if k in os.environ}
    return [
        ("cpu cores (os.cpu_count)", str(os.cpu_count())),
        ("numpy", np.__version__),
        ("scipy", scipy.__version__),
        ("python", f"{platform.python_implementation()} {platform.python_version()}"),
        ("platform", f"{platform.system()} {platform.release()} {platform.machine()}"),
        ("registration", f"{reg_version} (git {_git_revision()})"),
        ("BLAS thread env", ", ".join(f"{k}={v}" for k, v in threads.items()) or "unset"),
        ("load average at start", _load()),
    ]


def _load() -> str:
    try:
        return " / ".join(f"{x:.2f}" for x in os.getloadavg()) + " (1 / 5 / 15 min; > cores means a noisy machine)"
    except OSError:
        return "unknown"


# ----------------------------------------------------------------------------- timing
def timed(fn: Callable, *args, **kwargs) -> tuple[float, object]:
    """Seconds taken by one call of ``fn`` (perf_counter) and its return value."""
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return time.perf_counter() - t0, out


def interleaved(items: Sequence, rep: int, salt: int = 0) -> list:
    """``items`` rotated by ``rep + salt``: every repeat runs the methods in a different order."""
    if not items:
        return []
    k = (rep + salt) % len(items)
    return list(items[k:]) + list(items[:k])


def kd_matcher_tree(target_points: np.ndarray) -> cKDTree:
    """A tree built exactly as ``registration.correspondences.KDTreeMatcher`` builds it."""
    return cKDTree(target_points, balanced_tree=False, compact_nodes=False)


def kd_query_seconds(tree: cKDTree, query: np.ndarray, bound: float | None, inner: int = 20) -> float:
    """Mean seconds of one ``tree.query(query, k=1, workers=1, distance_upper_bound=bound)``.

    One call of this is one "repeat": ``inner`` back-to-back queries, averaged, so that a query of
    a few tens of microseconds is not lost in timer noise. Take the median of several repeats.
    """
    b = np.inf if bound is None else float(bound)
    t0 = time.perf_counter()
    for _ in range(inner):
        tree.query(query, k=1, distance_upper_bound=b, workers=1)
    return (time.perf_counter() - t0) / inner


def med(x) -> float:
    """Median of a non-empty sequence (NaN for an empty one)."""
    a = np.asarray(x, dtype=float)
    return float(np.median(a)) if a.size else float("nan")


def pct(x, q: float) -> float:
    a = np.asarray(x, dtype=float)
    return float(np.percentile(a, q)) if a.size else float("nan")


def verdict(value: float, target: float) -> str:
    """``PASS`` when ``value <= target`` else ``MISS``."""
    return "PASS" if value <= target else "MISS"


# ----------------------------------------------------------------------------- output
class Output:
    """Prints tables with ``rich`` when it is installed (and not switched off), else plain text."""

    def __init__(self, plain: bool = False) -> None:
        self.console = None
        if not plain:
            try:
                from rich.console import Console

                self.console = Console(width=max(100, _terminal_width()))
            except ImportError:
                self.console = None

    def header(self, title: str, rows: list[tuple[str, str]]) -> None:
        self.table(title, ["", ""], [list(r) for r in rows], show_header=False)

    def table(self, title: str, columns: list[str], rows: list[list[str]], caption: str | None = None,
              show_header: bool = True) -> None:
        if self.console is not None:
            from rich.markup import escape
            from rich.table import Table

            t = Table(title=escape(title), caption=None if caption is None else escape(caption),
                      show_header=show_header, caption_justify="left", title_justify="left")
            for i, c in enumerate(columns):
                t.add_column(escape(c), justify="left" if i < 2 else "right", overflow="fold")
            for r in rows:
                t.add_row(*(escape(x) for x in r))
            self.console.print(t)
            return
        widths = [len(c) if show_header else 0 for c in columns]
        for r in rows:
            widths = [max(w, len(s)) for w, s in zip(widths, r, strict=True)]

        def line(cells):
            return "  ".join(s.ljust(w) if i < 2 else s.rjust(w) for i, (s, w) in enumerate(zip(cells, widths,
                                                                                              strict=True)))

        print(f"\n{title}")
        if show_header:
            print(line(columns))
            print("  ".join("-" * w for w in widths))
        for r in rows:
            print(line(r))
        if caption:
            print(caption)

    def note(self, text: str) -> None:
        if self.console is not None:
            from rich.markup import escape

            self.console.print(escape(text), highlight=False)
        else:
            print(text)


def _terminal_width() -> int:
    try:
        return os.get_terminal_size(sys.stdout.fileno()).columns
    except OSError:
        return 160


# ----------------------------------------------------------------------------- added for bench_3d.py
def package_versions(dists: Sequence[str]) -> list[tuple[str, str]]:
    """(name, installed version) rows for the header; ``not installed`` for a missing distribution."""
    from importlib.metadata import PackageNotFoundError, version

    rows = []
    for d in dists:
        try:
            rows.append((d, version(d)))
        except PackageNotFoundError:
            rows.append((d, "not installed"))
    return rows


def usable_cores() -> str:
    """Cores this process may run on (``sched_getaffinity``) next to ``os.cpu_count``."""
    try:
        aff = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        aff = None
    return f"{os.cpu_count()} (usable by this process: {aff if aff is not None else 'unknown'})"


def pin_thread_env(n: int, guard: str = "BENCH_THREADS_PINNED") -> None:
    """Re-execute the script once with ``OMP/OPENBLAS/MKL_NUM_THREADS = n`` in its environment.

    BLAS reads these variables when numpy is first imported, so they cannot be changed from inside
    a running benchmark; ``guard`` (set in the child) stops the re-execution from looping.
    """
    keys = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    if os.environ.get(guard) == str(n) and all(os.environ.get(k) == str(n) for k in keys):
        return
    env = dict(os.environ)
    env.update({k: str(n) for k in keys})
    env[guard] = str(n)
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], env)


def fmt_ms(seconds: float | None) -> str:
    """Milliseconds, 2 decimals below 10 ms, 1 below 1 s, none above; ``-`` for None/NaN."""
    if seconds is None or not np.isfinite(seconds):
        return "-"
    ms = seconds * 1e3
    return f"{ms:.2f}" if ms < 10 else f"{ms:.1f}" if ms < 1000 else f"{ms:.0f}"


# ----------------------------------------------------------------------------- added for the compiled core
#: the two implementations of our loop: the compiled core (``registration._core``) and the numpy reference
IMPLS = ("core", "numpy")


def core_status() -> tuple[bool, str]:
    """Whether the compiled core loads, and ``registration.compiled.status()`` with the numpy switch cleared.

    This is what the "core" rows run (they clear ``REGISTRATION_PURE_PYTHON`` themselves, see
    ``implementation``), whatever the variable says in the benchmark's own environment.
    """
    from registration import compiled

    with implementation("core"):
        return compiled.core() is not None, compiled.status()


@contextmanager
def implementation(impl: str) -> Iterator[None]:
    """Run the body with our loop's implementation ``impl``: ``"numpy"`` sets ``REGISTRATION_PURE_PYTHON=1``,
    ``"core"`` removes it (``registration.compiled`` reads it at every registration); restored afterwards.

    Enter it outside a timer: it costs a ``putenv``, which is not the registration's.
    """
    from registration.compiled import PURE_ENV

    if impl not in IMPLS:
        raise ValueError(f"implementation {impl!r}: one of {IMPLS}")
    old = os.environ.get(PURE_ENV)
    if impl == "numpy":
        os.environ[PURE_ENV] = "1"
    else:
        os.environ.pop(PURE_ENV, None)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(PURE_ENV, None)
        else:
            os.environ[PURE_ENV] = old


def core_rows(available: bool, text: str) -> list[tuple[str, str]]:
    """Header rows saying what the "core" and "numpy" rows run."""
    return [
        ('"core" rows', text + ("" if available else "  -> the core rows are printed as 'not built'")),
        ('"numpy" rows', "numpy loop (REGISTRATION_PURE_PYTHON=1 set around each timed call)"),
    ]
