"""LAS and LAZ, the ASPRS LiDAR data exchange format (LAS 1.0-1.4) and its LASzip compression.

Specification: ASPRS, "LAS Specification 1.4 - R15" (2019) for the public header block and the
(extended) variable length records; Isenburg, "LASzip: lossless compression of LiDAR data",
PE&RS 2013, for LAZ. Files are read with ``laspy`` (``lazrs`` backend for LAZ), imported only when a
file is read, after the header has been checked against the file size (:func:`_check_las_header`):
laspy trusts the header's counts. The point records' ``intensity`` (uint16), ``classification``,
``return_number`` (uint8), ``gps_time`` (float64, s) and ``red green blue`` (uint16) become
``Cloud.attributes`` when the point format has them. Not written.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass

import numpy as np

from ...types import Cloud
from . import FORMATS, CloudFormat
from ._common import attribute_column, fail, make_cloud

__all__ = ["read_las"]

_ATTRIBUTES = ("intensity", "classification", "return_number", "gps_time", "red", "green", "blue")
_LAZ_MAX_RATIO = 20_000  # lazrs packs identical points ~2,900:1; more than this is a corrupt count

# LASzip item types -> record bytes (None: any): BYTE, SHORT, INT, LONG, FLOAT, DOUBLE, POINT10,
# GPSTIME11, RGB12, WAVEPACKET13, POINT14, RGB14, RGBNIR14, WAVEPACKET14, BYTE14
_LASZIP_ITEM_SIZES = {0: None, 1: None, 2: None, 3: None, 4: None, 5: None, 6: 20, 7: 8, 8: 6, 9: 29, 10: 30,
                      11: 6, 12: 8, 13: 29, 14: None}


@dataclass(frozen=True)
class _LasHeader:
    """The public header block's fields that locate the VLRs and the point records."""

    minor: int  # LAS 1.<minor>
    hsize: int  # header size
    offset: int  # offset to the point data
    nvlr: int  # number of VLRs
    fmt: int  # point data format (bits 6-7 set: LAZ)
    reclen: int  # point record length
    count: int  # number of point records
    evlr_start: int = 0  # 1.4: start of the first EVLR
    n_evlr: int = 0  # 1.4: number of EVLRs

    @property
    def laz(self) -> bool:
        return bool(self.fmt & 0xC0)


def _public_header(data: bytes, name: str) -> _LasHeader:
    """Read and check the public header block's version and, for 1.4, its EVLRs.

    The layout (LAS 1.0-1.4): ``LASF``; version at 24-25; header size (u16) at 94; offset to point
    data (u32) at 96; VLR count (u32) at 100; point format (u8, bit 7 = LAZ) at 104; record length
    (u16) at 105; point count (u32) at 107, in 1.4 (u64) at 247; 1.4 EVLR start (u64) at 235 and
    count (u32) at 243.
    """
    if not data.startswith(b"LASF"):
        raise fail(name, "not a LAS/LAZ file (no LASF signature)")
    if len(data) < 227:
        raise fail(name, f"not a LAS/LAZ file: {len(data)} bytes, shorter than a LAS header")
    major, minor = data[24], data[25]
    hsize, offset, nvlr = struct.unpack_from("<HII", data, 94)
    fmt, reclen, count = struct.unpack_from("<BHI", data, 104)
    if major != 1 or minor > 4:
        raise fail(name, f"unsupported or corrupt LAS version {major}.{minor}")
    if minor < 4:
        return _LasHeader(minor, hsize, offset, nvlr, fmt, reclen, count)
    if len(data) < 375:
        raise fail(name, "truncated LAS 1.4 header")
    evlr_start, n_evlr, count14 = struct.unpack_from("<QIQ", data, 235)
    if n_evlr and (evlr_start < offset or evlr_start + 60 * n_evlr > len(data)):
        raise fail(name, f"corrupt LAS header: {n_evlr} extended VLRs do not fit in the file")
    return _LasHeader(minor, hsize, offset, nvlr, fmt, reclen, count or count14, evlr_start, n_evlr)


def _check_layout(h: _LasHeader, size: int, name: str) -> None:
    if not 227 <= h.hsize <= h.offset <= size:
        raise fail(name, f"corrupt LAS header: header size {h.hsize}, point data at {h.offset}, file {size} bytes")
    if 54 * h.nvlr > h.offset - h.hsize:
        raise fail(name, f"corrupt LAS header: {h.nvlr} VLRs do not fit before the point data")
    if (h.fmt & 0x3F) > 10 or h.reclen == 0:
        raise fail(name, f"corrupt LAS header: point format {h.fmt & 0x3F}, record length {h.reclen}")


def _point_data_end(data: bytes, h: _LasHeader) -> int:
    """End of the point data: the waveform packets (1.3+) or the EVLRs (1.4) follow it."""
    end = len(data)
    if h.minor >= 3:
        (waveform_start,) = struct.unpack_from("<Q", data, 227) if len(data) >= 235 else (0,)
        if h.offset <= waveform_start < end:
            end = waveform_start
    if h.minor >= 4 and h.n_evlr and h.evlr_start < end:
        end = h.evlr_start
    return end


