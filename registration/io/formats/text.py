"""Plain point tables: ``.xyz``, ``.txt`` and ``.csv`` files of 2 or 3 numeric columns.

Read: one point per line, values separated by commas, semicolons or whitespace; blank lines and
lines starting with ``#`` or ``//`` are skipped, and so is a first line that is not numeric (a
header such as ``x,y,z``). Every row must have the same number of values; beyond 3, only the
first 3 are used. Written: 17 significant digits (exact for float64), space-separated for
``.xyz`` / ``.txt``, comma-separated for ``.csv``.

A ``.csv`` whose first line starts with ``# ranges`` is a scan table instead (:mod:`.ranges_csv`).
"""

from __future__ import annotations

import io

import numpy as np

from ...types import Cloud, RegistrationError
from . import FORMATS, CloudFormat, WriteOptions
from ._common import table_to_cloud

__all__ = ["read_text"]


def _rows(name: str, text: str) -> np.ndarray:
    rows = []
    ncol = None
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#") or s.startswith("//"):
            continue
        parts = s.replace(",", " ").replace(";", " ").split()
        try:
            vals = [float(x) for x in parts]
        except ValueError:
            if not rows and lineno <= 1:
                continue  # a header line
            raise RegistrationError(f"{name}:{lineno}: non-numeric value in {s[:40]!r}") from None
        if ncol is None:
            ncol = len(vals)
        if len(vals) != ncol:
            raise RegistrationError(f"{name}:{lineno}: {len(vals)} columns, expected {ncol}")
        rows.append(vals)
    if not rows:
        raise RegistrationError(f"{name}: no numeric rows")
    return np.array(rows, dtype=float)


def read_text(data: bytes, name: str) -> Cloud:
    """Parse a UTF-8 table of point coordinates.

    Parameters
    ----------
    data : bytes
        The file's contents.
    name : str
        File name quoted in error messages (with the line number for a bad line).

    Returns
    -------
    Cloud
        ``(N, 2)`` or ``(N, 3)`` float64 points, the file's units and frame.

    Raises
    ------
    RegistrationError
        For a file that is not UTF-8 text, a non-numeric value after the first line, rows of
        different lengths, no numeric rows, or fewer than 2 columns.
    """
    try:
        text = data.decode("utf-8-sig")  # a byte-order mark is not part of the first row
    except UnicodeDecodeError:
        raise RegistrationError(f"{name}: not a text file") from None
    return table_to_cloud(name, _rows(name, text))


def _write(cloud: Cloud, opt: WriteOptions) -> bytes:
    buf = io.StringIO()
    np.savetxt(buf, cloud.points, fmt="%.17g", delimiter="," if opt.suffix == ".csv" else " ")
    return buf.getvalue().encode("ascii")


FORMATS.register(CloudFormat(
    name="text",
    description="plain table of 2 or 3 numeric columns (commas, semicolons or whitespace)",
    order=60,
    suffixes=(".xyz", ".txt", ".csv"),
    read_bytes=read_text,
    write=_write,
))
