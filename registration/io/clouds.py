"""Reading and writing clouds through the format registry (:mod:`registration.io.formats`).

``load_cloud(path)`` reads any registered format: point files (PCD, PLY, KITTI ``.bin``, LAS/LAZ,
``.npy``, text tables), optionally wrapped whole in ``.xz`` / ``.gz`` / ``.bz2`` (``bun000.ply.xz``),
and single scans of multi-scan files picked with a ``#`` selector (``log.clf.bz2#12``,
``scans.csv#0``). ``save_cloud(path, cloud)`` writes the formats that have a writer. The list, with
one line per format, is ``registration.io.formats.FORMATS.describe()``; ``cloud_suffixes()`` gives
the suffixes a folder of frames may hold.

How a file is matched to a format is described in :mod:`registration.io.formats`. Anything that is
not a registered format, or a file that cannot be read whole, raises ``RegistrationError`` with a
one-line message that names the file.
"""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path, PurePath
from typing import Any

import numpy as np

from ..registry import Registry
from ..types import Cloud, RegistrationError
from .compression import WRAPPERS, split_suffixes, wrap
from .formats import FORMATS, CloudFormat, WriteOptions
from .limits import check_regular_file, max_points, max_points_limit, read_capped

__all__ = ["check_writable", "cloud_suffixes", "find_format", "load_cloud", "save_cloud", "supported_suffixes",
           "write_atomic"]

def _stray_selector() -> str:
    """Which formats take a ``#`` selector, from the registry."""
    takers = [f"{'/'.join(f.suffixes)} ({f.name})" for f in FORMATS.entries() if f.selector]
    return "'#' selectors only apply to " + " and ".join(takers) + " files"


# ----------------------------------------------------------------------------------------------
# the registry, read


def _claim(fmt: CloudFormat, name: str) -> tuple[str, str | None] | None:
    """``(format suffix, compression suffix or None)`` when ``fmt``'s suffixes claim the lower-case
    file ``name``; None otherwise. A suffix needs a non-empty stem before it (``.ply`` alone has none)."""
    for s in fmt.suffixes:
        if len(name) > len(s) and name.endswith(s):
            return s, None
    if fmt.wrappable:
        for w in WRAPPERS:
            if name.endswith(w):
                inner = name[: -len(w)]
                for s in fmt.suffixes:
                    if len(inner) > len(s) and inner.endswith(s):
                        return s, w
    return None


def find_format(path: str | os.PathLike, registry: Registry[CloudFormat] | None = None
                ) -> tuple[CloudFormat | None, str | None]:
    """The format that reads ``path``, and the compression suffix it is wrapped in.

    Parameters
    ----------
    path : str or path-like
        The file (without any ``#`` selector). Only its name is looked at, except by the content
        sniffers of formats that share a suffix (the ranges CSV), which open it.
    registry : Registry, optional
        The formats to choose from (default :data:`~registration.io.formats.FORMATS`).

    Returns
    -------
    (CloudFormat or None, str or None)
        The first format by ``order`` whose suffixes claim the name, a sniffing format ahead of the
        others when its sniffer recognises the file; ``(None, None)`` when none does.
    """
    registry = FORMATS if registry is None else registry
    name = PurePath(path).name.lower()
    fallback: tuple[CloudFormat | None, str | None] = (None, None)
    for fmt in registry.entries():
        hit = _claim(fmt, name)
        if hit is None:
            continue
        if fmt.sniff is None:
            if fallback[0] is None:
                fallback = (fmt, hit[1])
        elif fmt.sniff(Path(path)):
            return fmt, hit[1]
    return fallback


def _unique(items: Iterable[str]) -> list[str]:
    return list(dict.fromkeys(items))


def supported_suffixes(registry: Registry[CloudFormat] | None = None) -> str:
    """The "supported: ..." list of ``load_cloud``'s unsupported-type message, built from the registry.

    The suffixes of the formats that may be wrapped come first, then the others' with their
    selector syntax (``.clf, .clf.bz2, .clf.gz with #N ...``); a suffix is listed once.
    """
    entries = (FORMATS if registry is None else registry).entries()
    wrappable = _unique(s for f in entries if f.wrappable for s in f.suffixes)
    parts = [", ".join(wrappable) + f" (optionally {'/'.join(WRAPPERS)})"] if wrappable else []
    listed = set(wrappable)
    for f in entries:
        new = [] if f.wrappable else [s for s in f.suffixes if s not in listed]
        listed.update(new)
        if new:
            parts.append(", ".join(new) + (f" with {f.selector}" if f.selector else ""))
    return ", ".join(parts)


