"""Whole-file compression wrappers: ``.xz`` (LZMA), ``.gz`` (RFC 1952) and ``.bz2`` (bzip2).

A cloud file may be wrapped as a whole (``bun000.ply.xz``): the last suffix names the compression,
the one before it the format. :func:`split_suffixes` tells them apart, :func:`unwrap` and
:func:`wrap` are each other's inverse.
"""

from __future__ import annotations

import bz2
import gzip
import lzma
from pathlib import PurePath

from ..types import RegistrationError
from .formats._common import fail

__all__ = ["WRAPPERS", "split_suffixes", "unwrap", "wrap"]

WRAPPERS = (".xz", ".gz", ".bz2")
_COMPRESS = {".xz": lzma.compress, ".gz": lambda data: gzip.compress(data, mtime=0), ".bz2": bz2.compress}


def split_suffixes(path: str | PurePath) -> tuple[str, str | None]:
    """``(format suffix, compression suffix or None)``, lower-case: ``a.PLY.xz`` -> ``(".ply", ".xz")``.

    A suffix is what ``pathlib`` calls one (``.ply`` alone is a name without a suffix); a missing
    one is ``""`` (``a.gz`` -> ``("", ".gz")``).
    """
    p = PurePath(path)
    suffix = p.suffix.lower()
    if suffix in WRAPPERS:
        return PurePath(p.stem).suffix.lower(), suffix
    return suffix, None


def unwrap(data: bytes, wrapper: str, name: str) -> bytes:
    """Decompress the bytes of a ``.xz``, ``.gz`` or ``.bz2`` file.

    Parameters
    ----------
    data : bytes
        The compressed file's contents.
    wrapper : {".xz", ".gz", ".bz2"}
        The compression, from the file's last suffix.
    name : str
        File name quoted in error messages.

    Returns
    -------
    bytes
        The decompressed contents.

    Raises
    ------
    RegistrationError
        When the stream is corrupt or truncated, decompresses to nothing, or to more than the
        readers' byte budget (:mod:`registration.io.limits`: it is decompressed as a stream and
        abandoned there, never whole in memory).
    """
    if wrapper not in _COMPRESS:
        raise fail(name, f"unknown compression {wrapper!r}")
    from .limits import decompress_capped  # streamed, within the readers' byte budget; refuses empty output

    return decompress_capped(data, wrapper, name)


def wrap(data: bytes, wrapper: str) -> bytes:
    """Compress ``data`` for a ``.xz``, ``.gz`` or ``.bz2`` file (the inverse of :func:`unwrap`).

    Parameters
    ----------
    data : bytes
        Uncompressed contents.
    wrapper : {".xz", ".gz", ".bz2"}
        The compression. ``.gz`` streams are written with ``mtime=0``: the same cloud gives the
        same bytes.

    Returns
    -------
    bytes
        The compressed stream.
    """
    compress = _COMPRESS.get(wrapper)
    if compress is None:
        raise RegistrationError(f"unknown compression {wrapper!r}")
    return compress(data)
