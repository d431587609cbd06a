"""Cloud file formats: one module per format, each registered once in :data:`FORMATS`.

Every public module of this package describes one format as a :class:`CloudFormat` and registers
it at import time; the registry imports them all on first use (``registration.registry``). Nothing
else lists formats: ``load_cloud`` and ``save_cloud`` dispatch through the registry, and the
messages that name the supported suffixes, like ``registration.io.cloud_suffixes()``, are built
from it. Adding a format is one new module here plus its test: ``pts.py`` (Leica PTS, a reader and
a writer in ~90 lines) is the worked example; ``tests/test_formats.py`` builds a minimal one in a
throw-away registry. The registry tests then read every registered suffix, plain and wrapped, and
round-trip every writer; a format without a writer adds a sample file to their ``SAMPLES``.

Readers come in two kinds:

``read_bytes(data, name) -> Cloud``
    Most formats: ``data`` is the whole file, already unwrapped from ``.xz`` / ``.gz`` / ``.bz2``
    when the format allows wrapping, and ``name`` is the file name to start every message with.
``read_path(path, selector, max_range) -> Cloud``
    Files that hold several scans (CARMEN logs, ranges CSVs): the reader opens ``path`` itself
    and picks a scan with ``selector``, the text after ``#`` in ``load_cloud("log.clf#12")``
    (``None`` without one). ``max_range`` (m) is ``load_cloud``'s, for formats whose files do not
    give the sensor's range.

A reader raises :class:`~registration.types.RegistrationError` with a one-line message that names
the file for anything it cannot read whole; ``load_cloud`` turns any other exception into one.

Matching a file to a format (``registration.io.clouds``): the lower-case file name ends with one
of the format's ``suffixes`` (after a non-empty stem, as ``pathlib`` sees suffixes), or with one of
them plus ``.xz`` / ``.gz`` / ``.bz2`` when the format is ``wrappable``. A format with a ``sniff``
function claims a file only when ``sniff(path)`` says so, and then wins over the formats without one
that share its suffix (the ranges CSV over plain ``.csv`` tables); otherwise the first format by
``order`` wins.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ...registry import Registry
from ...types import Cloud

__all__ = ["FORMATS", "BytesReader", "CloudFormat", "PathReader", "Sniffer", "WriteOptions", "Writer"]


@dataclass(frozen=True)
class WriteOptions:
    """What ``save_cloud`` asks of a writer.

    Attributes
    ----------
    suffix : str
        The target's format suffix, lower-case, without the compression (``".csv"`` for
        ``a.csv.gz``): formats with several suffixes may write them differently.
    ascii : bool
        Prefer a text encoding where the format has one (PCD ``DATA ascii``).
    float32 : bool
        Store float32 instead of float64 where the format lets one choose (PCD, PLY).
    """

    suffix: str
    ascii: bool = False
    float32: bool = False


BytesReader = Callable[[bytes, str], Cloud]
"""``read_bytes(data, name) -> Cloud``: the unwrapped file contents and the name to quote."""
PathReader = Callable[[str, "str | None", float], Cloud]
"""``read_path(path, selector, max_range) -> Cloud``: a file path, the ``#`` selector or None, metres."""
Writer = Callable[[Cloud, WriteOptions], bytes]
"""``write(cloud, options) -> bytes``: the whole file, before any compression wrapper."""
Sniffer = Callable[[Path], bool]
"""``sniff(path) -> bool``: True when the file, as stored, is in this format (never raises)."""


@dataclass(frozen=True)
class CloudFormat:
    """One cloud file format, as the registry lists it.

    Attributes
    ----------
    name : str
        Registry key (``"pcd"``, ``"carmen"``).
    description : str
        One line: what the format is, with its specification.
    order : int
        Position in listings (the "supported: ..." message, ``cloud_suffixes()``, the writers'
        list); ties keep registration order.
    suffixes : tuple of str
        Lower-case file-name endings with the dot (``(".las", ".laz")``, ``(".clf", ".clf.bz2")``).
    read_bytes : BytesReader, optional
        Reader of the file's bytes; exactly one of ``read_bytes`` and ``read_path`` is given.
    read_path : PathReader, optional
        Reader that opens the file itself and takes the ``#`` selector.
    write : Writer, optional
        Encoder for ``save_cloud``; None for read-only formats.
    selector : str, optional
        One line on the ``#`` selector's syntax (``"#N (scan N, 0-based)"``), for formats that take
        one (``read_path`` readers only). Without it, ``load_cloud`` refuses ``#`` for the format.
    sniff : Sniffer, optional
        Content test for a format that shares a suffix with another (see the package docstring).
    wrappable : bool
        Whether ``.xz`` / ``.gz`` / ``.bz2`` wrapping of the whole file is accepted (bytes readers
        only: a ``read_path`` reader opens the stored file).
    """

    name: str
    description: str
    suffixes: tuple[str, ...]
    read_bytes: BytesReader | None = None
    read_path: PathReader | None = None
    write: Writer | None = None
    selector: str | None = None
    sniff: Sniffer | None = None
    wrappable: bool = True
    order: int = 100

    def __post_init__(self) -> None:
        if not self.suffixes or any(not s.startswith(".") or s != s.lower() for s in self.suffixes):
            raise ValueError(f"cloud format {self.name!r}: suffixes must be lower-case and start with '.'")
        if (self.read_bytes is None) == (self.read_path is None):
            raise ValueError(f"cloud format {self.name!r}: give exactly one of read_bytes and read_path")
        if self.read_path is not None and self.wrappable:
            raise ValueError(f"cloud format {self.name!r}: a read_path reader cannot be wrappable")
        if self.selector is not None and self.read_path is None:
            raise ValueError(f"cloud format {self.name!r}: selectors need a read_path reader")


FORMATS: Registry[CloudFormat] = Registry("cloud format", discover="registration.io.formats")
"""Every cloud format ``load_cloud`` / ``save_cloud`` know, filled by this package's modules."""
