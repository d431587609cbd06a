"""Helpers shared by the format modules: one-line errors, text headers, ASCII tables, clouds.

Every reader raises :class:`~registration.types.RegistrationError` through :func:`fail`, so each
message is one line that starts with the file name.
"""

from __future__ import annotations

import io
from collections.abc import Iterator

import numpy as np

from ...types import Cloud, RegistrationError

MAX_HEADER_LINE = 65536  # longer "header lines" mean the file is not text where it should be


def fail(name: str, msg: str) -> RegistrationError:
    """A one-line RegistrationError ``"<name>: <msg>"`` (whitespace runs in ``msg`` become one space)."""
    return RegistrationError(f"{name}: " + " ".join(str(msg).split()))


def header_lines(data: bytes, name: str, what: str) -> Iterator[tuple[list[str], int, int]]:
    """Yield ``(tokens, line_start, next_line_start)`` for each line of a text header.

    A line of more than ``MAX_HEADER_LINE`` bytes, or non-ASCII bytes outside a comment line
    (``#``, ``comment``, ``obj_info``), mean binary data where the header should be: an error that
    says the file is probably not a ``what`` file.
    """
    pos = 0
    size = len(data)
    while pos < size:
        end = data.find(b"\n", pos, pos + MAX_HEADER_LINE + 1)
        if end < 0:
            if size - pos > MAX_HEADER_LINE:
                raise fail(name, f"{what} header line too long: not a {what} file?")
            end = size
        text = data[pos:end].decode("ascii", errors="replace")
        tokens = text.split()
        if "\ufffd" in text and not (tokens and tokens[0].startswith(("#", "comment", "obj_info"))):
            raise fail(name, f"{what} header holds non-text bytes before its end: not a {what} file?")
        yield tokens, pos, min(end + 1, size)
        pos = end + 1


def header_int(tok: str, name: str, key: str) -> int:
    """A non-negative integer header value; ``key`` names it in the error."""
    try:
        v = int(tok)
    except ValueError:
        raise fail(name, f"bad {key} value {tok[:20]!r} in the header") from None
    if v < 0:
        raise fail(name, f"negative {key} value {v} in the header")
    return v


def is_number(tok: str) -> bool:
    """True when ``tok`` parses as a float."""
    try:
        float(tok)
    except ValueError:
        return False
    return True


def trailing_junk(rest: bytes | memoryview) -> bool:
    """True when bytes after the declared data are more than whitespace."""
    return len(bytes(rest).strip()) > 0


def parse_ascii_table(text: bytes, ncols: int, nrows: int, name: str, what: str) -> np.ndarray:
    """Parse exactly ``nrows`` whitespace-separated rows of ``ncols`` numbers (vectorised, np.loadtxt).

    Returns
    -------
    (nrows, ncols) float64 array

    Raises
    ------
    RegistrationError
        For non-ASCII bytes, no rows, an unparsable value, or a row or column count other than
        declared.
    """
    try:
        s = text.decode("ascii")
    except UnicodeDecodeError:
        raise fail(name, f"{what}: non-text bytes in the ASCII data") from None
    if not s.strip():
        raise fail(name, f"{what}: no data rows (header only?); {nrows} declared")
    try:
        arr = np.loadtxt(io.StringIO(s), dtype=np.float64, ndmin=2, comments=None)
    except ValueError as exc:
        msg = str(exc).splitlines()[0] if str(exc) else "unparsable"
        raise fail(name, f"{what}: bad ASCII data ({msg})") from None
    if arr.shape[0] != nrows:
        raise fail(name, f"{what}: {arr.shape[0]} data rows, the header declares {nrows}")
    if arr.shape[1] != ncols:
        raise fail(name, f"{what}: {arr.shape[1]} values per row, the header declares {ncols}")
    return arr


def _stack(cols: list[np.ndarray]) -> np.ndarray:
    """``np.column_stack`` of the columns as float64, converted straight into the result (no temporaries)."""
    out = np.empty((len(cols[0]), len(cols)), dtype=np.float64)
    for j, c in enumerate(cols):
        out[:, j] = c
    out.setflags(write=False)  # nothing else holds it: the Cloud takes it without a defensive copy
    return out


