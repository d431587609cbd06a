"""CARMEN laser logs (``.clf``, ``.clf.bz2``, ``.clf.gz``) and relation files (``.relations``).

CARMEN ``FLASER`` line (Montemerlo et al., CARMEN robot navigation toolkit)::

    FLASER n r_1 ... r_n  x y theta  odom_x odom_y odom_theta  ipc_timestamp hostname logger_timestamp

``x y theta`` is the laser's pose, ``odom_*`` the robot's odometry pose (metres, radians, world
frame). Beams: ``n`` readings over ``fov`` (default 180 deg), the first at ``-fov/2``
(x forward, y left), ``angle_increment = fov / n`` (CARMEN's convention for front lasers: 180 beams
at 1 deg). Ranges at or beyond ``max_range`` are no-returns.

Relations file (Kümmerle et al., *On measuring the accuracy of SLAM algorithms*, 2009)::

    t1 t2 dx dy dz droll dpitch dyaw

the pose of the scan at ``t2`` in the frame of the scan at ``t1``.
"""

from __future__ import annotations

import bz2
import gzip
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import lie
from ..types import Cloud, RegistrationError


@dataclass(frozen=True)
class LaserScan:
    """One 2D laser scan of a log.

    Attributes
    ----------
    ranges : (n,) array
        Range of each beam (m).
    angle_min, angle_increment : float
        Bearing of beam 0 and the step between beams (rad), sensor frame.
    laser_pose, odom_pose : (3,) arrays
        ``(x, y, theta)`` in the log's world frame (m, rad).
    timestamp : float
        The IPC timestamp (s); relations refer to it.
    index : int
        Position of the scan in the log (0-based, FLASER lines only).
    """

    ranges: np.ndarray
    angle_min: float
    angle_increment: float
    laser_pose: np.ndarray
    odom_pose: np.ndarray
    timestamp: float
    index: int

    @property
    def T_world_laser(self) -> np.ndarray:
        """(3, 3) SE(2) pose of the laser in the world frame."""
        return lie.from_xytheta(*self.laser_pose)


@dataclass(frozen=True)
class Relation:
    """A reference relative pose: ``T_t1_t2`` is the pose of the scan at ``t2`` in the frame at ``t1``."""

    t1: float
    t2: float
    T_t1_t2: np.ndarray


def _open_text(path: Path):
    suffix = path.suffix.lower()
    if suffix == ".bz2":
        return bz2.open(path, "rt", errors="replace")
    if suffix == ".gz":
        return gzip.open(path, "rt", errors="replace")
    return open(path, errors="replace")


def read_carmen(path: str | Path, fov_deg: float = 180.0) -> list[LaserScan]:
    """Read every ``FLASER`` scan of a CARMEN log.

    Raises
    ------
    RegistrationError
        When the file is missing, unreadable (corrupt compression) or holds no valid FLASER line;
        the message names the file and the first bad line.
    """
    p = Path(path)
    if not p.is_file():
        raise RegistrationError(f"{path}: no such file")
    scans: list[LaserScan] = []
    fov = np.deg2rad(fov_deg)
    try:
        with _open_text(p) as fh:
            for lineno, line in enumerate(fh, 1):
                if not line.startswith("FLASER"):
                    continue
                parts = line.split()
                try:
                    n = int(parts[1])
                    if len(parts) < n + 11:
                        raise ValueError("too few fields")
                    vals = np.array(parts[2 : n + 8], dtype=float)
                    ts = float(parts[n + 8])
                except (ValueError, IndexError) as exc:
                    raise RegistrationError(f"{path}:{lineno}: malformed FLASER line ({exc})") from None
                inc = fov / n
                scans.append(
                    LaserScan(
                        ranges=vals[:n],
                        angle_min=-fov / 2.0,
                        angle_increment=inc,
                        laser_pose=vals[n : n + 3],
                        odom_pose=vals[n + 3 : n + 6],
                        timestamp=ts,
                        index=len(scans),
                    )
                )
    except (OSError, EOFError, UnicodeDecodeError) as exc:
        raise RegistrationError(f"{path}: cannot read ({exc})") from None
    if not scans:
        raise RegistrationError(f"{path}: no FLASER scans found")
    return scans


def scan_to_cloud(scan: LaserScan, max_range: float = 50.0, min_range: float = 0.01) -> Cloud:
    """Points of a scan in its sensor frame, as an ordered ``Cloud``.

    Beams with range ``>= max_range`` (no return) or ``< min_range`` are left out; the others
    keep their beam number so projective matching and scan normals know the order.
    """
    r = scan.ranges
    beams = np.flatnonzero((r < max_range) & (r >= min_range) & np.isfinite(r))
    ang = scan.angle_min + beams * scan.angle_increment
    pts = np.column_stack([r[beams] * np.cos(ang), r[beams] * np.sin(ang)])
    return Cloud(
        pts,
        ordered=True,
        beam_index=beams,
        angle_min=scan.angle_min,
        angle_increment=scan.angle_increment,
    )


def read_relations(path: str | Path) -> list[Relation]:
    """Read a relations file; each line ``t1 t2 dx dy dz droll dpitch dyaw`` (planar part used)."""
    p = Path(path)
    if not p.is_file():
        raise RegistrationError(f"{path}: no such file")
    out = []
    for lineno, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            v = [float(x) for x in line.split()]
            if len(v) != 8:
                raise ValueError(f"{len(v)} fields, expected 8")
        except ValueError as exc:
            raise RegistrationError(f"{path}:{lineno}: malformed relation ({exc})") from None
        out.append(Relation(v[0], v[1], lie.from_xytheta(v[2], v[3], v[7])))
    if not out:
        raise RegistrationError(f"{path}: no relations found")
    return out
