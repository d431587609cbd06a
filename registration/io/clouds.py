"""Reading and writing clouds: 2D scans from CARMEN logs, plain point files, 3D point-cloud formats.

``load_cloud(path)`` accepts:

* ``log.clf`` / ``log.clf.bz2`` with ``#N`` appended: scan number N (0-based) of the log;
  ``#tT`` picks the scan whose timestamp is nearest to T seconds;
* ``.npy``: an ``(N, 2)`` or ``(N, 3)`` float array;
* ``.txt`` / ``.xyz`` / ``.csv``: 2 or 3 numeric columns (commas or whitespace; a header line is
  skipped; extra columns are ignored beyond the first 3 for ``.xyz``);
* ``.pcd`` (PCL; ascii, binary, binary_compressed), ``.ply`` (ascii, binary either endian),
  ``.bin`` (KITTI float32 x y z intensity), ``.las`` / ``.laz`` (laspy): see ``formats3d``;
* any of these except logs wrapped in ``.xz``, ``.gz`` or ``.bz2`` (``bun000.ply.xz``).

Anything else, or a file that cannot be read whole, raises ``RegistrationError`` naming the file.

``save_cloud(path, cloud)`` writes ``.pcd``, ``.ply``, ``.bin``, ``.npy``, ``.xyz`` / ``.txt`` /
``.csv`` (optionally wrapped in ``.xz`` / ``.gz`` / ``.bz2``) through ``write_atomic``.
"""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path

import numpy as np

from ..types import Cloud, RegistrationError
from . import formats3d
from .ranges_csv import is_ranges_csv, read_ranges_csv
from .scans2d import read_carmen, scan_to_cloud

_TEXT = (".txt", ".xyz", ".csv")
_READERS_3D = {
    ".pcd": formats3d.read_pcd,
    ".ply": formats3d.read_ply,
    ".bin": formats3d.read_kitti_bin,
    ".las": formats3d.read_las,
    ".laz": formats3d.read_las,
}
_SUPPORTED = ".npy, .txt, .xyz, .csv, .pcd, .ply, .bin, .las, .laz (optionally .xz/.gz/.bz2), .clf[.bz2]#N"


def _suffixes(p: Path) -> tuple[str, str | None]:
    """(format suffix, compression suffix or None): ``a.ply.xz`` -> (".ply", ".xz")."""
    suffix = p.suffix.lower()
    if suffix in formats3d.WRAPPERS:
        return Path(p.stem).suffix.lower(), suffix
    return suffix, None


def _split_selector(spec: str) -> tuple[str, str | None]:
    if "#" in spec:
        path, sel = spec.rsplit("#", 1)
        return path, sel
    return spec, None


def _is_log(path: str) -> bool:
    return path.endswith(".clf") or path.endswith(".clf.bz2") or path.endswith(".clf.gz")


