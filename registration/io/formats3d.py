"""3D point-cloud formats, parsed and written with numpy: PCD, PLY, KITTI ``.bin``, LAS/LAZ.

Every reader takes the file's bytes (already unwrapped from ``.xz`` / ``.gz`` / ``.bz2``, see
:func:`unwrap`) and the name to quote in messages, and returns a :class:`~registration.types.Cloud`
with float64 points (and normals when the file has them). Anything that cannot be read whole
raises :class:`~registration.types.RegistrationError` with a one-line message that starts with the
file name; a reader never returns a truncated or partial cloud.

PCD (PCL, v0.7 and older headers)
    ``DATA ascii``, ``binary`` and ``binary_compressed`` (LZF, :func:`lzf_decompress`); fields
    ``x y z`` of any SIZE/TYPE (F 4/8, I and U 1/2/4/8), any COUNT for other fields (ignored),
    ``normal_x normal_y normal_z`` become normals. Older headers: ``COLUMNS`` for ``FIELDS``,
    missing SIZE (4) / TYPE (F) / COUNT (1), WIDTH/HEIGHT/POINTS completed as PCL does, no
    ``DATA`` line (ASCII data from the first numeric line). Organised clouds (HEIGHT > 1) are
    flattened row by row; their NaN points are kept (preprocessing drops them).
PLY
    ``ascii``, ``binary_little_endian``, ``binary_big_endian``; the ``vertex`` element with scalar
    properties ``x y z`` (any scalar type, PLY names or their ``float32``/``uint8``/... aliases) and
    optional ``nx ny nz``. Elements before ``vertex`` are skipped (binary: scalar properties only;
    ASCII: list properties too); elements after it (``face``, ...) are ignored.
KITTI ``.bin``
    little-endian float32 records ``x y z intensity``; the size must be a multiple of 16 bytes.
LAS / LAZ
    via ``laspy`` (``lazrs`` backend for LAZ): the scaled coordinates as float64.
"""

from __future__ import annotations

import bz2
import gzip
import io
import lzma
import struct
import zlib

import numpy as np

from ..types import Cloud, RegistrationError

__all__ = [
    "WRAPPERS",
    "unwrap",
    "wrap",
    "lzf_decompress",
    "read_pcd",
    "read_ply",
    "read_kitti_bin",
    "read_las",
    "encode_pcd",
    "encode_ply",
    "encode_kitti_bin",
]

WRAPPERS = (".xz", ".gz", ".bz2")
_MAX_HEADER_LINE = 65536  # longer "header lines" mean the file is not text where it should be


def _fail(name: str, msg: str) -> RegistrationError:
    """A one-line RegistrationError ``"<name>: <msg>"``."""
    return RegistrationError(f"{name}: " + " ".join(str(msg).split()))


