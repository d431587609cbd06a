"""Resource limits of the readers: a point cap, the byte budget it implies, and capped reads.

A hostile or broken file must not take the machine down: a 7.8 kB ``.bz2`` that unpacks to
10 GiB, a header that claims 10^12 points, a symlink to ``/dev/zero`` or a FIFO named ``.csv``.
Every read therefore goes through :func:`read_capped`:

* only regular files are opened (a FIFO, a socket or a character device such as ``/dev/zero``
  is refused before it is opened, so nothing blocks or reads forever);
* a stored file larger than the byte budget is refused from its size, before it is read;
* a compressed file is decompressed as a stream, in chunks, and abandoned as soon as its output
  passes the budget (never decompressed whole in memory first).

The budget is ``max_points * BYTES_PER_POINT``: enough for any of our formats to hold
``max_points`` points with their attributes (a text row of three 17-digit numbers is ~60 bytes),
so no file that could hold at most ``max_points`` points is refused for its size. After reading,
``load_cloud`` also refuses a cloud of more than ``max_points`` points.

``max_points`` is :data:`DEFAULT_MAX_POINTS` unless the ``REGISTRATION_MAX_POINTS`` environment
variable, the CLI's ``--max-points`` or :func:`max_points_limit` says otherwise.
"""

from __future__ import annotations

import bz2
import contextlib
import contextvars
import lzma
import os
import stat
import zlib
from collections.abc import Iterator
from pathlib import Path

from ..types import RegistrationError

__all__ = ["BYTES_PER_POINT", "DEFAULT_MAX_POINTS", "byte_budget", "check_regular_file", "max_points",
           "max_points_limit", "read_capped"]

DEFAULT_MAX_POINTS = 30_000_000
"""Default point cap: 100x a 128-beam spinning LiDAR's scan (~260k points), and a LAS survey tile
of tens of millions of points still reads. Raise it with ``--max-points`` for bigger files."""

BYTES_PER_POINT = 64
"""Bytes a file may spend per point (see the module docstring)."""

_CHUNK = 1 << 20  # decompression output chunk (bytes)

_limit: contextvars.ContextVar[int | None] = contextvars.ContextVar("registration_max_points", default=None)


def max_points() -> int:
    """The point cap in force: :func:`max_points_limit`'s, else ``$REGISTRATION_MAX_POINTS``, else the default."""
    v = _limit.get()
    if v is not None:
        return v
    env = os.environ.get("REGISTRATION_MAX_POINTS")
    if env:
        try:
            n = int(float(env))
        except ValueError:
            raise RegistrationError(f"REGISTRATION_MAX_POINTS={env!r}: not a number of points") from None
        if n < 1:
            raise RegistrationError(f"REGISTRATION_MAX_POINTS={env!r}: must be at least 1")
        return n
    return DEFAULT_MAX_POINTS


def byte_budget() -> int:
    """The most bytes a cloud file may hold (stored, or once decompressed)."""
    return max_points() * BYTES_PER_POINT


@contextlib.contextmanager
def max_points_limit(n: int | None) -> Iterator[None]:
    """Within the block, readers refuse files of more than ``n`` points (None: keep the current cap)."""
    if n is not None and n < 1:
        raise RegistrationError(f"max_points {n}: must be at least 1")
    token = _limit.set(n if n is not None else _limit.get())
    try:
        yield
    finally:
        _limit.reset(token)


def _human(n: float) -> str:
    for unit in ("bytes", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} TB"  # pragma: no cover


def _over_budget(name: str, what: str) -> RegistrationError:
    cap = max_points()
    return RegistrationError(
        f"{name}: {what} more than the {_human(byte_budget())} limit for files of at most {cap:,} points "
        f"(raise it with --max-points or REGISTRATION_MAX_POINTS)"
    )