def make_cloud(name: str, xyz: list[np.ndarray], nrm: list[np.ndarray] | None, *,
               attributes: dict[str, np.ndarray] | None = None) -> Cloud:
    """A float64 Cloud from per-axis columns (``x y z``), optional normal columns and attributes.

    ``attributes`` (name -> ``(N,)`` or ``(N, k)`` array) become ``Cloud.attributes``; give them
    as :func:`attribute_column` makes them so that the Cloud takes them without another copy.

    Raises
    ------
    RegistrationError
        When there are no points.
    """
    with np.errstate(invalid="ignore"):  # signalling NaNs in float32 data warn when widened
        pts = _stack(xyz)
        normals = None if nrm is None else _stack(nrm)
    if pts.shape[0] == 0:
        raise fail(name, "holds no points")
    return Cloud(pts, normals=normals, attributes=attributes or None)


def attribute_column(a: np.ndarray, dtype: np.dtype | str | None = None) -> np.ndarray:
    """``a`` as a read-only, native-byte-order attribute column of ``dtype`` (default: its own).

    A read-only array that already has that dtype (a field of a binary file's records, a view of
    the file's bytes) is returned as it is: the Cloud shares it, no copy, and keeps the file's
    buffer alive with it. Anything else (ASCII tables, the other byte order, a cast) is copied
    once. Casts are unchecked (NaN read from ASCII into an integer field becomes an arbitrary
    integer).
    """
    dt = np.dtype(a.dtype if dtype is None else dtype).newbyteorder("=")
    if a.dtype == dt and a.dtype.isnative and not a.flags.writeable:
        return a
    with np.errstate(invalid="ignore", over="ignore"):
        out = np.array(a, dtype=dt, order="C", copy=True)
    out.setflags(write=False)
    return out


def attribute_columns(cloud: Cloud, reserved: list[str], what: str) -> list[tuple[str, np.ndarray]]:
    """The cloud's attributes as ``(name, (N,) or (N, k) array)`` pairs, checked for a writer.

    Parameters
    ----------
    cloud : Cloud
        The cloud to write.
    reserved : list of str
        Names the writer already uses for coordinates and normals.
    what : str
        The format's name, for messages.

    Raises
    ------
    RegistrationError
        For a name that is not an ASCII word (the formats' headers split on whitespace), or one
        that is among ``reserved``.
    """
    if cloud.attributes is None:
        return []
    out = []
    for key, a in cloud.attributes.items():
        if not (key.isascii() and key.isprintable() and key.split() == [key]):
            raise RegistrationError(f"{what} cannot store attribute {key!r}: field names must be ASCII words")
        if key in reserved:
            raise RegistrationError(f"{what} cannot store attribute {key!r}: the name is taken by the coordinates "
                                    f"or normals")
        out.append((key, a))
    return out


def table_to_cloud(name: str, arr: np.ndarray) -> Cloud:
    """A Cloud from an ``(N, k)`` table of coordinates, ``k >= 2``; columns beyond the third are dropped.

    Raises
    ------
    RegistrationError
        For a table that is not 2-dimensional, has fewer than 2 columns, or is not numeric.
    """
    arr = np.asarray(arr)
    if arr.ndim != 2 or arr.shape[1] < 2:
        raise RegistrationError(f"{name}: expected 2 or 3 columns of coordinates, got shape {arr.shape}")
    if arr.shape[1] > 3:
        arr = arr[:, :3]
    if not np.issubdtype(arr.dtype, np.number):
        raise RegistrationError(f"{name}: coordinates are not numeric")
    pts = arr.astype(float)  # a new array: read-only, the Cloud takes it without a second copy
    pts.setflags(write=False)
    return Cloud(pts)


def need_3d(cloud: Cloud, what: str) -> None:
    """Refuse a 2D cloud for a format (``what``) that stores 3D points."""
    if cloud.dim != 3:
        raise RegistrationError(f"{what} holds 3D points; this cloud is {cloud.dim}D")


def columns(cloud: Cloud) -> tuple[list[str], np.ndarray]:
    """``(names, (N, 3 or 6) array)``: ``x y z`` and, when the cloud has normals, ``nx ny nz``."""
    if cloud.normals is None:
        return ["x", "y", "z"], cloud.points
    return ["x", "y", "z", "nx", "ny", "nz"], np.hstack([cloud.points, cloud.normals])