# ----------------------------------------------------------------------------------------------
# compression wrappers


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
        When the stream is corrupt or truncated, or decompresses to nothing.
    """
    try:
        if wrapper == ".xz":
            out = lzma.decompress(data)
        elif wrapper == ".gz":
            out = gzip.decompress(data)
        elif wrapper == ".bz2":
            out = bz2.decompress(data)
        else:
            raise _fail(name, f"unknown compression {wrapper!r}")
    except (lzma.LZMAError, OSError, EOFError, ValueError, zlib.error) as exc:
        if isinstance(exc, RegistrationError):
            raise
        raise _fail(name, f"corrupt or truncated {wrapper} stream ({exc})") from None
    if not out:
        raise _fail(name, f"empty after {wrapper} decompression")
    return out


def wrap(data: bytes, wrapper: str) -> bytes:
    """Compress ``data`` for a ``.xz``, ``.gz`` or ``.bz2`` file (the inverse of :func:`unwrap`).

    Parameters
    ----------
    data : bytes
        Uncompressed contents.
    wrapper : {".xz", ".gz", ".bz2"}
        The compression.

    Returns
    -------
    bytes
        The compressed stream.
    """
    if wrapper == ".xz":
        return lzma.compress(data)
    if wrapper == ".gz":
        return gzip.compress(data, mtime=0)
    if wrapper == ".bz2":
        return bz2.compress(data)
    raise RegistrationError(f"unknown compression {wrapper!r}")


# ----------------------------------------------------------------------------------------------
# LZF (liblzf, as used by PCL's binary_compressed)


class LZFError(ValueError):
    """A corrupt LZF stream (internal; readers turn it into a RegistrationError)."""


def lzf_decompress(src: bytes, out_len: int) -> bytes:
    """Decompress an LZF stream (liblzf format, as written by PCL and Open3D).

    The stream is a sequence of tokens: a control byte ``c < 32`` starts a literal run of
    ``c + 1`` bytes; otherwise ``c >> 5`` (plus an extra byte when it is 7, plus 2) is the length
    of a back-reference whose distance is ``(c & 31) << 8 | next byte``, plus 1. Literal runs and
    back-references are copied as slices (overlapping references as a repeated pattern), so the
    cost is one Python step per token, not per byte.

    Parameters
    ----------
    src : bytes
        The compressed stream.
    out_len : int
        The exact decompressed size (PCL stores it beside the stream).

    Returns
    -------
    bytes
        ``out_len`` decompressed bytes.

    Raises
    ------
    LZFError
        (a ``ValueError``) when the stream runs past its end, refers before the start of the
        output, or decompresses to a size other than ``out_len``.
    """
    src = bytes(src)
    n = len(src)
    out = bytearray(out_len)
    view = memoryview(out)
    ip = op = 0
    while ip < n:
        ctrl = src[ip]
        ip += 1
        if ctrl < 32:
            run = ctrl + 1
            if ip + run > n:
                raise LZFError(f"literal run at byte {ip - 1} runs past the end of the stream")
            if op + run > out_len:
                raise LZFError(f"output exceeds the declared {out_len} bytes")
            out[op:op + run] = src[ip:ip + run]
            ip += run
            op += run
            continue
        length = ctrl >> 5
        if length == 7:
            if ip >= n:
                raise LZFError("stream ends inside a back-reference")
            length += src[ip]
            ip += 1
        if ip >= n:
            raise LZFError("stream ends inside a back-reference")
        ref = op - ((ctrl & 0x1F) << 8) - src[ip] - 1
        ip += 1
        length += 2
        if ref < 0:
            raise LZFError(f"back-reference at byte {ip - 2} points before the start of the output")
        if op + length > out_len:
            raise LZFError(f"output exceeds the declared {out_len} bytes")
        dist = op - ref
        if dist >= length:
            view[op:op + length] = view[ref:ref + length]
        else:  # overlapping: the last ``dist`` bytes repeat
            reps = -(-length // dist)
            view[op:op + length] = (bytes(view[ref:op]) * reps)[:length]
        op += length
    if op != out_len:
        raise LZFError(f"stream decompresses to {op} bytes, the header declares {out_len}")
    view.release()
    return bytes(out)


# ----------------------------------------------------------------------------------------------
# header helpers


def _header_lines(data: bytes, name: str, what: str):
    """Yield ``(tokens, line_start, next_line_start)`` for each line of a text header."""
    pos = 0
    size = len(data)
    while pos < size:
        end = data.find(b"\n", pos, pos + _MAX_HEADER_LINE + 1)
        if end < 0:
            if size - pos > _MAX_HEADER_LINE:
                raise _fail(name, f"{what} header line too long: not a {what} file?")
            end = size
        text = data[pos:end].decode("ascii", errors="replace")
        tokens = text.split()
        if "\ufffd" in text and not (tokens and tokens[0].startswith(("#", "comment", "obj_info"))):
            raise _fail(name, f"{what} header holds non-text bytes before its end: not a {what} file?")
        yield tokens, pos, min(end + 1, size)
        pos = end + 1


def _int(tok: str, name: str, key: str) -> int:
    try:
        v = int(tok)
    except ValueError:
        raise _fail(name, f"bad {key} value {tok[:20]!r} in the header") from None
    if v < 0:
        raise _fail(name, f"negative {key} value {v} in the header")
    return v


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _trailing_junk(rest: bytes | memoryview) -> bool:
    """True when bytes after the declared data are more than whitespace."""
    return len(bytes(rest).strip()) > 0


def _parse_ascii_table(text: bytes, ncols: int, nrows: int, name: str, what: str) -> np.ndarray:
    """Parse ``nrows`` whitespace-separated rows of ``ncols`` numbers (vectorised, via np.loadtxt)."""
    try:
        s = text.decode("ascii")
    except UnicodeDecodeError:
        raise _fail(name, f"{what}: non-text bytes in the ASCII data") from None
    if not s.strip():
        raise _fail(name, f"{what}: no data rows (header only?); {nrows} declared")
    try:
        arr = np.loadtxt(io.StringIO(s), dtype=np.float64, ndmin=2, comments=None)
    except ValueError as exc:
        msg = str(exc).splitlines()[0] if str(exc) else "unparsable"
        raise _fail(name, f"{what}: bad ASCII data ({msg})") from None
    if arr.shape[0] != nrows:
        raise _fail(name, f"{what}: {arr.shape[0]} data rows, the header declares {nrows}")
    if arr.shape[1] != ncols:
        raise _fail(name, f"{what}: {arr.shape[1]} values per row, the header declares {ncols}")
    return arr


def _make_cloud(name: str, xyz: list[np.ndarray], nrm: list[np.ndarray] | None) -> Cloud:
    with np.errstate(invalid="ignore"):  # signalling NaNs in float32 data warn when widened
        pts = np.column_stack([np.asarray(c, dtype=np.float64) for c in xyz])
        normals = None if nrm is None else np.column_stack([np.asarray(c, dtype=np.float64) for c in nrm])
    if pts.shape[0] == 0:
        raise _fail(name, "holds no points")
    return Cloud(pts, normals=normals)


# ----------------------------------------------------------------------------------------------
# PCD

_PCD_TYPES = {
    ("F", 2): "f2", ("F", 4): "f4", ("F", 8): "f8",
    ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
    ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8",
}  # fmt: skip
_PCD_KINDS = ("ascii", "binary", "binary_compressed")


def _pcd_header(data: bytes, name: str):
    fields = sizes = types = counts = None
    width = height = points = None
    for tok, start, nxt in _header_lines(data, name, "PCD"):
        if not tok or tok[0].startswith("#"):
            continue
        key = tok[0].upper()
        args = tok[1:]
        if key == "VERSION" or key == "VIEWPOINT":
            continue
        if key in ("FIELDS", "COLUMNS"):
            if not args:
                raise _fail(name, "empty FIELDS line")
            fields = args
        elif key in ("SIZE", "TYPE", "COUNT"):
            if fields is None:
                raise _fail(name, f"{key} before FIELDS in the PCD header")
            if len(args) != len(fields):
                raise _fail(name, f"{key} has {len(args)} entries for {len(fields)} FIELDS")
            if key == "SIZE":
                sizes = [_int(a, name, "SIZE") for a in args]
            elif key == "COUNT":
                counts = [_int(a, name, "COUNT") for a in args]
            else:
                types = [a.upper() for a in args]
        elif key == "WIDTH":
            width = _int(args[0] if args else "", name, "WIDTH")
        elif key == "HEIGHT":
            height = _int(args[0] if args else "", name, "HEIGHT")
        elif key == "POINTS":
            points = _int(args[0] if args else "", name, "POINTS")
        elif key == "DATA":
            kind = args[0].lower() if args else ""
            if kind not in _PCD_KINDS:
                raise _fail(name, f"unsupported PCD DATA {kind or '(none)'!r}; expected one of {', '.join(_PCD_KINDS)}")
            return fields, sizes, types, counts, width, height, points, kind, nxt
        elif fields is not None and _is_number(tok[0]):
            # PCD before v0.7 may have no DATA line: ASCII data start at the first numeric line
            return fields, sizes, types, counts, width, height, points, "ascii", start
        else:
            raise _fail(name, f"unexpected PCD header line starting {tok[0][:20]!r} (not a PCD file?)")
    raise _fail(name, "no DATA line: header only, or not a PCD file")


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
        normals when the file has ``normal_x normal_y normal_z``.

    Raises
    ------
    RegistrationError
        For a bad or header-only file, missing ``x y z``, an unsupported SIZE/TYPE, a
        WIDTH x HEIGHT that is not POINTS, data shorter or longer than declared, or a corrupt
        ``binary_compressed`` stream.
    """
    fields, sizes, types, counts, width, height, points, kind, body = _pcd_header(data, name)
    if fields is None:
        raise _fail(name, "PCD header has no FIELDS line")
    nf = len(fields)
    sizes = sizes or [4] * nf
    types = types or ["F"] * nf
    counts = counts or [1] * nf
    # WIDTH / HEIGHT / POINTS as PCL completes them
    if width is None and height is None:
        if points is None:
            raise _fail(name, "PCD header has none of WIDTH, HEIGHT, POINTS")
        width, height = points, 1
    elif height is None:
        height = 1
    elif width is None:
        raise _fail(name, f"PCD header gives HEIGHT {height} but no WIDTH")
    if points is None:
        points = width * height
    if width * height != points:
        raise _fail(name, f"WIDTH {width} x HEIGHT {height} = {width * height} but POINTS says {points}")
    if points == 0:
        raise _fail(name, "PCD header declares 0 points")

    dts = []
    for f, s, t, c in zip(fields, sizes, types, counts, strict=True):
        code = _PCD_TYPES.get((t[:1], s))
        if code is None:
            raise _fail(name, f"field {f!r}: unsupported SIZE {s} / TYPE {t}")
        if c < 1:
            raise _fail(name, f"field {f!r}: COUNT {c}")
        dts.append(np.dtype("<" + code))
    idx = {}
    for i, f in enumerate(fields):
        idx.setdefault(f, i)
    missing = [a for a in ("x", "y", "z") if a not in idx]
    if missing:
        raise _fail(name, f"PCD has no field {', '.join(missing)} (fields: {' '.join(fields)[:80]})")
    for a in ("x", "y", "z"):
        if counts[idx[a]] != 1:
            raise _fail(name, f"field {a!r} has COUNT {counts[idx[a]]}, expected 1")
    want = ["x", "y", "z"]
    has_normals = all(a in idx and counts[idx[a]] == 1 for a in ("normal_x", "normal_y", "normal_z"))
    if has_normals:
        want += ["normal_x", "normal_y", "normal_z"]
    rest = memoryview(data)[body:]
    if kind != "ascii" and len(rest) < 16 and not bytes(rest).strip():
        raise _fail(name, f"header only: no point data after the DATA line ({points} points declared)")
    step = sum(dt.itemsize * c for dt, c in zip(dts, counts, strict=True))
    need = points * step
    cols: dict[str, np.ndarray] = {}
    if kind == "ascii":
        col_of = np.cumsum([0] + counts[:-1])
        arr = _parse_ascii_table(bytes(rest), sum(counts), points, name, "PCD")
        cols = {a: arr[:, col_of[idx[a]]] for a in want}
    elif kind == "binary":
        if len(rest) < need:
            raise _fail(name, f"truncated binary PCD: {len(rest)} data bytes, {points} points x {step} bytes "
                              f"= {need} declared")
        if _trailing_junk(rest[need:]):
            raise _fail(name, f"binary PCD holds {len(rest) - need} bytes more than its {points} POINTS")
        rec = np.dtype([(f"f{i}", dt, (c,) if c > 1 else ()) for i, (dt, c) in enumerate(zip(dts, counts,
                                                                                          strict=True))])
        arr = np.frombuffer(rest, dtype=rec, count=points)
        cols = {a: arr[f"f{idx[a]}"] for a in want}
    else:  # binary_compressed: uint32 compressed size, uint32 size, LZF stream of field-major data
        if len(rest) < 8:
            raise _fail(name, "truncated binary_compressed PCD: no size fields after the DATA line")
        csize, usize = struct.unpack("<II", rest[:8])
        if usize != need:
            raise _fail(name, f"binary_compressed PCD: uncompressed size {usize} bytes, but {points} points x "
                              f"{step} bytes = {need}")
        if len(rest) - 8 < csize:
            raise _fail(name, f"truncated binary_compressed PCD: {len(rest) - 8} of {csize} compressed bytes")
        if _trailing_junk(rest[8 + csize:]):
            raise _fail(name, f"binary_compressed PCD has {len(rest) - 8 - csize} bytes after its LZF stream")
        if usize > 90 * csize + 64:  # LZF expands at most ~88x: refuse before allocating
            raise _fail(name, f"corrupt binary_compressed PCD: {csize} bytes cannot hold {usize}")
        try:
            raw = lzf_decompress(rest[8:8 + csize], usize)
        except LZFError as exc:
            raise _fail(name, f"corrupt binary_compressed PCD (LZF): {exc}") from None
        offsets = np.cumsum([0] + [points * dt.itemsize * c for dt, c in zip(dts, counts, strict=True)])
        cols = {a: np.frombuffer(raw, dtype=dts[idx[a]], count=points, offset=int(offsets[idx[a]])) for a in want}
    return _make_cloud(name, [cols[a] for a in want[:3]], [cols[a] for a in want[3:]] if has_normals else None)


