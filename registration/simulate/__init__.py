"""Simulated sensor data with exact ground truth, for tests, benchmarks and studies.

Modules
-------
``street``
    ``simulate_lidar_scan`` ray-casts a spinning multi-beam LiDAR (HDL-64-like by default) against
    an analytic street scene (``street_scene``); ``lidar_pair``: two scans and their exact
    ``T_target_source``.
``degenerate``
    ``degenerate_scene``: corridor, tunnel and floor samplings that leave directions unconstrained;
    ``degenerate_offset``: a guess wrong only along them.
``raycast``
    ``Scene`` (arrays of boxes, ellipsoids, capped cylinders and room shells) and ``cast``: the
    first hit of every ray in closed form, all rays at once.
``objects``
    Object scale (0.10-0.30 m): ``object_scene`` (a random asymmetric object), ``scan_object`` (a
    turntable range scanner, like the Stanford scans), ``object_pair``.
``rooms``
    Room scale: ``room_scene`` (a furnished room), ``depth_frame`` (a Kinect-like depth camera),
    ``room_fragment`` (frames fused along a short path, like 3DMatch), ``room_pair``.
"""

from __future__ import annotations

from .degenerate import degenerate_offset, degenerate_scene
from .objects import object_pair, object_scene, scan_object
from .raycast import Scene, cast
from .rooms import depth_frame, room_fragment, room_pair, room_scene
from .street import lidar_pair, simulate_lidar_scan, street_scene

__all__ = [
    "Scene",
    "cast",
    "degenerate_offset",
    "degenerate_scene",
    "depth_frame",
    "lidar_pair",
    "object_pair",
    "object_scene",
    "room_fragment",
    "room_pair",
    "room_scene",
    "scan_object",
    "simulate_lidar_scan",
    "street_scene",
]