def _check_las_header(data: bytes, name: str) -> None:
    """Check the LAS public header block against the file size before laspy reads it.

    laspy trusts the header's counts: a corrupt VLR count makes it loop over records that are not
    there, a corrupt point count makes it allocate gigabytes. See :func:`_public_header` for the
    layout.

    Raises
    ------
    RegistrationError
        For a header that is not LAS 1.0-1.4, or counts and offsets that do not fit in the file.
    """
    h = _public_header(data, name)
    _check_layout(h, len(data), name)
    stored = _point_data_end(data, h) - h.offset
    count, reclen = h.count, h.reclen
    if h.laz:
        if count * reclen > _LAZ_MAX_RATIO * stored + 65536:
            raise fail(name, f"corrupt or truncated LAZ: {count} points cannot fit in {stored} bytes")
        _check_laszip_vlr(data, name, h.hsize, h.offset, h.nvlr, count, reclen)
    elif count * reclen > stored:
        raise fail(name, f"truncated LAS: {stored} bytes of point data, {count} points x {reclen} bytes declared")
    elif stored - count * reclen >= reclen:
        raise fail(name, f"LAS holds {stored // reclen} point records, its header declares {count}")


def _find_laszip_vlr(data: bytes, name: str, hsize: int, offset: int, nvlr: int):
    """``(chunk size, [(item type, size, version), ...])`` of the LASzip VLR.

    A VLR is a 54-byte header (record id u16 at 18, payload length u16 at 20) and its payload;
    LASzip's (user id ``laszip encoded``, record 22204) has the chunk size (u32) at payload byte 12
    and its item count (u16) at 32, followed by the items (3 x u16 each).
    """
    pos, found = hsize, None
    for _ in range(nvlr):
        if pos + 54 > offset:
            raise fail(name, "corrupt LAS header: VLRs run into the point data")
        user = data[pos + 2:pos + 18].rstrip(b"\0")
        rid, plen = struct.unpack_from("<HH", data, pos + 18)
        if user == b"laszip encoded" and rid == 22204:
            found = _laszip_payload(data, name, pos + 54, plen, offset)
        pos += 54 + plen
    if found is None:
        raise fail(name, "corrupt LAZ: compressed point format but no LASzip VLR")
    return found


def _laszip_payload(data: bytes, name: str, start: int, plen: int, offset: int):
    if plen < 34 or start + plen > offset:
        raise fail(name, "corrupt LAZ: LASzip VLR too short")
    (chunk,) = struct.unpack_from("<I", data, start + 12)
    (n_items,) = struct.unpack_from("<H", data, start + 32)
    if plen < 34 + 6 * n_items:
        raise fail(name, "corrupt LAZ: LASzip VLR too short for its items")
    return chunk, [struct.unpack_from("<HHH", data, start + 34 + 6 * i) for i in range(n_items)]


def _check_laszip_vlr(data: bytes, name: str, hsize: int, offset: int, nvlr: int, count: int, reclen: int) -> None:
    """Check the LASzip VLR's items and chunk size and the chunk-table offset (lazrs panics on some bad values).

    The point data start with the chunk table's offset (i64, -1 when absent).
    """
    chunk, items = _find_laszip_vlr(data, name, hsize, offset, nvlr)
    for typ, size, _version in items:
        if typ not in _LASZIP_ITEM_SIZES or _LASZIP_ITEM_SIZES[typ] not in (None, size):
            raise fail(name, f"corrupt LAZ: LASzip item type {typ} of {size} bytes")
    if sum(it[1] for it in items) != reclen:
        raise fail(name, f"corrupt LAZ: LASzip items total {sum(it[1] for it in items)} bytes, records are {reclen}")
    if chunk == 0 or (chunk != 0xFFFFFFFF and chunk > max(count, 1_000_000)):
        raise fail(name, f"corrupt LAZ: chunk size {chunk} for {count} points")
    if offset + 8 > len(data):
        raise fail(name, "truncated LAZ: no point data")
    (table,) = struct.unpack_from("<q", data, offset)
    if table != -1 and not offset + 8 <= table <= len(data):
        raise fail(name, f"corrupt LAZ: chunk table offset {table} outside the file")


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
        The scaled and offset ``x y z`` as float64 (the file's coordinate reference system);
        ``intensity``, ``classification``, ``return_number``, ``gps_time`` and ``red green blue``
        in ``attributes``, those the point format has, in laspy's types.

    Raises
    ------
    RegistrationError
        When laspy is missing or cannot read the file, the header does not fit the file, or the
        file holds fewer points than its header declares.
    """
    try:
        import laspy
    except ImportError:
        raise fail(name, "reading LAS/LAZ needs the laspy package (pip install 'laspy[lazrs]')") from None
    _check_las_header(data, name)
    try:
        las = laspy.read(io.BytesIO(data))
        declared = int(las.header.point_count)
        x, y, z = (np.asarray(c, dtype=np.float64) for c in (las.x, las.y, las.z))
        dims = set(las.point_format.dimension_names)
        attrs = {a: attribute_column(np.asarray(las[a])) for a in _ATTRIBUTES if a in dims}
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as exc:  # noqa: BLE001 -- laspy raises many kinds; lazrs panics are BaseExceptions
        raise fail(name, f"not a readable LAS/LAZ file ({type(exc).__name__}: {exc})") from None
    if len(x) != declared:
        raise fail(name, f"LAS holds {len(x)} points, its header declares {declared}")
    return make_cloud(name, [x, y, z], None, attributes=attrs)


FORMATS.register(CloudFormat(
    name="las",
    description="ASPRS LAS 1.0-1.4 and LASzip-compressed LAZ (read with laspy)",
    order=40,
    suffixes=(".las", ".laz"),
    read_bytes=read_las,
))