def cloud_suffixes(wrapped: bool = True, registry: Registry[CloudFormat] | None = None) -> tuple[str, ...]:
    """The file-name endings ``load_cloud`` reads as plain cloud files: what a folder of frames may hold.

    Parameters
    ----------
    wrapped : bool
        Also list the compressed variants (``.ply.xz``, ``.ply.gz``, ``.ply.bz2``, ...) of the
        formats that may be wrapped, after the plain suffixes.
    registry : Registry, optional
        Default :data:`~registration.io.formats.FORMATS`.

    Returns
    -------
    tuple of str
        Lower-case, with the dot, by format ``order``: the suffixes of every format that reads a
        whole file as one cloud (no ``#`` selector; so not CARMEN logs). Match a file with
        ``path.name.lower().endswith(cloud_suffixes())``.
    """
    entries = [f for f in (FORMATS if registry is None else registry).entries() if f.selector is None]
    plain = _unique(s for f in entries for s in f.suffixes)
    if not wrapped:
        return tuple(plain)
    return tuple(plain + _unique(s + w for f in entries if f.wrappable for s in f.suffixes for w in WRAPPERS))


# ----------------------------------------------------------------------------------------------
# load_cloud


def _split_selector(spec: str) -> tuple[str, str | None]:
    """``(path, selector or None)``: a ``#`` starts a selector unless the whole spec names a file.

    ``scan#1.xyz`` is a file with a ``#`` in its name when it exists; ``log.clf#12`` is scan 12 of
    ``log.clf`` when no file is called ``log.clf#12``.
    """
    if "#" in spec and not os.path.lexists(spec):
        path, sel = spec.rsplit("#", 1)
        return path, sel
    return spec, None


def _unsupported(p: Path, path: str) -> RegistrationError:
    suffix, wrapper = split_suffixes(p)
    shown = suffix + (wrapper or "") if suffix else (wrapper or "(no extension)")
    return RegistrationError(f"{path}: unsupported file type {shown!r}; supported: {supported_suffixes()}")


def _file_bytes(p: Path, path: str, wrapper: str | None) -> bytes:
    """The file's bytes, unwrapped, within the readers' byte budget (:mod:`registration.io.limits`)."""
    try:
        return read_capped(p, path, wrapper)
    except MemoryError:
        raise RegistrationError(f"{path}: out of memory while reading it (lower the point cap with --max-points "
                                f"or REGISTRATION_MAX_POINTS)") from None


def _guarded(path: str, reader: Callable[..., Cloud], *args: Any) -> Cloud:
    """Run a reader; any exception but a RegistrationError (a reader bug) still reaches the user as one line."""
    try:
        return reader(*args)
    except RegistrationError:
        raise
    except MemoryError:
        raise RegistrationError(
            f"{path}: out of memory while reading it (lower the point cap with --max-points or "
            f"REGISTRATION_MAX_POINTS, or read a smaller file)"
        ) from None
    except Exception as exc:  # noqa: BLE001 -- a reader bug must still reach the user as one line
        raise RegistrationError(
            f"{path}: unexpected reader failure ({type(exc).__name__}: {' '.join(str(exc).split())})"
        ) from exc


def load_cloud(spec: str | os.PathLike, max_range: float = 50.0, *, max_points: int | None = None) -> Cloud:
    """Read a cloud or a scan from ``spec``.

    Parameters
    ----------
    spec : str or path-like
        A file of a registered format (see the module docstring), or ``file#SELECTOR`` for one
        scan of a multi-scan file: ``log.clf[.bz2|.gz]#N`` / ``#tT`` (scan N, 0-based, or the scan
        nearest to T s), ``scans.csv#ROW``.
    max_range : float
        For CARMEN log scans: ranges at or beyond this (m) are no-returns and dropped.
    max_points : int, optional
        Refuse files of more points than this, and files larger than it implies, stored or once
        decompressed (:mod:`registration.io.limits`; default ``$REGISTRATION_MAX_POINTS`` or
        ``DEFAULT_MAX_POINTS``). Compressed files are decompressed as a stream and abandoned at
        the limit; FIFOs, sockets and devices are refused before they are opened.

    Returns
    -------
    Cloud
        The points (float64, the file's frame and units) and, for PCD/PLY files that have them,
        the normals. Nothing is dropped: NaN points of organised PCDs and (0, 0, 0) returns stay
        for preprocessing.

    Raises
    ------
    RegistrationError
        With a one-line message that names the file, for a missing, unsupported, corrupt,
        truncated or inconsistent file, or one beyond the limits. No other exception type escapes
        for a bad file.
    """
    with max_points_limit(max_points):
        return _load(spec, max_range)


def _load(spec: str | os.PathLike, max_range: float) -> Cloud:
    path, sel = _split_selector(str(spec))
    p = Path(path)
    if sel is not None and not os.path.lexists(path):  # neither "a#b" nor "a" exists: name what was asked
        raise RegistrationError(f"{spec}: no such file")
    st = check_regular_file(p, path)  # before any sniffer opens it: a FIFO would block, /dev/zero never end
    fmt, wrapper = find_format(p)
    if fmt is not None and fmt.read_path is not None:
        return _checked(path, _guarded(path, fmt.read_path, path, sel, max_range))
    if sel is not None:
        raise RegistrationError(f"{spec}: {_stray_selector()}")
    if st.st_size == 0:
        raise RegistrationError(f"{path}: empty file")
    if fmt is None or fmt.read_bytes is None:
        raise _unsupported(p, path)
    return _checked(path, _guarded(path, fmt.read_bytes, _file_bytes(p, path, wrapper), path))


