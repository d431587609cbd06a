"""NumPy ``.npy`` arrays (the NPY format, NumPy Enhancement Proposal 1, NEP 1).

Read: an ``(N, 2)`` or ``(N, 3)`` numeric array (more columns: the first 3 are used), without
pickles. Written: the ``(N, d)`` points as float64.
"""

from __future__ import annotations

import io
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
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:  # PK...: np.load takes it for a .npz
        raise RegistrationError(f"{name}: not a readable .npy file ({exc})") from None
    return table_to_cloud(name, arr)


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
