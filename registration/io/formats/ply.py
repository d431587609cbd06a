"""PLY, the polygon file format (Greg Turk, "The PLY Polygon File Format", Stanford, 1994).

Read: ``ascii``, ``binary_little_endian`` and ``binary_big_endian``; the ``vertex`` element with
scalar properties ``x y z`` (any scalar type, PLY names or their ``float32``/``uint8``/... aliases)
and optional ``nx ny nz`` (normals). Every other vertex property (``intensity``, ``red green
blue``, CloudCompare's ``scalar_*``, ...) becomes one of ``Cloud.attributes``, ``(N,)`` in its
declared type; a repeated name is read once. Elements before ``vertex`` are skipped (binary:
scalar properties only; ASCII: list properties too); elements after it (``face``, ...) are ignored.

Written: binary little endian, a ``vertex`` element of ``x y z`` (and ``nx ny nz``) as ``double``
or ``float``, then one property per attribute in its own type (float16 as ``float``, bool as
``uchar``; 64-bit integers, which PLY lacks, as ``double``); an ``(N, k)`` attribute ``a`` becomes
``a_0 ... a_{k-1}``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...types import Cloud, RegistrationError
from . import FORMATS, CloudFormat, WriteOptions
from ._common import (
    attribute_column,
    attribute_columns,
    columns,
    fail,
    header_int,
    header_lines,
    make_cloud,
    need_3d,
    parse_ascii_table,
    trailing_junk,
)

__all__ = ["encode_ply", "read_ply"]

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}

# an element: (name, count, properties); a property: (name, numpy code or None, (count type, item type) or None)
Element = tuple[str, int, list]


# ----------------------------------------------------------------------------------------------
# header


@dataclass
class _Header:
    fmt: str | None = None
    elements: list[Element] = field(default_factory=list)


def _format_line(h: _Header, tok: list[str], name: str) -> None:
    if len(tok) < 2 or tok[1] not in _PLY_FORMATS:
        raise fail(name, f"bad PLY header: unsupported format {' '.join(tok[1:2])!r}")
    h.fmt = tok[1]


def _element_line(h: _Header, tok: list[str], name: str) -> None:
    if len(tok) != 3:
        raise fail(name, f"bad PLY header line {' '.join(tok)[:60]!r}")
    h.elements.append((tok[1], header_int(tok[2], name, f"element {tok[1]} count"), []))


def _property_line(h: _Header, tok: list[str], name: str) -> None:
    if not h.elements:
        raise fail(name, "bad PLY header: property before any element")
    props = h.elements[-1][2]
    if len(tok) == 5 and tok[1] == "list":
        if tok[2] not in _PLY_TYPES or tok[3] not in _PLY_TYPES:
            raise fail(name, f"bad PLY header: unknown list type in {' '.join(tok)[:60]!r}")
        props.append((tok[4], None, (tok[2], tok[3])))
    elif len(tok) == 3 and tok[1] in _PLY_TYPES:
        props.append((tok[2], _PLY_TYPES[tok[1]], None))
    else:
        raise fail(name, f"bad PLY header: property line {' '.join(tok)[:60]!r}")


_LINES = {"format": _format_line, "element": _element_line, "property": _property_line}


def _ply_header(data: bytes, name: str) -> tuple[str, list[Element], int]:
    """``(format, elements, offset of the first data byte)``."""
    if not (data.startswith(b"ply\n") or data.startswith(b"ply\r\n")):
        raise fail(name, "not a PLY file (does not start with 'ply')")
    h = _Header()
    lines = header_lines(data, name, "PLY")
    next(lines)
    for tok, _start, nxt in lines:
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        key = tok[0]
        if key in _LINES:
            _LINES[key](h, tok, name)
        elif key == "end_header":
            if h.fmt is None:
                raise fail(name, "bad PLY header: no format line")
            return h.fmt, h.elements, nxt
        else:
            raise fail(name, f"bad PLY header: unexpected line starting {key[:20]!r}")
    raise fail(name, "bad PLY header: no end_header line (header only, or not a PLY file)")


# ----------------------------------------------------------------------------------------------
# vertex data


@dataclass
class _Vertices:
    """The vertex element: its position among the elements, count, properties, and what to read."""

    position: int
    count: int
    props: list
    index: dict[str, int]  # property name -> its first position
    want: list[str]  # x y z [nx ny nz]
    extra: list[str]  # every other property, once each: the attributes

    @property
    def has_normals(self) -> bool:
        return len(self.want) == 6


def _vertex_element(elements: list[Element], name: str) -> _Vertices:
    vi = next((i for i, e in enumerate(elements) if e[0] == "vertex"), None)
    if vi is None:
        raise fail(name, f"PLY has no vertex element (elements: {' '.join(e[0] for e in elements)[:60]})")
    _, n, props = elements[vi]
    pnames = [p[0] for p in props]
    missing = [a for a in ("x", "y", "z") if a not in pnames]
    if missing:
        raise fail(name, f"PLY vertex element has no property {', '.join(missing)}")
    if any(p[2] is not None for p in props):
        raise fail(name, "PLY vertex element has list properties: unsupported")
    if n == 0:
        raise fail(name, "PLY declares 0 vertices")
    idx: dict[str, int] = {}
    for i, p in enumerate(pnames):
        idx.setdefault(p, i)
    want = ["x", "y", "z"]
    if all(a in idx for a in ("nx", "ny", "nz")):
        want += ["nx", "ny", "nz"]
    return _Vertices(vi, n, props, idx, want, [p for p in idx if p not in want])


def _ascii_columns(rest: memoryview, elements: list[Element], v: _Vertices, name: str) -> dict[str, np.ndarray]:
    """ASCII: one line per element; the rows of the elements before ``vertex`` are skipped."""
    n = v.count
    tail = bytes(rest)
    skip = sum(e[1] for e in elements[:v.position])
    if skip:
        parts = tail.split(b"\n", skip)
        if len(parts) <= skip:
            raise fail(name, f"ASCII PLY ends within the {skip} rows of the elements before vertex")
        tail = parts[skip]
    parts = tail.split(b"\n", n)
    block = tail if len(parts) <= n else tail[: len(tail) - len(parts[n]) - 1]
    if v.position == len(elements) - 1 and len(parts) > n and parts[n].strip():
        raise fail(name, f"ASCII PLY holds more rows than its {n} vertices (vertex is the last element)")
    arr = parse_ascii_table(block, len(v.props), n, name, "PLY vertex")
    return {a: arr[:, v.index[a]] for a in v.want + v.extra}


def _binary_columns(rest: memoryview, elements: list[Element], v: _Vertices, order: str,
                    name: str) -> dict[str, np.ndarray]:
    """Binary: fixed-size records; the elements before ``vertex`` must have scalar properties only."""
    n = v.count
    offset = 0
    for ename, count, eprops in elements[:v.position]:
        if any(p[2] is not None for p in eprops):
            raise fail(name, f"binary PLY: element {ename!r} before vertex has list properties: unsupported")
        offset += count * sum(np.dtype(p[1]).itemsize for p in eprops)
    rec = np.dtype([(f"p{i}", order + p[1]) for i, p in enumerate(v.props)])
    need = offset + n * rec.itemsize
    if len(rest) < min(need, 16) and not bytes(rest).strip():
        raise fail(name, f"header only: no vertex data after end_header ({n} vertices declared)")
    if len(rest) < need:
        raise fail(name, f"truncated binary PLY: {len(rest)} data bytes, {need} needed for {n} vertices")
    if v.position == len(elements) - 1 and trailing_junk(rest[need:]):
        raise fail(name, f"binary PLY holds {len(rest) - need} bytes more than its {n} vertices")
    arr = np.frombuffer(rest, dtype=rec, count=n, offset=offset)
    return {a: arr[f"p{v.index[a]}"] for a in v.want + v.extra}


def read_ply(data: bytes, name: str) -> Cloud:
    """Parse the ``vertex`` element of a PLY file (ASCII or binary, either byte order).

    Parameters
    ----------
    data : bytes
        The file's contents.
    name : str
        File name quoted in error messages.

    Returns
    -------
    Cloud
        The vertices' ``x y z`` as float64 (the file's frame and units), with normals when
        ``nx ny nz`` are present; the other vertex properties in ``attributes`` (their declared
        types), None when there are none.

    Raises
    ------
    RegistrationError
        For a bad header, no ``vertex`` element or no ``x y z`` in it, binary data shorter than
        declared, ASCII data with too few or malformed rows, or element layouts that cannot be
        skipped (list properties before ``vertex`` in a binary file, list properties in ``vertex``).
    """
    fmt, elements, body = _ply_header(data, name)
    order = _PLY_FORMATS[fmt]
    v = _vertex_element(elements, name)
    rest = memoryview(data)[body:]
    if order is None:
        cols = _ascii_columns(rest, elements, v, name)
    else:
        cols = _binary_columns(rest, elements, v, order, name)
    normals = [cols[a] for a in v.want[3:]] if v.has_normals else None
    attrs = {a: attribute_column(cols[a], v.props[v.index[a]][1]) for a in v.extra}
    return make_cloud(name, [cols[a] for a in v.want[:3]], normals, attributes=attrs)


# ----------------------------------------------------------------------------------------------
# writer


_PLY_NAMES = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
              "f4": "float", "f8": "double"}


def _ply_type(dt: np.dtype) -> tuple[str, np.dtype]:
    """``(PLY type name, stored dtype)`` of an attribute: its own type where PLY has it."""
    if dt.kind == "b":
        dt = np.dtype("u1")
    elif dt.kind == "f" and dt.itemsize < 4:
        dt = np.dtype("f4")
    elif dt.kind in "iu" and dt.itemsize == 8:
        dt = np.dtype("f8")  # PLY has no 64-bit integers; exact to 2**53
    code = f"{dt.kind}{dt.itemsize}"
    return _PLY_NAMES[code], np.dtype("<" + code)


def encode_ply(cloud: Cloud, *, float32: bool = False) -> bytes:
    """Encode a 3D cloud as a binary little-endian PLY file (a ``vertex`` element).

    Parameters
    ----------
    cloud : Cloud
        A 3D cloud; normals are written as ``nx ny nz`` when present, then each of
        ``cloud.attributes`` as a vertex property of its own name and type (see the module's
        docstring for the types PLY lacks; an ``(N, k)`` attribute ``a`` as ``a_0 ... a_{k-1}``).
    float32 : bool
        Store the coordinates and normals as ``float`` instead of ``double`` properties;
        attributes keep their types.

    Returns
    -------
    bytes
        The file's contents.

    Raises
    ------
    RegistrationError
        For a 2D cloud, or an attribute whose name is not an ASCII word or clashes with another
        property.
    """
    need_3d(cloud, "PLY")
    names, arr = columns(cloud)
    t = "float" if float32 else "double"
    dt = np.dtype("<f4" if float32 else "<f8")
    props = [f"property {t} {a}\n" for a in names]
    taken = set(names)
    stored: list[tuple[np.ndarray, np.dtype]] = []
    for key, a in attribute_columns(cloud, names, "PLY"):
        ptype, sdt = _ply_type(a.dtype)
        keys = [key] if a.ndim == 1 else [f"{key}_{j}" for j in range(a.shape[1])]
        clash = taken.intersection(keys)
        if clash:
            raise RegistrationError(f"PLY cannot store attribute {key!r}: property {sorted(clash)[0]!r} is "
                                    f"written twice")
        taken.update(keys)
        props += [f"property {ptype} {k}\n" for k in keys]
        stored.append((a, sdt))
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment written by registration\n"
        f"element vertex {arr.shape[0]}\n" + "".join(props) + "end_header\n"
    ).encode("ascii")
    if not stored:
        return header + np.ascontiguousarray(arr, dtype=dt).tobytes()
    rec = np.empty(arr.shape[0], dtype=[("xyz", dt, (arr.shape[1],))] + [(f"a{i}", sdt, a.shape[1:]) for i, (a, sdt)
                                                                          in enumerate(stored)])
    rec["xyz"] = arr
    for i, (a, _sdt) in enumerate(stored):
        rec[f"a{i}"] = a
    return header + rec.tobytes()


def _write(cloud: Cloud, opt: WriteOptions) -> bytes:
    return encode_ply(cloud, float32=opt.float32)


FORMATS.register(CloudFormat(
    name="ply",
    description="PLY polygon file, vertex element (Turk 1994; ascii, binary either endian)",
    order=20,
    suffixes=(".ply",),
    read_bytes=read_ply,
    write=_write,
))
