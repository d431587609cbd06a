"""Readers and writers: CARMEN 2D laser logs, Kümmerle-style relations, point files and 3D clouds."""

from .clouds import load_cloud, save_cloud, write_atomic
from .scans2d import LaserScan, Relation, read_carmen, read_relations, scan_to_cloud

__all__ = [
    "load_cloud",
    "save_cloud",
    "write_atomic",
    "LaserScan",
    "Relation",
    "read_carmen",
    "read_relations",
    "scan_to_cloud",
]