MAX_COORDINATE = 1e12
"""Largest finite coordinate magnitude accepted (m): 10^5 x Earth's radius, beyond any map frame.
Larger values are a unit or encoding error, and their squares overflow in float64 beyond 1e154."""


def _checked(path: str, cloud: Cloud) -> Cloud:
    """Refuse a cloud above the point cap, or with finite coordinates beyond :data:`MAX_COORDINATE`."""
    cap = max_points()
    if len(cloud) > cap:
        raise RegistrationError(f"{path}: {len(cloud):,} points, above the cap of {cap:,} "
                                f"(raise it with --max-points or REGISTRATION_MAX_POINTS)")
    with np.errstate(invalid="ignore"):
        a = np.abs(cloud.points)
        big = a > MAX_COORDINATE
        if big.any():
            big &= np.isfinite(a)
    n_big = int(big.any(axis=1).sum()) if big.any() else 0
    if n_big:
        worst = float(np.max(np.where(big, a, 0.0)))
        raise RegistrationError(f"{path}: {n_big} points have coordinates beyond {MAX_COORDINATE:g} m "
                                f"(up to {worst:.3g}): not metres, or not coordinates")
    return cloud


# ----------------------------------------------------------------------------------------------
# save_cloud


def write_atomic(path: str | os.PathLike, data: bytes | str) -> None:
    """Write a file whole or not at all: to a temporary name in the same folder, then rename."""
    target = Path(path)
    if target.exists() and not target.is_file():  # renaming over a device or FIFO would replace the node
        raise OSError(errno.EINVAL, "exists and is not a regular file", str(target))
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


def _writer_for(p: Path) -> tuple[CloudFormat, str, str | None]:
    """``(format, format suffix, compression suffix)`` of the first format with a writer that claims ``p``."""
    name = p.name.lower()
    writers = [f for f in FORMATS.entries() if f.write is not None]
    for fmt in writers:
        hit = _claim(fmt, name)
        if hit is not None:
            return fmt, hit[0], hit[1]
    suffix = split_suffixes(p)[0]
    listed = _unique(s for f in writers for s in f.suffixes)
    choices = " or ".join([", ".join(listed[:-1]), listed[-1]] if len(listed) > 1 else listed)
    raise RegistrationError(f"cannot write {suffix or '(no extension)'!r}; use {choices}")


def check_writable(path: str | os.PathLike, dim: int) -> None:
    """Raise now, before any work, when ``save_cloud(path, cloud)`` would refuse a ``dim``-D cloud.

    The format is found from the suffix, and its writer is run on a three-point cloud of that
    dimension (so a 3D-only format refuses a 2D scan here, not after a registration has run).
    """
    p = Path(path)
    try:
        fmt, suffix, _ = _writer_for(p)
        assert fmt.write is not None
        fmt.write(Cloud(np.eye(3, dim)), WriteOptions(suffix))
    except RegistrationError as exc:
        raise RegistrationError(f"{path}: {exc}") from None


def save_cloud(path: str | os.PathLike, cloud: Cloud, *, ascii: bool = False, float32: bool = False) -> None:
    """Write ``cloud`` to ``path`` in the format its suffix names, whole or not at all.

    Parameters
    ----------
    path : str or path-like
        Target file, of a registered format with a writer: ``.pcd`` (PCD v0.7, ``DATA binary``, or
        ``DATA ascii`` with ``ascii=True``), ``.ply`` (binary little endian), ``.bin`` (KITTI
        float32 ``x y z intensity``, intensity 0), ``.npy`` (the ``(N, d)`` float64 points),
        ``.xyz`` / ``.txt`` (space-separated) or ``.csv`` (comma-separated), 17 significant digits.
        Any of them may be wrapped as ``.xz`` / ``.gz`` / ``.bz2``. ``.pcd``, ``.ply`` and
        ``.bin`` need a 3D cloud; PCD and PLY store normals when the cloud has them.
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
    try:
        fmt, suffix, wrapper = _writer_for(p)
        assert fmt.write is not None  # _writer_for only returns formats with a writer
        data = fmt.write(cloud, WriteOptions(suffix, ascii=ascii, float32=float32))
    except RegistrationError as exc:
        raise RegistrationError(f"{path}: {exc}") from None
    if wrapper is not None:
        data = wrap(data, wrapper)
    try:
        write_atomic(p, data)
    except OSError as exc:
        raise RegistrationError(f"{path}: cannot write ({exc.strerror or exc})") from None
