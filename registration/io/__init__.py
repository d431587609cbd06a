"""Readers and writers: CARMEN 2D laser logs, Kümmerle-style relations, point files and 3D clouds.

Cloud formats are one module each in :mod:`registration.io.formats`, registered in its ``FORMATS``
registry; ``load_cloud`` / ``save_cloud`` dispatch through it and ``cloud_suffixes()`` lists what a
folder of frames may hold.
"""

from .aligned import aligned_cloud
from .clouds import cloud_suffixes, load_cloud, save_cloud, write_atomic
from .scans2d import LaserScan, Relation, read_carmen, read_relations, scan_to_cloud

__all__ = [
    "aligned_cloud",
    "cloud_suffixes",
    "load_cloud",
    "save_cloud",
    "write_atomic",
    "LaserScan",
    "Relation",
    "read_carmen",
    "read_relations",
    "scan_to_cloud",
]
