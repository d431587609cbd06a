"""Reading clouds from files (2D for now: scans from CARMEN logs, plain point files).

``load_cloud(path)`` accepts:

* ``log.clf`` / ``log.clf.bz2`` with ``#N`` appended: scan number N (0-based) of the log;
  ``#tT`` picks the scan whose timestamp is nearest to T seconds;
* ``.npy``: an ``(N, 2)`` or ``(N, 3)`` float array;
* ``.txt`` / ``.xyz`` / ``.csv``: 2 or 3 numeric columns (commas or whitespace; a header line is
  skipped; extra columns are ignored beyond the first 3 for ``.xyz``).

Anything else, or a file that cannot be read, raises ``RegistrationError`` naming the file.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from ..types import Cloud, RegistrationError
from .scans2d import read_carmen, scan_to_cloud

_TEXT = (".txt", ".xyz", ".csv")


def _split_selector(spec: str) -> tuple[str, str | None]:
    if "#" in spec:
        path, sel = spec.rsplit("#", 1)
        return path, sel
    return spec, None


def _is_log(path: str) -> bool:
    return path.endswith(".clf") or path.endswith(".clf.bz2") or path.endswith(".clf.gz")


def load_cloud(spec: str | os.PathLike, max_range: float = 50.0) -> Cloud:
    """Read a cloud or a scan from ``spec`` (see the module docstring for the accepted forms)."""
    path, sel = _split_selector(str(spec))
    p = Path(path)
    if not p.exists():
        raise RegistrationError(f"{path}: no such file")
    if p.is_dir():
        raise RegistrationError(f"{path}: is a directory, not a file")
    if _is_log(path):
        scans = read_carmen(p)
        if sel is None:
            raise RegistrationError(f"{path}: a log holds {len(scans)} scans; pick one as {path}#INDEX")
        try:
            if sel.startswith("t"):
                ts = float(sel[1:])
                i = int(np.argmin([abs(s.timestamp - ts) for s in scans]))
            else:
                i = int(sel)
        except ValueError:
            raise RegistrationError(f"{spec}: bad scan selector {sel!r} (use #INDEX or #tTIMESTAMP)") from None
        if not -len(scans) <= i < len(scans):
            raise RegistrationError(f"{spec}: scan {i} out of range (the log has {len(scans)})")
        return scan_to_cloud(scans[i], max_range=max_range)
    if sel is not None:
        raise RegistrationError(f"{spec}: '#' selectors only apply to .clf logs")
    if p.stat().st_size == 0:
        raise RegistrationError(f"{path}: empty file")
    suffix = p.suffix.lower()
    if suffix == ".npy":
        try:
            arr = np.load(p, allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise RegistrationError(f"{path}: not a readable .npy file ({exc})") from None
    elif suffix in _TEXT:
        arr = _read_text(p)
    else:
        raise RegistrationError(
            f"{path}: unsupported file type {suffix or '(no extension)'!r}; "
            "supported: .npy, .txt, .xyz, .csv, .clf[.bz2]#N"
        )
    arr = np.asarray(arr)
    if arr.ndim != 2 or arr.shape[1] < 2:
        raise RegistrationError(f"{path}: expected 2 or 3 columns of coordinates, got shape {arr.shape}")
    if arr.shape[1] > 3:
        arr = arr[:, :3]
    if not np.issubdtype(arr.dtype, np.number):
        raise RegistrationError(f"{path}: coordinates are not numeric")
    return Cloud(arr.astype(float))


def _read_text(p: Path) -> np.ndarray:
    try:
        lines = p.read_text(errors="strict").splitlines()
    except UnicodeDecodeError:
        raise RegistrationError(f"{p}: not a text file") from None
    rows = []
    ncol = None
    for lineno, line in enumerate(lines, 1):
        s = line.strip()
        if not s or s.startswith("#") or s.startswith("//"):
            continue
        parts = s.replace(",", " ").replace(";", " ").split()
        try:
            vals = [float(x) for x in parts]
        except ValueError:
            if not rows and lineno <= 1:
                continue  # a header line
            raise RegistrationError(f"{p}:{lineno}: non-numeric value in {s[:40]!r}") from None
        if ncol is None:
            ncol = len(vals)
        if len(vals) != ncol:
            raise RegistrationError(f"{p}:{lineno}: {len(vals)} columns, expected {ncol}")
        rows.append(vals)
    if not rows:
        raise RegistrationError(f"{p}: no numeric rows")
    return np.array(rows, dtype=float)


def write_atomic(path: str | os.PathLike, data: bytes | str) -> None:
    """Write a file whole or not at all: to a temporary name in the same folder, then rename."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    mode = "wb" if isinstance(data, bytes) else "w"
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
