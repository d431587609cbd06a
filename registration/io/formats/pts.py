"""Leica PTS point lists (the ASCII export of Leica Cyclone and most terrestrial-scanner software).

A file is one or more blocks, each a line with the block's point count followed by that many
rows ``x y z [intensity [r g b]]`` (3, 4, 6 or 7 values, metres, the scanner's or the project's
frame). Blocks are concatenated into one cloud; the intensity (float64, the scanner's units) and
colour (``red green blue``: uint8 when every value is an integer in 0-255, as Leica writes them,
else float64) become ``Cloud.attributes`` when every block has them. Written: one block of
``x y z`` rows, 17 significant digits (attributes are not written).
"""

from __future__ import annotations

import io

import numpy as np

from ...types import Cloud
from . import FORMATS, CloudFormat, WriteOptions
from ._common import attribute_column, fail, header_int, make_cloud, need_3d, parse_ascii_table

__all__ = ["read_pts"]

_COLUMNS = (3, 4, 6, 7)
_INTENSITY = {4: 3, 7: 3}  # values per row -> the intensity's column
_COLOUR = {6: 3, 7: 4}  # values per row -> the first colour column


def _lines(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Start and end offsets of every line (vectorised: PTS files run to millions of lines)."""
    nl = np.flatnonzero(np.frombuffer(data, dtype=np.uint8) == 10)
    starts, ends = np.r_[0, nl + 1], np.r_[nl, len(data)]
    if starts[-1] == len(data):  # a final newline ends the last line; it does not start another
        starts, ends = starts[:-1], ends[:-1]
    return starts, ends


def _block(data: bytes, starts: np.ndarray, ends: np.ndarray, i: int, name: str) -> tuple[np.ndarray, int]:
    """The rows (all values) of the block whose count line is line ``i``, and the index of the line after it."""
    count = header_int(data[starts[i]:ends[i]].decode("ascii", errors="replace").strip(), name, "point count")
    if i + count >= len(starts):
        raise fail(name, f"PTS: a block declares {count} points but {len(starts) - i - 1} lines follow")
    if count == 0:
        return np.empty((0, 3)), i + 1
    ncols = len(data[starts[i + 1]:ends[i + 1]].split())
    if ncols not in _COLUMNS:
        raise fail(name, f"PTS: {ncols} values per row; expected x y z [intensity [r g b]] (3, 4, 6 or 7)")
    rows = parse_ascii_table(data[starts[i + 1]:ends[i + count]], ncols, count, name, "PTS")
    return rows, i + 1 + count


def _attributes(blocks: list[np.ndarray]) -> dict[str, np.ndarray]:
    """Intensity and colour of the points, when every non-empty block has them."""
    widths = [b.shape[1] for b in blocks if len(b)]
    out: dict[str, np.ndarray] = {}
    if widths and all(w in _INTENSITY for w in widths):
        out["intensity"] = attribute_column(np.concatenate([b[:, _INTENSITY[b.shape[1]]] for b in blocks if len(b)]))
    if widths and all(w in _COLOUR for w in widths):
        rgb = np.vstack([b[:, _COLOUR[b.shape[1]]:_COLOUR[b.shape[1]] + 3] for b in blocks if len(b)])
        byte = bool(np.all((rgb >= 0) & (rgb <= 255) & (rgb == np.rint(rgb))))
        for j, channel in enumerate(("red", "green", "blue")):
            out[channel] = attribute_column(rgb[:, j], "u1" if byte else None)
    return out


def read_pts(data: bytes, name: str) -> Cloud:
    """Parse a PTS file: blocks of a point count and ``x y z [intensity [r g b]]`` rows.

    Parameters
    ----------
    data : bytes
        The file's contents.
    name : str
        File name quoted in error messages.

    Returns
    -------
    Cloud
        The points of every block, float64, in the file's frame and units (metres); their
        ``intensity`` and ``red green blue`` in ``attributes`` when every block has them.

    Raises
    ------
    RegistrationError
        For a count line that is not a non-negative integer, a block with fewer rows than it
        declares, rows of another width, or a non-numeric value.
    """
    starts, ends = _lines(data)
    blocks, i = [], 0
    while i < len(starts):
        if not data[starts[i]:ends[i]].strip():  # blank lines between blocks and at the end
            i += 1
            continue
        rows, i = _block(data, starts, ends, i, name)
        blocks.append(rows)
    pts = np.vstack([b[:, :3] for b in blocks]) if blocks else np.empty((0, 3))
    if len(pts) == 0:
        raise fail(name, "PTS: no points")
    return make_cloud(name, [pts[:, 0], pts[:, 1], pts[:, 2]], None, attributes=_attributes(blocks))


def _write(cloud: Cloud, opt: WriteOptions) -> bytes:
    need_3d(cloud, "PTS")
    buf = io.StringIO()
    np.savetxt(buf, cloud.points, fmt="%.17g")  # as the text format writes its rows
    return f"{len(cloud)}\n{buf.getvalue()}".encode("ascii")


FORMATS.register(CloudFormat(
    name="pts",
    description="Leica PTS: blocks of a point count and x y z [intensity [r g b]] rows",
    order=75,
    suffixes=(".pts",),
    read_bytes=read_pts,
    write=_write,
))
