"""KITTI Velodyne scans (Geiger et al., "Vision meets robotics: the KITTI dataset", IJRR 2013).

A ``.bin`` file is a flat array of little-endian float32 records ``x y z reflectance`` (16 bytes
per point, metres, the Velodyne's frame: x forward, y left, z up), as the KITTI raw data and
odometry devkits read it. The reflectance is dropped; written files store 0.
"""

from __future__ import annotations

import numpy as np

from ...types import Cloud
from . import FORMATS, CloudFormat, WriteOptions
from ._common import fail, make_cloud, need_3d

__all__ = ["encode_kitti_bin", "read_kitti_bin"]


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
        ``len(data) // 16`` points (intensity dropped), float64, metres, sensor frame.

    Raises
    ------
    RegistrationError
        When the size is not a positive multiple of 16 bytes.
    """
    if len(data) == 0 or len(data) % 16:
        raise fail(name, f"KITTI .bin size {len(data)} bytes is not a multiple of 16 (float32 x y z intensity)")
    arr = np.frombuffer(data, dtype="<f4").reshape(-1, 4)
    return make_cloud(name, [arr[:, 0], arr[:, 1], arr[:, 2]], None)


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
    need_3d(cloud, "KITTI .bin")
    out = np.zeros((len(cloud), 4), dtype="<f4")
    out[:, :3] = cloud.points
    return out.tobytes()


def _write(cloud: Cloud, opt: WriteOptions) -> bytes:
    return encode_kitti_bin(cloud)


FORMATS.register(CloudFormat(
    name="kitti_bin",
    description="KITTI Velodyne scan (Geiger et al. 2013): float32 x y z reflectance records",
    order=30,
    suffixes=(".bin",),
    read_bytes=read_kitti_bin,
    write=_write,
))
