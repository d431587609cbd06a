"""PCD, the Point Cloud Library's point cloud data format (PCL, file format v0.7 and older headers).

Specification: PCL's "The PCD (Point Cloud Data) file format" (``pointclouds.org``, the
``pcd_file_format`` tutorial) and ``pcl::PCDReader``. Read:

* ``DATA ascii``, ``binary`` and ``binary_compressed`` (LZF, :mod:`._lzf`);
* fields ``x y z`` of any SIZE/TYPE (F 2/4/8, I and U 1/2/4/8); ``normal_x normal_y normal_z``
  become normals; every other field (``intensity``, ``rgb``, ``ring``, ``t``, ``curvature``, ...,
  any COUNT) becomes one of ``Cloud.attributes`` under its own name, in its declared type
  (``(N,)``, or ``(N, COUNT)`` when COUNT > 1); PCL's padding fields ``_`` and repeated names
  are skipped;
* older headers: ``COLUMNS`` for ``FIELDS``, missing SIZE (4) / TYPE (F) / COUNT (1),
  WIDTH/HEIGHT/POINTS completed as PCL does, no ``DATA`` line (ASCII data from the first numeric
  line);
* organised clouds (HEIGHT > 1), flattened row by row; their NaN points are kept (preprocessing
  drops them).

Written: PCD v0.7 with ``x y z`` (and ``normal_x normal_y normal_z``), float64 or float32,
then the cloud's attributes in their own types (float16 as F 4, bool as U 1), ``DATA binary`` or
``DATA ascii``. In ASCII a float32 ``rgb`` / ``rgba`` is written as PCL writes it: TYPE U, the
packed colour's bits as an integer (opaque colours are NaN as floats); it reads back as uint32
with the same bits.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field

import numpy as np

from ...types import Cloud
from . import FORMATS, CloudFormat, WriteOptions
from ._common import (
    attribute_column,
    attribute_columns,
    columns,
    fail,
    header_int,
    header_lines,
    is_number,
    make_cloud,
    need_3d,
    parse_ascii_table,
    trailing_junk,
)
from ._lzf import LZFError, lzf_decompress

__all__ = ["encode_pcd", "read_pcd"]

_PCD_TYPES = {
    ("F", 2): "f2", ("F", 4): "f4", ("F", 8): "f8",
    ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
    ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8",
}  # fmt: skip
_PCD_KINDS = ("ascii", "binary", "binary_compressed")
_XYZ = ("x", "y", "z")
_NORMALS = ("normal_x", "normal_y", "normal_z")


# ----------------------------------------------------------------------------------------------
# header


@dataclass
class _Header:
    """The header as written: ``None`` for a line the file does not have."""

    fields: list[str] | None = None
    sizes: list[int] | None = None
    types: list[str] | None = None
    counts: list[int] | None = None
    width: int | None = None
    height: int | None = None
    points: int | None = None
    kind: str = "ascii"  # the DATA line's storage
    body: int = 0  # offset of the first data byte


def _fields_line(h: _Header, key: str, args: list[str], name: str) -> None:
    if not args:
        raise fail(name, "empty FIELDS line")
    h.fields = args


def _per_field_line(h: _Header, key: str, args: list[str], name: str) -> None:
    if h.fields is None:
        raise fail(name, f"{key} before FIELDS in the PCD header")
    if len(args) != len(h.fields):
        raise fail(name, f"{key} has {len(args)} entries for {len(h.fields)} FIELDS")
    if key == "SIZE":
        h.sizes = [header_int(a, name, "SIZE") for a in args]
    elif key == "COUNT":
        h.counts = [header_int(a, name, "COUNT") for a in args]
    else:
        h.types = [a.upper() for a in args]


def _count_line(h: _Header, key: str, args: list[str], name: str) -> None:
    setattr(h, key.lower(), header_int(args[0] if args else "", name, key))


_LINES = {
    "FIELDS": _fields_line, "COLUMNS": _fields_line,
    "SIZE": _per_field_line, "TYPE": _per_field_line, "COUNT": _per_field_line,
    "WIDTH": _count_line, "HEIGHT": _count_line, "POINTS": _count_line,
}  # fmt: skip


def _data_kind(args: list[str], name: str) -> str:
    kind = args[0].lower() if args else ""
    if kind not in _PCD_KINDS:
        raise fail(name, f"unsupported PCD DATA {kind or '(none)'!r}; expected one of {', '.join(_PCD_KINDS)}")
    return kind


def _pcd_header(data: bytes, name: str) -> _Header:
    """Parse the header up to its ``DATA`` line (or, before v0.7, up to the first numeric line)."""
    h = _Header()
    for tok, start, nxt in header_lines(data, name, "PCD"):
        if not tok or tok[0].startswith("#"):
            continue
        key = tok[0].upper()
        if key in ("VERSION", "VIEWPOINT"):
            continue
        if key in _LINES:
            _LINES[key](h, key, tok[1:], name)
        elif key == "DATA":
            h.kind, h.body = _data_kind(tok[1:], name), nxt
            return h
        elif h.fields is not None and is_number(tok[0]):
            h.body = start  # PCD before v0.7 may have no DATA line: ASCII data from the first numeric line
            return h
        else:
            raise fail(name, f"unexpected PCD header line starting {tok[0][:20]!r} (not a PCD file?)")
    raise fail(name, "no DATA line: header only, or not a PCD file")


# ----------------------------------------------------------------------------------------------
# layout


@dataclass
class _Layout:
    """The completed header: one dtype and count per field, the point count, the fields to keep."""

    fields: list[str]
    dtypes: list[np.dtype]
    counts: list[int]
    points: int
    index: dict[str, int] = field(default_factory=dict)  # field name -> its first position
    want: list[str] = field(default_factory=list)  # x y z [normal_x normal_y normal_z]
    extra: list[str] = field(default_factory=list)  # every other field, once each: the attributes

    @property
    def step(self) -> int:
        """Bytes per point."""
        return sum(dt.itemsize * c for dt, c in zip(self.dtypes, self.counts, strict=True))

    @property
    def has_normals(self) -> bool:
        return len(self.want) == 6


def _point_count(h: _Header, name: str) -> int:
    """WIDTH, HEIGHT and POINTS completed as PCL completes them, and checked against each other."""
    width, height, points = h.width, h.height, h.points
    if width is None and height is None:
        if points is None:
            raise fail(name, "PCD header has none of WIDTH, HEIGHT, POINTS")
        width, height = points, 1
    elif height is None:
        height = 1
    elif width is None:
        raise fail(name, f"PCD header gives HEIGHT {height} but no WIDTH")
    if points is None:
        points = width * height
    if width * height != points:
        raise fail(name, f"WIDTH {width} x HEIGHT {height} = {width * height} but POINTS says {points}")
    if points == 0:
        raise fail(name, "PCD header declares 0 points")
    return points


def _field_dtypes(fields: list[str], sizes: list[int], types: list[str], counts: list[int], name: str):
    dts = []
    for f, s, t, c in zip(fields, sizes, types, counts, strict=True):
        code = _PCD_TYPES.get((t[:1], s))
        if code is None:
            raise fail(name, f"field {f!r}: unsupported SIZE {s} / TYPE {t}")
        if c < 1:
            raise fail(name, f"field {f!r}: COUNT {c}")
        dts.append(np.dtype("<" + code))
    return dts


def _wanted_fields(lay: _Layout, name: str) -> None:
    for i, f in enumerate(lay.fields):
        lay.index.setdefault(f, i)
    missing = [a for a in _XYZ if a not in lay.index]
    if missing:
        raise fail(name, f"PCD has no field {', '.join(missing)} (fields: {' '.join(lay.fields)[:80]})")
    for a in _XYZ:
        if lay.counts[lay.index[a]] != 1:
            raise fail(name, f"field {a!r} has COUNT {lay.counts[lay.index[a]]}, expected 1")
    lay.want = list(_XYZ)
    if all(a in lay.index and lay.counts[lay.index[a]] == 1 for a in _NORMALS):
        lay.want += _NORMALS
    lay.extra = [f for f in lay.index if f not in lay.want and f != "_"]  # "_": PCL's padding


def _layout(h: _Header, name: str) -> _Layout:
    """Defaults for missing SIZE/TYPE/COUNT, the point count, dtypes, and the fields to read."""
    if h.fields is None:
        raise fail(name, "PCD header has no FIELDS line")
    nf = len(h.fields)
    sizes = h.sizes or [4] * nf
    types = h.types or ["F"] * nf
    counts = h.counts or [1] * nf
    points = _point_count(h, name)
    lay = _Layout(h.fields, _field_dtypes(h.fields, sizes, types, counts, name), counts, points)
    _wanted_fields(lay, name)
    return lay


# ----------------------------------------------------------------------------------------------
# data


def _ascii_columns(rest: memoryview, lay: _Layout, name: str) -> dict[str, np.ndarray]:
    col_of = np.cumsum([0] + lay.counts[:-1])
    text = bytes(rest)
    arr = parse_ascii_table(text, sum(lay.counts), lay.points, name, "PCD")
    cols = {a: arr[:, col_of[lay.index[a]]] for a in lay.want}
    for a in lay.extra:
        i = lay.index[a]
        c0, c = int(col_of[i]), lay.counts[i]
        col = arr[:, c0:c0 + c]
        dt = lay.dtypes[i]
        if dt.kind in "iu" and dt.itemsize == 8:
            col = _exact_integers(text, col, c0, dt)
        cols[a] = col[:, 0] if c == 1 else col
    return cols


def _exact_integers(text: bytes, col: np.ndarray, c0: int, dt: np.dtype) -> np.ndarray:
    """64-bit integer columns parsed again as integers: float64 is exact only to 2**53.

    The table already parsed as numbers, so a failure here means non-integer text in an integer
    field: the float values are kept then.
    """
    try:
        return np.loadtxt(io.StringIO(text.decode("ascii")), dtype=dt, usecols=range(c0, c0 + col.shape[1]),
                          ndmin=2, comments=None)
    except (ValueError, OverflowError):
        return col


def _binary_columns(rest: memoryview, lay: _Layout, name: str) -> dict[str, np.ndarray]:
    step, points = lay.step, lay.points
    need = points * step
    if len(rest) < need:
        raise fail(name, f"truncated binary PCD: {len(rest)} data bytes, {points} points x {step} bytes "
                         f"= {need} declared")
    if trailing_junk(rest[need:]):
        raise fail(name, f"binary PCD holds {len(rest) - need} bytes more than its {points} POINTS")
    rec = np.dtype([(f"f{i}", dt, (c,) if c > 1 else ())
                    for i, (dt, c) in enumerate(zip(lay.dtypes, lay.counts, strict=True))])
    arr = np.frombuffer(rest, dtype=rec, count=points)
    return {a: arr[f"f{lay.index[a]}"] for a in lay.want + lay.extra}


def _compressed_columns(rest: memoryview, lay: _Layout, name: str) -> dict[str, np.ndarray]:
    """``binary_compressed``: uint32 compressed size, uint32 size, one LZF stream of field-major data."""
    points, need = lay.points, lay.points * lay.step
    if len(rest) < 8:
        raise fail(name, "truncated binary_compressed PCD: no size fields after the DATA line")
    csize, usize = struct.unpack("<II", rest[:8])
    if usize != need:
        raise fail(name, f"binary_compressed PCD: uncompressed size {usize} bytes, but {points} points x "
                         f"{lay.step} bytes = {need}")
    if len(rest) - 8 < csize:
        raise fail(name, f"truncated binary_compressed PCD: {len(rest) - 8} of {csize} compressed bytes")
    if trailing_junk(rest[8 + csize:]):
        raise fail(name, f"binary_compressed PCD has {len(rest) - 8 - csize} bytes after its LZF stream")
    if usize > 90 * csize + 64:  # a 3-byte LZF back-reference yields at most 264 bytes: refuse before allocating
        raise fail(name, f"corrupt binary_compressed PCD: {csize} bytes cannot hold {usize}")
    try:
        raw = lzf_decompress(rest[8:8 + csize], usize)
    except LZFError as exc:
        raise fail(name, f"corrupt binary_compressed PCD (LZF): {exc}") from None
    offsets = np.cumsum([0] + [points * dt.itemsize * c for dt, c in zip(lay.dtypes, lay.counts, strict=True)])
    cols = {a: np.frombuffer(raw, dtype=lay.dtypes[lay.index[a]], count=points, offset=int(offsets[lay.index[a]]))
            for a in lay.want}
    for a in lay.extra:  # field-major: a field of COUNT c is c values per point, point after point
        i = lay.index[a]
        col = np.frombuffer(raw, dtype=lay.dtypes[i], count=points * lay.counts[i], offset=int(offsets[i]))
        cols[a] = col if lay.counts[i] == 1 else col.reshape(points, lay.counts[i])
    return cols


_DATA_READERS = {"ascii": _ascii_columns, "binary": _binary_columns, "binary_compressed": _compressed_columns}


def read_pcd(data: bytes, name: str) -> Cloud:
    """Parse a PCD file (PCL point cloud data, v0.7 and older headers).

    Parameters
    ----------
    data : bytes
        The file's contents.
    name : str
        File name quoted in error messages.

    Returns
    -------
    Cloud
        ``WIDTH * HEIGHT`` points (organised clouds flattened row-major, NaN points kept), with
        normals when the file has ``normal_x normal_y normal_z``; float64, in the file's frame
        and units. Every other field is in ``attributes`` (its declared type; ``(N, COUNT)``
        when COUNT > 1), None when there is none.

    Raises
    ------
    RegistrationError
        For a bad or header-only file, missing ``x y z``, an unsupported SIZE/TYPE, a
        WIDTH x HEIGHT that is not POINTS, data shorter or longer than declared, or a corrupt
        ``binary_compressed`` stream.
    """
    h = _pcd_header(data, name)
    lay = _layout(h, name)
    rest = memoryview(data)[h.body:]
    if h.kind != "ascii" and len(rest) < 16 and not bytes(rest).strip():
        raise fail(name, f"header only: no point data after the DATA line ({lay.points} points declared)")
    cols = _DATA_READERS[h.kind](rest, lay, name)
    normals = [cols[a] for a in lay.want[3:]] if lay.has_normals else None
    attrs = {a: attribute_column(cols[a], lay.dtypes[lay.index[a]]) for a in lay.extra}
    return make_cloud(name, [cols[a] for a in lay.want[:3]], normals, attributes=attrs)


# ----------------------------------------------------------------------------------------------
# writer


def _pcd_type(dt: np.dtype) -> tuple[str, np.dtype]:
    """``(TYPE letter, stored dtype)`` of an attribute: its own type where PCD has it."""
    if dt.kind == "b":
        return "U", np.dtype("<u1")
    if dt.kind == "f":
        return "F", np.dtype("<f4" if dt.itemsize <= 4 else "<f8")  # PCL reads F 4 and F 8 only
    return {"i": "I", "u": "U"}[dt.kind], dt.newbyteorder("<")


def encode_pcd(cloud: Cloud, *, ascii: bool = False, float32: bool = False) -> bytes:
    """Encode a 3D cloud as a PCD v0.7 file (``DATA binary`` or ``DATA ascii``).

    Parameters
    ----------
    cloud : Cloud
        A 3D cloud; normals are written as ``normal_x normal_y normal_z`` when present, then each
        of ``cloud.attributes`` as a field of its own name, type and COUNT (float16 as F 4, bool as
        U 1; ASCII: a float32 ``rgb``/``rgba`` as TYPE U, its bits, as PCL writes it).
    ascii : bool
        Write ``DATA ascii`` (17 significant digits, exact) instead of ``DATA binary``.
    float32 : bool
        Store the coordinates and normals as float32 (``SIZE 4``, what PCL's own point types use)
        instead of float64; attributes keep their types.

    Returns
    -------
    bytes
        The file's contents.

    Raises
    ------
    RegistrationError
        For a 2D cloud, or an attribute whose name is not an ASCII word or is a coordinate's.
    """
    need_3d(cloud, "PCD")
    names, arr = columns(cloud)
    names = [{"nx": "normal_x", "ny": "normal_y", "nz": "normal_z"}.get(a, a) for a in names]
    dt = np.dtype("<f4" if float32 else "<f8")
    k, n = len(names), arr.shape[0]
    extra = attribute_columns(cloud, names, "PCD")
    fields, sizes, types, counts = list(names), [str(dt.itemsize)] * k, ["F"] * k, ["1"] * k
    stored: list[tuple[np.ndarray, np.dtype, bool]] = []  # (values, stored dtype, packed colour as bits)
    for key, a in extra:
        typ, sdt = _pcd_type(a.dtype)
        bits = ascii and key in ("rgb", "rgba") and sdt == np.float32
        if bits:
            typ, sdt = "U", np.dtype("<u4")
        fields.append(key)
        sizes.append(str(sdt.itemsize))
        types.append(typ)
        counts.append(str(1 if a.ndim == 1 else a.shape[1]))
        stored.append((a.view(np.uint32) if bits else a, sdt, bits))
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(fields)}\nSIZE {' '.join(sizes)}\nTYPE {' '.join(types)}\n"
        f"COUNT {' '.join(counts)}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n"
        f"DATA {'ascii' if ascii else 'binary'}\n"
    ).encode("ascii")
    if ascii:
        return header + _ascii_rows(arr, dt, stored)
    if not stored:
        return header + np.ascontiguousarray(arr, dtype=dt).tobytes()
    rec = np.empty(n, dtype=[("xyz", dt, (k,))] + [(f"a{i}", sdt, a.shape[1:]) for i, (a, sdt, _) in
                                                   enumerate(stored)])
    rec["xyz"] = arr
    for i, (a, _sdt, _) in enumerate(stored):
        rec[f"a{i}"] = a
    return header + rec.tobytes()


def _ascii_rows(arr: np.ndarray, dt: np.dtype, stored: list[tuple[np.ndarray, np.dtype, bool]]) -> bytes:
    """The ASCII body: exact decimal text of every value (17 / 9 significant digits, integers)."""
    fmts = ["%.9g" if dt == np.float32 else "%.17g"] * arr.shape[1]
    cols = [arr.astype(dt)]
    wide = False  # 64-bit integers do not fit float64: format them from Python ints
    for a, sdt, _bits in stored:
        fmts += ["%d" if sdt.kind in "iu" else "%.9g" if sdt.itemsize == 4 else "%.17g"] * (1 if a.ndim == 1 else
                                                                                              a.shape[1])
        cols.append(a.astype(sdt).reshape(len(a), -1))
        wide |= sdt.kind in "iu" and sdt.itemsize == 8
    table = np.hstack([c.astype(object) for c in cols]) if wide else np.hstack([c.astype(np.float64) for c in cols])
    buf = io.StringIO()
    np.savetxt(buf, table, fmt=fmts)
    return buf.getvalue().encode("ascii")


def _write(cloud: Cloud, opt: WriteOptions) -> bytes:
    return encode_pcd(cloud, ascii=opt.ascii, float32=opt.float32)


FORMATS.register(CloudFormat(
    name="pcd",
    description="PCL point cloud data (PCD v0.7 and older; ascii, binary, binary_compressed)",
    order=10,
    suffixes=(".pcd",),
    read_bytes=read_pcd,
    write=_write,
))
