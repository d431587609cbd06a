"""NumPy ``.npy`` arrays (the NPY format, NumPy Enhancement Proposal 1, NEP 1).

Read: an ``(N, 2)`` or ``(N, 3)`` numeric array (more columns: the first 3 are used), without
pickles. Written: the ``(N, d)`` points as float64.
"""

from __future__ import annotations

import io
import tokenize
import warnings
import zipfile

import numpy as np

from ...types import Cloud, RegistrationError
from . import FORMATS, CloudFormat, WriteOptions
from ._common import table_to_cloud

__all__ = ["read_npy"]


def read_npy(data: bytes, name: str) -> Cloud:
    """Parse a ``.npy`` file of point coordinates.

    Parameters
    ----------
    data : bytes
        The file's contents.
    name : str
        File name quoted in error messages.

    Returns
    -------
    Cloud
        ``(N, 2)`` or ``(N, 3)`` float64 points, the array's units and frame.

    Raises
    ------
    RegistrationError
        For a file ``np.load`` cannot read without pickles, or an array that is not a numeric
        table of 2 or more columns.
    """
    with warnings.catch_warnings():  # a corrupt header is parsed as Python: SyntaxWarning / DeprecationWarning
        warnings.simplefilter("ignore", SyntaxWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        return _read(data, name)


def _read(data: bytes, name: str) -> Cloud:
    _check_header(data, name)
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile,  # PK...: np.load takes it for a .npz
            SyntaxError, tokenize.TokenError) as exc:  # a corrupt header dict (NumPy parses it as Python)
        raise RegistrationError(f"{name}: not a readable .npy file ({' '.join(str(exc).split())})") from None
    if np.iscomplexobj(arr):  # np.asarray(float) would drop the imaginary part with a mere warning
        raise RegistrationError(f"{name}: complex {arr.dtype} array; coordinates must be real numbers")
    return table_to_cloud(name, arr)


def _check_header(data: bytes, name: str) -> None:
    """Refuse a header whose shape and dtype need more bytes than the file holds, before ``np.load``
    allocates them (a header claiming 10^12 x 3 floats would otherwise allocate 24 TB first)."""
    f = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(f)
        elif version in ((2, 0), (3, 0)):
            shape, _, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            return  # np.load gives its own message
    except (ValueError, OSError, EOFError, SyntaxError, tokenize.TokenError):
        return  # not a .npy header: np.load says so
    if dtype.hasobject:
        return  # refused by np.load(allow_pickle=False)
    need = int(np.prod(shape, dtype=object)) * dtype.itemsize
    have = len(data) - f.tell()
    if need > have:
        raise RegistrationError(f"{name}: the .npy header declares shape {tuple(shape)} of {dtype} "
                                f"({need:,} bytes) but the file holds {have:,} bytes of data")


def _write(cloud: Cloud, opt: WriteOptions) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(cloud.points, dtype=np.float64), allow_pickle=False)
    return buf.getvalue()


FORMATS.register(CloudFormat(
    name="npy",
    description="NumPy .npy array of (N, 2) or (N, 3) coordinates (NEP 1)",
    order=50,
    suffixes=(".npy",),
    read_bytes=read_npy,
    write=_write,
))