# ----------------------------------------------------------------------------------------------
# PLY

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


def _ply_header(data: bytes, name: str):
    if not (data.startswith(b"ply\n") or data.startswith(b"ply\r\n")):
        raise _fail(name, "not a PLY file (does not start with 'ply')")
    fmt = None
    elements: list[tuple[str, int, list]] = []
    lines = _header_lines(data, name, "PLY")
    next(lines)
    for tok, _start, nxt in lines:
        if not tok:
            continue
        key = tok[0]
        if key in ("comment", "obj_info"):
            continue
        if key == "format":
            if len(tok) < 2 or tok[1] not in _PLY_FORMATS:
                raise _fail(name, f"bad PLY header: unsupported format {' '.join(tok[1:2])!r}")
            fmt = tok[1]
        elif key == "element":
            if len(tok) != 3:
                raise _fail(name, f"bad PLY header line {' '.join(tok)[:60]!r}")
            elements.append((tok[1], _int(tok[2], name, f"element {tok[1]} count"), []))
        elif key == "property":
            if not elements:
                raise _fail(name, "bad PLY header: property before any element")
            if len(tok) == 5 and tok[1] == "list":
                if tok[2] not in _PLY_TYPES or tok[3] not in _PLY_TYPES:
                    raise _fail(name, f"bad PLY header: unknown list type in {' '.join(tok)[:60]!r}")
                elements[-1][2].append((tok[4], None, (tok[2], tok[3])))
            elif len(tok) == 3 and tok[1] in _PLY_TYPES:
                elements[-1][2].append((tok[2], _PLY_TYPES[tok[1]], None))
            else:
                raise _fail(name, f"bad PLY header: property line {' '.join(tok)[:60]!r}")
        elif key == "end_header":
            if fmt is None:
                raise _fail(name, "bad PLY header: no format line")
            return fmt, elements, nxt
        else:
            raise _fail(name, f"bad PLY header: unexpected line starting {key[:20]!r}")
    raise _fail(name, "bad PLY header: no end_header line (header only, or not a PLY file)")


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
        The vertices' ``x y z`` as float64, with normals when ``nx ny nz`` are present.

    Raises
    ------
    RegistrationError
        For a bad header, no ``vertex`` element or no ``x y z`` in it, binary data shorter than
        declared, ASCII data with too few or malformed rows, or element layouts that cannot be
        skipped (list properties before ``vertex`` in a binary file, list properties in ``vertex``).
    """
    fmt, elements, body = _ply_header(data, name)
    order = _PLY_FORMATS[fmt]
    vi = next((i for i, e in enumerate(elements) if e[0] == "vertex"), None)
    if vi is None:
        raise _fail(name, f"PLY has no vertex element (elements: {' '.join(e[0] for e in elements)[:60]})")
    _, n, props = elements[vi]
    pnames = [p[0] for p in props]
    missing = [a for a in ("x", "y", "z") if a not in pnames]
    if missing:
        raise _fail(name, f"PLY vertex element has no property {', '.join(missing)}")
    if any(p[2] is not None for p in props):
        raise _fail(name, "PLY vertex element has list properties: unsupported")
    if n == 0:
        raise _fail(name, "PLY declares 0 vertices")
    idx = {}
    for i, p in enumerate(pnames):
        idx.setdefault(p, i)
    want = ["x", "y", "z"]
    has_normals = all(a in idx for a in ("nx", "ny", "nz"))
    if has_normals:
        want += ["nx", "ny", "nz"]
    rest = memoryview(data)[body:]
    if order is None:  # ascii: one line per element
        tail = bytes(rest)
        skip = sum(e[1] for e in elements[:vi])
        if skip:
            parts = tail.split(b"\n", skip)
            if len(parts) <= skip:
                raise _fail(name, f"ASCII PLY ends within the {skip} rows of the elements before vertex")
            tail = parts[skip]
        parts = tail.split(b"\n", n)
        block = tail if len(parts) <= n else tail[: len(tail) - len(parts[n]) - 1]
        if vi == len(elements) - 1 and len(parts) > n and parts[n].strip():
            raise _fail(name, f"ASCII PLY holds more rows than its {n} vertices (vertex is the last element)")
        arr = _parse_ascii_table(block, len(props), n, name, "PLY vertex")
        cols = {a: arr[:, idx[a]] for a in want}
    else:
        offset = 0
        for ename, count, eprops in elements[:vi]:
            if any(p[2] is not None for p in eprops):
                raise _fail(name, f"binary PLY: element {ename!r} before vertex has list properties: unsupported")
            offset += count * sum(np.dtype(p[1]).itemsize for p in eprops)
        rec = np.dtype([(f"p{i}", order + p[1]) for i, p in enumerate(props)])
        need = offset + n * rec.itemsize
        if len(rest) < min(need, 16) and not bytes(rest).strip():
            raise _fail(name, f"header only: no vertex data after end_header ({n} vertices declared)")
        if len(rest) < need:
            raise _fail(name, f"truncated binary PLY: {len(rest)} data bytes, {need} needed for {n} vertices")
        if vi == len(elements) - 1 and _trailing_junk(rest[need:]):
            raise _fail(name, f"binary PLY holds {len(rest) - need} bytes more than its {n} vertices")
        arr = np.frombuffer(rest, dtype=rec, count=n, offset=offset)
        cols = {a: arr[f"p{idx[a]}"] for a in want}
    return _make_cloud(name, [cols[a] for a in want[:3]], [cols[a] for a in want[3:]] if has_normals else None)


# ----------------------------------------------------------------------------------------------
# KITTI .bin, LAS/LAZ


def read_kitti_bin(data: bytes, name: str) -> Cloud:
    """Parse a KITTI Velodyne scan: little-endian float32 records ``x y z intensity``.

    Parameters
    ----------
    data : bytes
        The file's contents.
    name : str
        File name quoted in error messages.

    Returns
    -------
    Cloud
        ``len(data) // 16`` points (intensity dropped).

    Raises
    ------
    RegistrationError
        When the size is not a positive multiple of 16 bytes.
    """
    if len(data) == 0 or len(data) % 16:
        raise _fail(name, f"KITTI .bin size {len(data)} bytes is not a multiple of 16 (float32 x y z intensity)")
    arr = np.frombuffer(data, dtype="<f4").reshape(-1, 4)
    return _make_cloud(name, [arr[:, 0], arr[:, 1], arr[:, 2]], None)


_LAZ_MAX_RATIO = 20_000  # lazrs packs identical points ~2,900:1; more than this is a corrupt count


def _check_las_header(data: bytes, name: str) -> None:
    """Check the LAS public header block against the file size before laspy reads it.

    laspy trusts the header's counts: a corrupt VLR count makes it loop for minutes, a corrupt
    point count makes it allocate gigabytes. The layout (LAS 1.0-1.4, ASPRS): ``LASF``; version at
    24-25; header size (u16) at 94; offset to point data (u32) at 96; VLR count (u32) at 100;
    point format (u8, bit 7 = LAZ) at 104; record length (u16) at 105; point count (u32) at 107,
    in 1.4 (u64) at 247; 1.4 EVLR start (u64) at 235 and count (u32) at 243.
    """
    if not data.startswith(b"LASF"):
        raise _fail(name, "not a LAS/LAZ file (no LASF signature)")
    if len(data) < 227:
        raise _fail(name, f"not a LAS/LAZ file: {len(data)} bytes, shorter than a LAS header")
    major, minor = data[24], data[25]
    hsize, offset, nvlr = struct.unpack_from("<HII", data, 94)
    fmt, reclen, count = struct.unpack_from("<BHI", data, 104)
    if major != 1 or minor > 4:
        raise _fail(name, f"unsupported or corrupt LAS version {major}.{minor}")
    if minor >= 4:
        if len(data) < 375:
            raise _fail(name, "truncated LAS 1.4 header")
        evlr_start, n_evlr, count14 = struct.unpack_from("<QIQ", data, 235)
        count = count or count14
        if n_evlr and (evlr_start < offset or evlr_start + 60 * n_evlr > len(data)):
            raise _fail(name, f"corrupt LAS header: {n_evlr} extended VLRs do not fit in the file")
    if not 227 <= hsize <= offset <= len(data):
        raise _fail(name, f"corrupt LAS header: header size {hsize}, point data at {offset}, file {len(data)} bytes")
    if 54 * nvlr > offset - hsize:
        raise _fail(name, f"corrupt LAS header: {nvlr} VLRs do not fit before the point data")
    if (fmt & 0x3F) > 10 or reclen == 0:
        raise _fail(name, f"corrupt LAS header: point format {fmt & 0x3F}, record length {reclen}")
    end = len(data)  # end of the point data: the waveform packets (1.3+) or the EVLRs (1.4) follow it
    if minor >= 3:
        (waveform_start,) = struct.unpack_from("<Q", data, 227) if len(data) >= 235 else (0,)
        if offset <= waveform_start < end:
            end = waveform_start
    if minor >= 4 and n_evlr and evlr_start < end:
        end = evlr_start
    stored = end - offset
    if fmt & 0xC0:  # LAZ
        if count * reclen > _LAZ_MAX_RATIO * stored + 65536:
            raise _fail(name, f"corrupt or truncated LAZ: {count} points cannot fit in {stored} bytes")
        _check_laszip_vlr(data, name, hsize, offset, nvlr, count, reclen)
    elif count * reclen > stored:
        raise _fail(name, f"truncated LAS: {stored} bytes of point data, {count} points x {reclen} bytes declared")
    elif stored - count * reclen >= reclen:
        raise _fail(name, f"LAS holds {stored // reclen} point records, its header declares {count}")


# LASzip item types -> record bytes (None: any): BYTE, SHORT, INT, LONG, FLOAT, DOUBLE, POINT10,
# GPSTIME11, RGB12, WAVEPACKET13, POINT14, RGB14, RGBNIR14, WAVEPACKET14, BYTE14
_LASZIP_ITEM_SIZES = {0: None, 1: None, 2: None, 3: None, 4: None, 5: None, 6: 20, 7: 8, 8: 6, 9: 29, 10: 30,
                      11: 6, 12: 8, 13: 29, 14: None}


def _check_laszip_vlr(data: bytes, name: str, hsize: int, offset: int, nvlr: int, count: int, reclen: int) -> None:
    """Check the LASzip VLR's chunk size and the chunk-table offset (lazrs panics on some bad values).

    A VLR is a 54-byte header (record id u16 at 18, payload length u16 at 20) and its payload;
    LASzip's (user id ``laszip encoded``, record 22204) has the chunk size (u32) at payload byte 12.
    The point data start with the chunk table's offset (i64, -1 when absent).
    """
    pos, chunk = hsize, None
    for _ in range(nvlr):
        if pos + 54 > offset:
            raise _fail(name, "corrupt LAS header: VLRs run into the point data")
        user = data[pos + 2:pos + 18].rstrip(b"\0")
        rid, plen = struct.unpack_from("<HH", data, pos + 18)
        if user == b"laszip encoded" and rid == 22204:
            if plen < 34 or pos + 54 + plen > offset:
                raise _fail(name, "corrupt LAZ: LASzip VLR too short")
            (chunk,) = struct.unpack_from("<I", data, pos + 54 + 12)
            (n_items,) = struct.unpack_from("<H", data, pos + 54 + 32)
            if plen < 34 + 6 * n_items:
                raise _fail(name, "corrupt LAZ: LASzip VLR too short for its items")
            items = [struct.unpack_from("<HHH", data, pos + 54 + 34 + 6 * i) for i in range(n_items)]
        pos += 54 + plen
    if chunk is None:
        raise _fail(name, "corrupt LAZ: compressed point format but no LASzip VLR")
    for typ, size, _version in items:
        if typ not in _LASZIP_ITEM_SIZES or _LASZIP_ITEM_SIZES[typ] not in (None, size):
            raise _fail(name, f"corrupt LAZ: LASzip item type {typ} of {size} bytes")
    if sum(it[1] for it in items) != reclen:
        raise _fail(name, f"corrupt LAZ: LASzip items total {sum(it[1] for it in items)} bytes, records are {reclen}")
    if chunk == 0 or (chunk != 0xFFFFFFFF and chunk > max(count, 1_000_000)):
        raise _fail(name, f"corrupt LAZ: chunk size {chunk} for {count} points")
    if offset + 8 > len(data):
        raise _fail(name, "truncated LAZ: no point data")
    (table,) = struct.unpack_from("<q", data, offset)
    if table != -1 and not offset + 8 <= table <= len(data):
        raise _fail(name, f"corrupt LAZ: chunk table offset {table} outside the file")


def read_las(data: bytes, name: str) -> Cloud:
    """Parse a LAS or LAZ file with ``laspy`` (``lazrs`` backend for LAZ).

    Parameters
    ----------
    data : bytes
        The file's contents.
    name : str
        File name quoted in error messages.

    Returns
    -------
    Cloud
        The scaled and offset ``x y z`` as float64.

    Raises
    ------
    RegistrationError
        When laspy cannot read the file, or it holds fewer points than its header declares.
    """
    try:
        import laspy
    except ImportError:
        raise _fail(name, "reading LAS/LAZ needs the laspy package (pip install 'laspy[lazrs]')") from None
    _check_las_header(data, name)
    try:
        las = laspy.read(io.BytesIO(data))
        declared = int(las.header.point_count)
        x, y, z = (np.asarray(c, dtype=np.float64) for c in (las.x, las.y, las.z))
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as exc:  # noqa: BLE001 -- laspy raises many kinds; lazrs panics are BaseExceptions
        raise _fail(name, f"not a readable LAS/LAZ file ({type(exc).__name__}: {exc})") from None
    if len(x) != declared:
        raise _fail(name, f"LAS holds {len(x)} points, its header declares {declared}")
    return _make_cloud(name, [x, y, z], None)


# ----------------------------------------------------------------------------------------------
# writers


def _need_3d(cloud: Cloud, what: str) -> None:
    if cloud.dim != 3:
        raise RegistrationError(f"{what} holds 3D points; this cloud is {cloud.dim}D")


def _columns(cloud: Cloud) -> tuple[list[str], np.ndarray]:
    if cloud.normals is None:
        return ["x", "y", "z"], cloud.points
    return ["x", "y", "z", "nx", "ny", "nz"], np.hstack([cloud.points, cloud.normals])


def encode_pcd(cloud: Cloud, *, ascii: bool = False, float32: bool = False) -> bytes:
    """Encode a 3D cloud as a PCD v0.7 file (``DATA binary`` or ``DATA ascii``).

    Parameters
    ----------
    cloud : Cloud
        A 3D cloud; normals are written as ``normal_x normal_y normal_z`` when present.
    ascii : bool
        Write ``DATA ascii`` (17 significant digits, exact) instead of ``DATA binary``.
    float32 : bool
        Store float32 (``SIZE 4``, what PCL's own point types use) instead of float64.

    Returns
    -------
    bytes
        The file's contents.
    """
    _need_3d(cloud, "PCD")
    names, arr = _columns(cloud)
    names = [{"nx": "normal_x", "ny": "normal_y", "nz": "normal_z"}.get(a, a) for a in names]
    dt = np.dtype("<f4" if float32 else "<f8")
    k, n = len(names), arr.shape[0]
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(names)}\nSIZE {' '.join([str(dt.itemsize)] * k)}\nTYPE {' '.join(['F'] * k)}\n"
        f"COUNT {' '.join(['1'] * k)}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n"
        f"DATA {'ascii' if ascii else 'binary'}\n"
    ).encode("ascii")
    if ascii:
        buf = io.StringIO()
        np.savetxt(buf, arr.astype(dt), fmt="%.9g" if float32 else "%.17g")
        return header + buf.getvalue().encode("ascii")
    return header + np.ascontiguousarray(arr, dtype=dt).tobytes()


def encode_ply(cloud: Cloud, *, float32: bool = False) -> bytes:
    """Encode a 3D cloud as a binary little-endian PLY file (a ``vertex`` element).

    Parameters
    ----------
    cloud : Cloud
        A 3D cloud; normals are written as ``nx ny nz`` when present.
    float32 : bool
        Store ``float`` instead of ``double`` properties.

    Returns
    -------
    bytes
        The file's contents.
    """
    _need_3d(cloud, "PLY")
    names, arr = _columns(cloud)
    t = "float" if float32 else "double"
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment written by registration\n"
        f"element vertex {arr.shape[0]}\n" + "".join(f"property {t} {a}\n" for a in names) + "end_header\n"
    ).encode("ascii")
    return header + np.ascontiguousarray(arr, dtype="<f4" if float32 else "<f8").tobytes()


def encode_kitti_bin(cloud: Cloud) -> bytes:
    """Encode a 3D cloud as a KITTI ``.bin`` (float32 ``x y z intensity``, intensity 0).

    Parameters
    ----------
    cloud : Cloud
        A 3D cloud (normals are not stored).

    Returns
    -------
    bytes
        The file's contents (16 bytes per point).
    """
    _need_3d(cloud, "KITTI .bin")
    out = np.zeros((len(cloud), 4), dtype="<f4")
    out[:, :3] = cloud.points
    return out.tobytes()