def load_cloud(spec: str | os.PathLike, max_range: float = 50.0) -> Cloud:
    """Read a cloud or a scan from ``spec``.

    Parameters
    ----------
    spec : str or path-like
        A file (see the module docstring for the accepted formats), or ``log.clf[.bz2]#N`` /
        ``#tT`` for one scan of a CARMEN log.
    max_range : float
        For log scans: ranges at or beyond this (m) are no-returns and dropped.

    Returns
    -------
    Cloud
        The points (float64) and, for PCD/PLY files that have them, the normals. Nothing is
        dropped: NaN points of organised PCDs and (0, 0, 0) returns stay for preprocessing.

    Raises
    ------
    RegistrationError
        With a one-line message that names the file, for a missing, unsupported, corrupt,
        truncated or inconsistent file. No other exception type escapes for a bad file.
    """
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
    if p.suffix.lower() == ".csv" and is_ranges_csv(p):
        try:
            row = None if sel is None else int(sel)
        except ValueError:
            raise RegistrationError(f"{spec}: bad scan selector {sel!r} (use #ROW)") from None
        return read_ranges_csv(p, row)
    if sel is not None:
        raise RegistrationError(f"{spec}: '#' selectors only apply to .clf logs and ranges .csv files")
    if p.stat().st_size == 0:
        raise RegistrationError(f"{path}: empty file")
    suffix, wrapper = _suffixes(p)
    if suffix not in _READERS_3D and suffix not in _TEXT and suffix != ".npy":
        shown = suffix + (wrapper or "") if suffix else (wrapper or "(no extension)")
        raise RegistrationError(f"{path}: unsupported file type {shown!r}; supported: {_SUPPORTED}")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise RegistrationError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if wrapper is not None:
        data = formats3d.unwrap(data, wrapper, path)
    if suffix in _READERS_3D:
        try:
            return _READERS_3D[suffix](data, path)
        except RegistrationError:
            raise
        except Exception as exc:  # noqa: BLE001 -- a reader bug must still reach the user as one line
            raise RegistrationError(
                f"{path}: unexpected reader failure ({type(exc).__name__}: {' '.join(str(exc).split())})"
            ) from exc
    if suffix == ".npy":
        try:
            arr = np.load(io.BytesIO(data), allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise RegistrationError(f"{path}: not a readable .npy file ({exc})") from None
    else:
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            raise RegistrationError(f"{path}: not a text file") from None
        arr = _read_text(path, text)
    arr = np.asarray(arr)
    if arr.ndim != 2 or arr.shape[1] < 2:
        raise RegistrationError(f"{path}: expected 2 or 3 columns of coordinates, got shape {arr.shape}")
    if arr.shape[1] > 3:
        arr = arr[:, :3]
    if not np.issubdtype(arr.dtype, np.number):
        raise RegistrationError(f"{path}: coordinates are not numeric")
    return Cloud(arr.astype(float))


def _read_text(p: str, text: str) -> np.ndarray:
    lines = text.splitlines()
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
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual permissions
    try:
        with os.fdopen(fd, mode) as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_cloud(path: str | os.PathLike, cloud: Cloud, *, ascii: bool = False, float32: bool = False) -> None:
    """Write ``cloud`` to ``path`` in the format its suffix names, whole or not at all.

    Parameters
    ----------
    path : str or path-like
        Target file. ``.pcd`` (PCD v0.7, ``DATA binary``, or ``DATA ascii`` with ``ascii=True``),
        ``.ply`` (binary little endian), ``.bin`` (KITTI float32 ``x y z intensity``, intensity
        0), ``.npy`` (the ``(N, d)`` float64 points), ``.xyz`` / ``.txt`` (space-separated) or
        ``.csv`` (comma-separated), 17 significant digits. Any of them may be wrapped as
        ``.xz`` / ``.gz`` / ``.bz2``. ``.pcd``, ``.ply`` and ``.bin`` need a 3D cloud; PCD and PLY
        store normals when the cloud has them.
    cloud : Cloud
        The cloud to write.
    ascii : bool
        For ``.pcd``: write ``DATA ascii`` instead of ``DATA binary``.
    float32 : bool
        For ``.pcd`` and ``.ply``: store float32 (as PCL's point types and most viewers expect)
        instead of float64 (exact round trip). ``.bin`` is always float32.

    Raises
    ------
    RegistrationError
        For an unsupported suffix, a 2D cloud in a 3D-only format, or a file that cannot be written.
    """
    p = Path(path)
    suffix, wrapper = _suffixes(p)
    try:
        data = _encode(suffix, cloud, ascii=ascii, float32=float32)
    except RegistrationError as exc:
        raise RegistrationError(f"{path}: {exc}") from None
    if wrapper is not None:
        data = formats3d.wrap(data, wrapper)
    try:
        write_atomic(p, data)
    except OSError as exc:
        raise RegistrationError(f"{path}: cannot write ({exc.strerror or exc})") from None


def _encode(suffix: str, cloud: Cloud, *, ascii: bool, float32: bool) -> bytes:
    if suffix == ".pcd":
        data = formats3d.encode_pcd(cloud, ascii=ascii, float32=float32)
    elif suffix == ".ply":
        data = formats3d.encode_ply(cloud, float32=float32)
    elif suffix == ".bin":
        data = formats3d.encode_kitti_bin(cloud)
    elif suffix == ".npy":
        buf = io.BytesIO()
        np.save(buf, np.asarray(cloud.points, dtype=np.float64), allow_pickle=False)
        data = buf.getvalue()
    elif suffix in _TEXT:
        buf = io.StringIO()
        np.savetxt(buf, cloud.points, fmt="%.17g", delimiter="," if suffix == ".csv" else " ")
        data = buf.getvalue().encode("ascii")
    else:
        raise RegistrationError(
            f"cannot write {suffix or '(no extension)'!r}; use .pcd, .ply, .bin, .npy, .xyz, .txt or .csv"
        )
    return data
