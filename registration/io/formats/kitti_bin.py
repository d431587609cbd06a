"""KITTI Velodyne scans (Geiger et al., "Vision meets robotics: the KITTI dataset", IJRR 2013).

A ``.bin`` file is a flat array of little-endian float32 records ``x y z reflectance`` (16 bytes
per point, metres, the Velodyne's frame: x forward, y left, z up), as the KITTI raw data and
odometry devkits read it. The reflectance is read as the float32 attribute ``intensity``
(``Cloud.attributes``; [0, 1] in KITTI's scans) and written back from it (0 when the cloud has none).
"""

from __future__ import annotations

import numpy as np

from ...types import Cloud, RegistrationError
from . import FORMATS, CloudFormat, WriteOptions
from ._common import attribute_column, fail, make_cloud, need_3d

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
        ``len(data) // 16`` points, float64, metres, sensor frame; the fourth value as the
        float32 attribute ``intensity``.

    Raises
    ------
    RegistrationError
        When the size is not a positive multiple of 16 bytes.
    """
    if len(data) == 0 or len(data) % 16:
        raise fail(name, f"KITTI .bin size {len(data)} bytes is not a multiple of 16 (float32 x y z intensity)")
    arr = np.frombuffer(data, dtype="<f4").reshape(-1, 4)
    return make_cloud(name, [arr[:, 0], arr[:, 1], arr[:, 2]], None,
                      attributes={"intensity": attribute_column(arr[:, 3])})


def encode_kitti_bin(cloud: Cloud) -> bytes:
    """Encode a 3D cloud as a KITTI ``.bin`` (float32 ``x y z intensity``).

    Parameters
    ----------
    cloud : Cloud
        A 3D cloud (normals and other attributes are not stored). The ``intensity`` attribute,
        when present, is stored as float32; without it, 0.

    Returns
    -------
    bytes
        The file's contents (16 bytes per point).

    Raises
    ------
    RegistrationError
        For a 2D cloud, or an ``intensity`` attribute of more than one value per point.
    """
    need_3d(cloud, "KITTI .bin")
    out = np.zeros((len(cloud), 4), dtype="<f4")
    out[:, :3] = cloud.points
    intensity = None if cloud.attributes is None else cloud.attributes.get("intensity")
    if intensity is not None:
        if intensity.ndim != 1:
            raise RegistrationError(f"KITTI .bin stores one intensity per point; the cloud's has shape "
                                    f"{intensity.shape}")
        out[:, 3] = intensity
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