def check_regular_file(path: Path, name: str) -> os.stat_result:
    """``os.stat`` of ``path`` (following symlinks) when it is a regular file; else a one-line error.

    Refuses directories, FIFOs, sockets and devices (``/dev/zero`` behind a ``.csv`` symlink): reading
    one would block, never end, or read something that is not a file.
    """
    try:
        st = path.stat()
    except FileNotFoundError:
        raise RegistrationError(f"{name}: no such file") from None
    except OSError as exc:
        raise RegistrationError(f"{name}: cannot read ({exc.strerror or exc})") from None
    mode = st.st_mode
    if stat.S_ISDIR(mode):
        raise RegistrationError(f"{name}: is a directory, not a file")
    if not stat.S_ISREG(mode):
        kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode)
                else "a character device" if stat.S_ISCHR(mode) else "a block device" if stat.S_ISBLK(mode)
                else "not a regular file")
        raise RegistrationError(f"{name}: is {kind}, not a regular file; only regular files are read")
    return st


def _decompressor(wrapper: str):
    if wrapper == ".xz":
        return lzma.LZMADecompressor()
    if wrapper == ".bz2":
        return bz2.BZ2Decompressor()
    if wrapper == ".gz":
        return zlib.decompressobj(wbits=16 + zlib.MAX_WBITS)  # gzip header and trailer
    raise RegistrationError(f"unknown compression {wrapper!r}")


def decompress_capped(data: bytes, wrapper: str, name: str, budget: int | None = None) -> bytes:
    """Decompress a whole ``.xz`` / ``.gz`` / ``.bz2`` stream, giving up once it passes ``budget`` bytes.

    Concatenated streams (``cat a.gz b.gz``, multi-stream bzip2 or xz) are decompressed one after
    the other, as ``gzip`` / ``bzip2`` / ``xz`` do. Peak memory is the output so far plus one chunk.

    Raises
    ------
    RegistrationError
        For a corrupt or truncated stream, output beyond the budget, or no output at all.
    """
    budget = byte_budget() if budget is None else budget
    out = bytearray()
    pending = data
    try:
        while True:
            d = _decompressor(wrapper)
            is_zlib = wrapper == ".gz"
            feed = pending
            while not d.eof:
                chunk = d.decompress(feed, _CHUNK)
                out += chunk
                if len(out) > budget:
                    raise _over_budget(name, f"{wrapper} stream decompresses to")
                # zlib hands back the input it has not used; bz2 / lzma keep it and want b"" next
                feed = d.unconsumed_tail if is_zlib else b""
                stalled = (not feed) if is_zlib else d.needs_input
                if not chunk and stalled and not d.eof:
                    raise RegistrationError(f"{name}: corrupt or truncated {wrapper} stream (ends early)")
            pending = d.unused_data
            if not pending.strip(b"\0"):  # trailing zero padding is not another stream
                break
    except (lzma.LZMAError, OSError, EOFError, zlib.error) as exc:
        raise RegistrationError(f"{name}: corrupt or truncated {wrapper} stream ({exc})") from None
    if not out:
        raise RegistrationError(f"{name}: empty after {wrapper} decompression")
    return bytes(out)


def read_capped(path: Path, name: str, wrapper: str | None = None) -> bytes:
    """The bytes of a regular file, decompressed when ``wrapper`` names a compression, within the budget.

    Parameters
    ----------
    path : Path
        The file (symlinks followed).
    name : str
        File name quoted in error messages.
    wrapper : {".xz", ".gz", ".bz2"} or None
        Whole-file compression to undo.

    Raises
    ------
    RegistrationError
        For a file that is not a regular file, is larger than the budget stored or decompressed,
        cannot be read, or is a corrupt compressed stream.
    """
    st = check_regular_file(path, name)
    budget = byte_budget()
    if st.st_size > budget:
        raise _over_budget(name, f"holds {_human(st.st_size)},")
    try:
        with open(path, "rb") as fh:
            data = fh.read(budget + 1)  # the size may have changed since the stat
    except OSError as exc:
        raise RegistrationError(f"{name}: cannot read ({exc.strerror or exc})") from None
    if len(data) > budget:
        raise _over_budget(name, "grew while being read to")
    if wrapper is None:
        return data
    return decompress_capped(data, wrapper, name, budget)
