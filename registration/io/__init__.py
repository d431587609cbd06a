"""Readers: CARMEN 2D laser logs and Kümmerle-style relations (3D clouds come with the 3D issue)."""

from .clouds import load_cloud, write_atomic
from .scans2d import LaserScan, Relation, read_carmen, read_relations, scan_to_cloud

__all__ = ["load_cloud", "write_atomic", "LaserScan", "Relation", "read_carmen", "read_relations", "scan_to_cloud"]
