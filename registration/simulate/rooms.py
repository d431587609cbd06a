"""Room-scale RGB-D-like data: depth frames and fused fragments in simulated furnished rooms.

``room_scene`` builds a box room (its inside: floor, ceiling, walls) with furniture made of
analytic primitives; ``depth_frame`` ray-casts a Kinect-like depth camera (``raycast.cast``) with
the axial noise model of Nguyen, Izadi & Lovell ("Modeling Kinect sensor noise for improved 3D
reconstruction and tracking", 3DIMPVT 2012); ``room_fragment`` fuses the frames of a short camera
path into its first frame on a voxel grid, like the fragments of 3DMatch (Zeng et al., "3DMatch:
learning local geometric descriptors from RGB-D reconstructions", CVPR 2017); ``room_pair`` draws
two camera poses until the pair's overlap falls in a range.

Frames
------
world
    The room's frame (m): origin at the centre of the floor, x along the room's length, y along
    its width, z up.
camera
    The ROBOTICS convention, not the optical one: x forward (the optical axis), y left, z up.
    ``T_world_camera`` maps camera-frame points into the world; the depth of a point is its x.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .. import lie
from .raycast import Scene, box, cast, cylinder, ellipsoid, overlap_ratio, rotation, shell

__all__ = ["RoomPair", "camera_clearance", "depth_frame", "draw_room_pair", "fragment_path", "kinect_sigma",
           "room_fragment", "room_pair", "room_scene"]

_WALL_GAP = 0.02  # furniture against a wall stands this far from it (m)
_OVERLAP_RADIUS = 0.02  # a source point is in the overlap with a target point within this (m)
_FRAGMENT_KEYS = ("n_frames", "path_length", "turn_deg", "voxel")
_TAG_PAIRS, _TAG_FRAGMENT = 0x50414952, 0x46524147  # keep the draws' and the noise's streams apart from the room's


# ----------------------------------------------------------------------------- the room
class _Floor:
    """Footprints (circles in the floor plane) of the furniture placed so far, to keep pieces apart."""

    def __init__(self, half: np.ndarray) -> None:
        self.half = half  # the room's half length and width (m)
        self.circles: list[tuple[float, float, float]] = []

    def free(self, xy: np.ndarray, radius: float, gap: float = 0.1) -> bool:
        return all(np.hypot(xy[0] - x, xy[1] - y) >= radius + r + gap for x, y, r in self.circles)

    def place(self, rng: np.random.Generator, footprint: np.ndarray, against_wall: bool,
              tries: int = 60) -> tuple[np.ndarray, float] | None:
        """A free position and yaw for a rectangular ``footprint`` (m): free standing (any yaw, 0.2 m
        from the walls), or against a random wall (``footprint`` = (along the wall, across it); the
        piece's local +x faces into the room, its yaw within 3 deg of the wall's), 2 cm from it."""
        radius = float(np.hypot(*footprint)) / 2.0
        for _ in range(tries):
            if against_wall:
                wall, skew = int(rng.integers(4)), np.radians(rng.uniform(-3.0, 3.0))  # walls +x, +y, -x, -y
                yaw = wall * np.pi / 2.0 + np.pi + skew  # facing into the room
                normal = np.array([np.cos(wall * np.pi / 2.0), np.sin(wall * np.pi / 2.0)])
                along = np.array([-normal[1], normal[0]])
                # half extents of the skewed footprint along the wall and across it
                c, s = abs(np.cos(skew)), abs(np.sin(skew))
                ext_along = (footprint[0] * c + footprint[1] * s) / 2
                ext_across = (footprint[1] * c + footprint[0] * s) / 2
                reach = float(np.abs(along) @ self.half) - ext_along - 0.05
                if reach <= 0:
                    continue
                dist = float(np.abs(normal) @ self.half) - ext_across - _WALL_GAP
                xy = normal * dist + along * rng.uniform(-reach, reach)
            else:
                yaw = rng.uniform(-np.pi, np.pi)
                lim = self.half - radius - 0.2
                if np.any(lim <= 0):
                    return None
                xy = rng.uniform(-lim, lim)
            if self.free(xy, radius):
                self.circles.append((float(xy[0]), float(xy[1]), radius))
                return xy, float(yaw)
        return None


def _at(xy: np.ndarray, yaw: float, local: Sequence[float] | np.ndarray, z: float) -> np.ndarray:
    """World point of ``local`` (x, y in a piece's own frame) at height ``z``."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([xy[0] + c * local[0] - s * local[1], xy[1] + s * local[0] + c * local[1], z])


def _table(rng: np.random.Generator, xy: np.ndarray, yaw: float, size: np.ndarray) -> list[Scene]:
    """A top on four square legs, with a ball (a vase) on it half of the time."""
    height, top, leg = rng.uniform(0.70, 0.78), rng.uniform(0.03, 0.05), rng.uniform(0.04, 0.07)
    R = rotation(yaw)
    parts = [box(_at(xy, yaw, [0, 0], height - top / 2), [size[0], size[1], top], R)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            corner = [sx * (size[0] / 2 - 0.05 - leg / 2), sy * (size[1] / 2 - 0.05 - leg / 2)]
            parts.append(box(_at(xy, yaw, corner, (height - top) / 2), [leg, leg, height - top], R))
    if rng.random() < 0.5:
        r = rng.uniform(0.06, 0.12)
        spot = rng.uniform(-0.3, 0.3, 2) * size
        parts.append(ellipsoid(_at(xy, yaw, spot, height + r * 0.9), [r, r, 0.9 * r], R))
    return parts


def _chair(rng: np.random.Generator, xy: np.ndarray, yaw: float, size: np.ndarray) -> list[Scene]:
    """A seat on four legs and a back on one side."""
    seat_h, t = rng.uniform(0.42, 0.48), 0.05
    R = rotation(yaw)
    parts = [box(_at(xy, yaw, [0, 0], seat_h - t / 2), [size[0], size[1], t], R),
             box(_at(xy, yaw, [-size[0] / 2 + 0.02, 0], seat_h + 0.22), [0.04, size[1], 0.44], R)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(box(_at(xy, yaw, [sx * (size[0] / 2 - 0.03), sy * (size[1] / 2 - 0.03)], (seat_h - t) / 2),
                             [0.035, 0.035, seat_h - t], R))
    return parts


def _storage(rng: np.random.Generator, xy: np.ndarray, yaw: float, size: np.ndarray) -> list[Scene]:
    """A closed cabinet (one box) or an open shelf (sides, back and 3-5 boards), its back to a wall."""
    height = rng.uniform(0.8, 2.2)
    R = rotation(yaw)
    depth, width = size
    if rng.random() < 0.5:
        return [box(_at(xy, yaw, [0, 0], height / 2), [depth, width, height], R)]
    t = 0.025
    parts = [box(_at(xy, yaw, [-depth / 2 + t / 2, 0], height / 2), [t, width, height], R)]  # back
    for side in (-1, 1):
        parts.append(box(_at(xy, yaw, [0, side * (width / 2 - t / 2)], height / 2), [depth, t, height], R))
    for z in np.linspace(0.05, height - t / 2, int(rng.integers(3, 6))):
        parts.append(box(_at(xy, yaw, [0, 0], z), [depth, width - 2 * t, t], R))
    return parts


def _sofa(rng: np.random.Generator, xy: np.ndarray, yaw: float, size: np.ndarray) -> list[Scene]:
    """A seat, a back and two arms, its back to a wall."""
    R = rotation(yaw)
    depth, width = size
    seat_h, arm = rng.uniform(0.40, 0.48), 0.18
    parts = [box(_at(xy, yaw, [0.05, 0], seat_h / 2), [depth - 0.1, width - 2 * arm, seat_h], R),
             box(_at(xy, yaw, [-depth / 2 + 0.1, 0], 0.42), [0.2, width, 0.84], R)]
    for side in (-1, 1):
        parts.append(box(_at(xy, yaw, [0, side * (width / 2 - arm / 2)], 0.3), [depth, arm, 0.6], R))
    return parts


def _bed(rng: np.random.Generator, xy: np.ndarray, yaw: float, size: np.ndarray) -> list[Scene]:
    """A base, a headboard against the wall and a pillow."""
    R = rotation(yaw)
    depth, width = size
    base_h = rng.uniform(0.45, 0.55)
    parts = [box(_at(xy, yaw, [0, 0], base_h / 2), [depth, width, base_h], R),
             box(_at(xy, yaw, [-depth / 2 + 0.04, 0], 0.5), [0.08, width, 1.0], R),
             ellipsoid(_at(xy, yaw, [-depth / 2 + 0.3, rng.uniform(-0.2, 0.2) * width], base_h + 0.06),
                       [0.18, 0.3, 0.07], R)]
    return parts


def _round(rng: np.random.Generator, xy: np.ndarray) -> list[Scene]:
    """A bin (an upright cylinder) or a floor lamp (base, pole and shade)."""
    if rng.random() < 0.5:
        return [cylinder([xy[0], xy[1], 0.0], [xy[0], xy[1], rng.uniform(0.3, 0.5)], rng.uniform(0.12, 0.2))]
    h = rng.uniform(1.4, 1.7)
    shade_r, shade_h = rng.uniform(0.15, 0.22), rng.uniform(0.2, 0.3)
    return [cylinder([xy[0], xy[1], 0.0], [xy[0], xy[1], 0.03], 0.15),
            cylinder([xy[0], xy[1], 0.0], [xy[0], xy[1], h], 0.015),
            cylinder([xy[0], xy[1], h], [xy[0], xy[1], h + shade_h], shade_r)]


_TAG_CLUTTER = 0x434C5554  # the clutter's own stream: the furniture does not move with it


def _wall_items(rng: np.random.Generator, size: np.ndarray) -> list[Scene]:
    """What hangs on or stands out of the walls: on each wall one or two picture frames (2-4 cm
    thick, 1.1-1.9 m up), and on one wall a door frame (two jambs and a lintel standing 4 cm out)
    and a radiator (12 cm deep, 15 cm above the floor)."""
    half = size[:2] / 2
    parts: list[Scene] = []
    walls = [(np.array([np.cos(w * np.pi / 2), np.sin(w * np.pi / 2)]), w) for w in range(4)]
    for normal, w in walls:
        along = np.array([-normal[1], normal[0]])
        length = float(np.abs(along) @ half) * 2
        dist = float(np.abs(normal) @ half)
        R = rotation(w * np.pi / 2)
        for _ in range(int(rng.integers(1, 3))):
            wdt, hgt, thick = rng.uniform(0.3, 1.0), rng.uniform(0.3, 0.8), rng.uniform(0.02, 0.04)
            u = rng.uniform(-length / 2 + wdt, length / 2 - wdt)
            c = normal * (dist - thick / 2) + along * u
            parts.append(box([c[0], c[1], rng.uniform(1.1, 1.9)], [thick, wdt, hgt], R))
    normal, w = walls[int(rng.integers(4))]
    along = np.array([-normal[1], normal[0]])
    length = float(np.abs(along) @ half) * 2
    dist = float(np.abs(normal) @ half)
    R = rotation(w * np.pi / 2)
    u = rng.uniform(-length / 2 + 0.6, length / 2 - 0.6)
    for side in (-1, 1):  # the jambs of a 0.9 m door, 2.1 m high
        c = normal * (dist - 0.02) + along * (u + side * 0.48)
        parts.append(box([c[0], c[1], 1.05], [0.04, 0.08, 2.1], R))
    c = normal * (dist - 0.02) + along * u
    parts.append(box([c[0], c[1], 2.14], [0.04, 1.04, 0.08], R))
    normal, w = walls[(w + int(rng.integers(1, 4))) % 4]
    along = np.array([-normal[1], normal[0]])
    length = float(np.abs(along) @ half) * 2
    dist = float(np.abs(normal) @ half)
    wdt = rng.uniform(0.6, 1.2)
    u = rng.uniform(-length / 2 + wdt, length / 2 - wdt)
    c = normal * (dist - 0.08) + along * u
    parts.append(box([c[0], c[1], 0.4], [0.12, wdt, 0.5], rotation(w * np.pi / 2)))
    return parts


def _small_objects(rng: np.random.Generator, size: np.ndarray) -> list[Scene]:
    """6-14 boxes, cylinders and balls of 5-35 cm at random places on the floor (where one meets a
    piece of furniture it stands out of it)."""
    half = size[:2] / 2
    parts: list[Scene] = []
    for _ in range(int(rng.integers(6, 15))):
        xy = rng.uniform(-half + 0.3, half - 0.3)
        kind, a = rng.random(), rng.uniform(0.05, 0.35)
        if kind < 0.5:
            dims = np.array([a, rng.uniform(0.05, 0.35), rng.uniform(0.05, 0.35)])
            parts.append(box([xy[0], xy[1], dims[2] / 2], dims, rotation(rng.uniform(-np.pi, np.pi))))
        elif kind < 0.8:
            parts.append(cylinder([xy[0], xy[1], 0.0], [xy[0], xy[1], rng.uniform(0.1, 0.5)], a / 2))
        else:
            parts.append(ellipsoid([xy[0], xy[1], a / 2], [a / 2, a / 2, a / 2]))
    return parts


def room_scene(seed: int = 0, clutter: bool = True) -> Scene:
    """A random furnished room: its shell and the furniture as analytic primitives.

    The room is 4-7 m long (x), 3-6 m wide (y) and 2.4-3.0 m high, seen from inside. It holds 1-2
    tables (a top on four legs, sometimes a ball on it), 1-3 cabinets or open shelves and a sofa
    or a bed against the walls, 1-2 bins or floor lamps (cylinders), and 1-4 chairs, placed in
    that order, each at a random free position and yaw (pieces that do not fit are left out; a
    bin or lamp then tries a wall). Random placement leaves no exact symmetry. With ``clutter``
    (the default) the walls get picture frames, a door frame and a radiator, and the floor 6-14
    small boxes, cylinders and balls: a bare box room is mostly floor and walls, along which ICP
    slides (measured: from the truth, 4 of 16 bare pairs ended 10-140 cm away with 10-100 cm
    gates), where real rooms have that clutter.

    Parameters
    ----------
    seed : int
        Random seed: the room is a function of it alone.
    clutter : bool
        Wall items and small objects (drawn from their own stream: the furniture is the same either way).

    Returns
    -------
    Scene
        In the world frame (module docstring: origin at the floor's centre, z up; m).
    """
    rng = np.random.default_rng(seed)
    size = np.array([rng.uniform(4.0, 7.0), rng.uniform(3.0, 6.0), rng.uniform(2.4, 3.0)])
    parts = [shell([0.0, 0.0, size[2] / 2], size)]
    floor = _Floor(size[:2] / 2)
    # a wall piece's footprint is (depth, width): depth along its facing direction (local x)
    pieces = [("sofa", np.array([rng.uniform(0.85, 1.0), rng.uniform(1.4, 2.2)]), True) if rng.random() < 0.5
              else ("bed", np.array([rng.uniform(1.9, 2.1), rng.uniform(1.0, 1.8)]), True)]
    pieces += [("storage", np.array([rng.uniform(0.6, 1.6), rng.uniform(0.3, 0.6)])[::-1], True)
               for _ in range(int(rng.integers(1, 4)))]
    pieces += [("table", np.array([rng.uniform(0.8, 1.6), rng.uniform(0.6, 1.0)]), False)
               for _ in range(int(rng.integers(1, 3)))]
    pieces += [("round", np.full(2, 0.44), False) for _ in range(int(rng.integers(1, 3)))]
    pieces += [("chair", np.full(2, rng.uniform(0.4, 0.5)), False) for _ in range(int(rng.integers(1, 5)))]
    build = {"sofa": _sofa, "bed": _bed, "storage": _storage, "table": _table, "chair": _chair}
    for kind, footprint, wall in pieces:
        spot = floor.place(rng, footprint[::-1] if wall else footprint, wall)
        if spot is None and kind == "round":  # a bin or a lamp fits by a wall where the middle is full
            spot = floor.place(rng, footprint, True)
        if spot is None:
            continue
        xy, yaw = spot
        parts += _round(rng, xy) if kind == "round" else build[kind](rng, xy, yaw, footprint)
    if clutter:
        extra = np.random.default_rng([seed, _TAG_CLUTTER])
        parts += _wall_items(extra, size) + _small_objects(extra, size)
    return Scene.union(parts)


# ----------------------------------------------------------------------------- the depth camera
def kinect_sigma(z: np.ndarray) -> np.ndarray:
    """Axial depth noise (m) of a Kinect at depth ``z`` (m): ``0.0012 + 0.0019 (z - 0.4)^2``
    (Nguyen, Izadi & Lovell, 3DIMPVT 2012, for surfaces within 60 deg of facing the camera)."""
    return 0.0012 + 0.0019 * (np.asarray(z, float) - 0.4) ** 2


def _pixel_rays(width: int, height: int, fov_deg: tuple[float, float]) -> np.ndarray:
    """Camera-frame rays ``(1, y, z)`` (x = 1: the depth) through the pixel centres, row by row from
    the top left; the image's right is -y, its down -z."""
    fx = (width / 2.0) / np.tan(np.radians(fov_deg[0]) / 2.0)
    fy = (height / 2.0) / np.tan(np.radians(fov_deg[1]) / 2.0)
    u = (np.arange(width) + 0.5 - width / 2.0) / fx
    v = (np.arange(height) + 0.5 - height / 2.0) / fy
    V, U = np.meshgrid(v, u, indexing="ij")
    return np.column_stack([np.ones(U.size), -U.ravel(), -V.ravel()])


def _frame(scene: Scene, T_world_camera: np.ndarray, width: int, height: int, fov_deg, min_range: float,
           max_range: float, rng: np.random.Generator, noise_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """One depth frame: noisy and noise-free points, camera frame."""
    rays = _pixel_rays(width, height, fov_deg)
    T = np.asarray(T_world_camera, float)
    norm = np.linalg.norm(rays, axis=1)
    t = cast(T[:3, 3], rays @ T[:3, :3].T, scene)
    z = t / norm  # the depth: the distance along the optical axis
    keep = (z >= min_range) & (z <= max_range)
    rays, z = rays[keep], z[keep]
    z_noisy = z + rng.normal(0.0, 1.0, len(z)) * (noise_scale * kinect_sigma(z))
    return rays * z_noisy[:, None], rays * z[:, None]


def depth_frame(scene: Scene, T_world_camera: np.ndarray, width: int = 160, height: int = 120,
                fov_deg: tuple[float, float] = (58.0, 45.0), min_range: float = 0.4, max_range: float = 4.5,
                seed: int = 0, noise_scale: float = 1.0) -> np.ndarray:
    """One depth frame of a Kinect-like camera, as points in the camera frame.

    A pinhole camera of ``width x height`` pixels and field of view ``fov_deg`` (horizontal,
    vertical; degrees), one ray through each pixel centre. The depth ``z`` (along the optical axis)
    gets Gaussian noise of ``kinect_sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2`` m (Nguyen, Izadi & Lovell,
    3DIMPVT 2012) along the pixel's ray. Pixels whose true depth is outside ``[min_range,
    max_range]`` are dropped, like the sensor's invalid (zero) depths.

    Parameters
    ----------
    scene : Scene
        The room, in the world frame (``room_scene``).
    T_world_camera : (4, 4) array
        The camera's pose in the world (camera frame: x forward, y left, z up).
    width, height : int
        Pixels.
    fov_deg : (float, float)
        Horizontal and vertical fields of view (degrees; Kinect v1: 58 x 45).
    min_range, max_range : float
        Valid depths (m).
    seed : int
        Seed of the noise.
    noise_scale : float
        Factor on the noise's standard deviation (0: noise-free; the same draws either way).

    Returns
    -------
    (N, 3) array
        Points in the camera frame (m; ROBOTICS convention x forward, y left, z up: every x > 0),
        row by row from the image's top left.
    """
    noisy, _ = _frame(scene, T_world_camera, width, height, fov_deg, min_range, max_range,
                      np.random.default_rng(seed), noise_scale)
    return noisy


def fragment_path(T_world_first: np.ndarray, n_frames: int = 10, path_length: float = 0.3, turn_deg: float = 15.0,
                  seed: int = 0) -> list[np.ndarray]:
    """The camera poses ``T_world_camera`` of a fragment: a smooth screw motion from ``T_world_first``.

    ``T_world_k = T_world_first @ exp(s_k xi)``, ``s_k = k / (n_frames - 1)``, with the twist ``xi``
    moving the camera by ``path_length`` m (constant speed) in a random, mostly horizontal direction
    of its own frame while it turns by ``turn_deg`` degrees about its z (left or right) and up to
    5 degrees about its y.

    Parameters
    ----------
    T_world_first : (4, 4) array
        The first camera's pose (camera frame: x forward, y left, z up).
    n_frames : int
        Poses along the path (the first is ``T_world_first``).
    path_length : float
        Distance the camera travels (m).
    turn_deg : float
        Rotation about the camera's z over the path (degrees).
    seed : int
        Seed of the direction, the side of the turn and the tilt.

    Returns
    -------
    list of (4, 4) arrays
        ``T_world_camera`` of each frame.
    """
    rng = np.random.default_rng(seed)
    a = rng.uniform(-np.pi, np.pi)
    v = np.array([np.cos(a), np.sin(a), rng.uniform(-0.2, 0.2)])
    v *= path_length / np.linalg.norm(v)
    w = np.radians([0.0, rng.uniform(-5.0, 5.0), rng.choice([-1.0, 1.0]) * turn_deg])
    xi = np.concatenate([v, w])
    return [np.asarray(T_world_first, float) @ lie.exp(s * xi) for s in np.linspace(0.0, 1.0, n_frames)]


def _voxel_mean(points: np.ndarray, voxel: float, *also: np.ndarray) -> list[np.ndarray]:
    """Mean of ``points`` in each ``voxel``-sized cube (in the order of the cubes' integer keys), and
    the means of the arrays ``also`` row-aligned with them over the same groups."""
    keys = np.floor(points / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    linear = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, inverse, counts = np.unique(linear, return_inverse=True, return_counts=True)
    out = []
    for a in (points, *also):
        sums = np.zeros((len(counts), 3))
        np.add.at(sums, inverse, a)
        out.append(sums / counts[:, None])
    return out


def _fragment(scene: Scene, T_world_first: np.ndarray, n_frames: int, path_length: float, turn_deg: float,
              voxel: float, seed: int, **frame_kw) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """A fused fragment: noisy and noise-free points in the first camera's frame (the same voxels:
    row-aligned; the voxels are those of the noisy points), and the path."""
    kw = {"width": 160, "height": 120, "fov_deg": (58.0, 45.0), "min_range": 0.4, "max_range": 4.5, **frame_kw}
    path = fragment_path(T_world_first, n_frames, path_length, turn_deg, seed)
    T_first_world = lie.inverse(path[0])
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, _TAG_FRAGMENT])
    noisy, clean = [], []
    for T in path:
        n, c = _frame(scene, T, rng=rng, **kw)
        T_first_k = T_first_world @ T
        noisy.append(n @ T_first_k[:3, :3].T + T_first_k[:3, 3])
        clean.append(c @ T_first_k[:3, :3].T + T_first_k[:3, 3])
    fused, fused_clean = _voxel_mean(np.concatenate(noisy), voxel, np.concatenate(clean))
    return fused, fused_clean, path


def room_fragment(scene: Scene, T_world_first: np.ndarray, n_frames: int = 10, path_length: float = 0.3,
                  turn_deg: float = 15.0, voxel: float = 0.01, seed: int = 0, **frame_kw) -> np.ndarray:
    """Depth frames along a short smooth camera path, fused into the first camera's frame.

    Like a 3DMatch fragment (Zeng et al., CVPR 2017: 50 frames fused with TSDF): the frames of
    ``fragment_path`` (``depth_frame``, each with its own noise) are mapped into the first
    camera's frame with their exact poses, and averaged per ``voxel`` cube, which gives a uniform
    density like a TSDF's surface and averages the noise where frames overlap.

    Parameters
    ----------
    scene : Scene
        The room (world frame).
    T_world_first : (4, 4) array
        Pose of the path's first camera (camera frame: x forward, y left, z up).
    n_frames : int
        Frames along the path.
    path_length : float
        Distance the camera travels (m).
    turn_deg : float
        Rotation of the camera over the path, about its z (degrees).
    voxel : float
        Edge of the fusion's voxels (m).
    seed : int
        Seed of the path's direction and of the frames' noise.
    **frame_kw
        ``width``, ``height``, ``fov_deg``, ``min_range``, ``max_range``, ``noise_scale`` of ``depth_frame``.

    Returns
    -------
    (N, 3) array
        Voxel centroids in the first camera's frame (m; x forward, y left, z up).
    """
    noisy, _, _ = _fragment(scene, T_world_first, n_frames, path_length, turn_deg, voxel, seed, **frame_kw)
    return noisy


# ----------------------------------------------------------------------------- pairs
def camera_clearance(scene: Scene, xy: np.ndarray) -> float:
    """Horizontal distance (m) from the floor point ``xy`` to the nearest wall or piece of furniture
    (the axis-aligned bounds of every solid primitive); negative inside them or outside the room."""
    xy = np.asarray(xy, float)[:2]
    lo, hi = scene.solid_bounds()
    outside = np.maximum(np.maximum(lo[:, :2] - xy, xy - hi[:, :2]), 0.0)
    inside = np.minimum(xy - lo[:, :2], hi[:, :2] - xy).min(axis=1, initial=np.inf)
    to_solid = np.where(np.any(outside > 0, axis=1), np.linalg.norm(outside, axis=1), -inside)
    walls = np.inf
    for c, h, R in zip(scene.shell_centre, scene.shell_half, scene.shell_rot, strict=True):
        local = R.T @ (np.r_[xy, c[2]] - c)
        walls = min(walls, float(np.min(h[:2] - np.abs(local[:2]))))
    return float(min(walls, to_solid.min(initial=np.inf)))


def _pose(xy: np.ndarray, z: float, yaw: float, pitch_down: float, roll: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation(yaw, pitch_down, roll)  # a positive pitch about y turns x (forward) down
    T[:3, 3] = [xy[0], xy[1], z]
    return T


def _free_camera(rng: np.random.Generator, scene: Scene, clearance: float, near: tuple | None = None,
                 tries: int = 200) -> tuple[np.ndarray, float] | None:
    """A camera pose and its yaw ``clearance`` m from walls and furniture: anywhere at 1.0-1.8 m,
    any yaw (``near`` None), or 0.3-1.5 m from ``near = (T, yaw)``, its height within 0.2 m and
    its yaw 10-60 deg off; pitched down by 5-20 deg, rolled within 2 deg. None when none is found."""
    half = scene.shell_half[0, :2]
    for _ in range(tries):
        if near is None:
            xy, z, yaw = rng.uniform(-half, half), rng.uniform(1.0, 1.8), rng.uniform(-np.pi, np.pi)
        else:
            a = rng.uniform(-np.pi, np.pi)
            xy = near[0][:2, 3] + rng.uniform(0.3, 1.5) * np.array([np.cos(a), np.sin(a)])
            z = float(np.clip(near[0][2, 3] + rng.uniform(-0.2, 0.2), 1.0, 1.8))
            yaw = near[1] + rng.choice([-1.0, 1.0]) * np.radians(rng.uniform(10.0, 60.0))
        T = _pose(xy, z, yaw, np.radians(rng.uniform(5.0, 20.0)), np.radians(rng.uniform(-2.0, 2.0)))
        if camera_clearance(scene, xy) >= clearance:
            return T, float(yaw)
    return None


def _sees_enough(scene: Scene, T: np.ndarray, kw: dict, share: float = 0.5) -> bool:
    """Whether at least ``share`` of a coarse 16 x 12 grid of the camera's pixels has a valid depth."""
    rays = _pixel_rays(16, 12, kw.get("fov_deg", (58.0, 45.0)))
    z = cast(T[:3, 3], rays @ T[:3, :3].T, scene) / np.linalg.norm(rays, axis=1)
    return bool(np.mean((z >= kw.get("min_range", 0.4)) & (z <= kw.get("max_range", 4.5))) >= share)


def _draw_cameras(rng: np.random.Generator, scene: Scene, kind: str, clearance: float, kw: dict):
    """``((T_target, seed), (T_source, seed))`` of one draw, each seed that of the camera's noise and
    fragment path: both cameras see valid depths in at least half of their image, every camera of
    a fragment's path keeps the clearance too (up to 20 path seeds tried); None when the draw fails."""
    target = _free_camera(rng, scene, clearance)
    if target is None:
        return None
    source = _free_camera(rng, scene, clearance, near=target)
    if source is None or not all(_sees_enough(scene, T, kw) for T in (target[0], source[0])):
        return None
    path_kw = {k: kw[k] for k in ("n_frames", "path_length", "turn_deg") if k in kw}
    cams = []
    for T, _ in (target, source):
        for seed in (int(v) for v in rng.integers(2**31, size=20 if kind == "fragment" else 1)):
            if kind == "frame" or min(camera_clearance(scene, P[:2, 3])
                                      for P in fragment_path(T, seed=seed, **path_kw)) >= clearance:
                cams.append((T, seed))
                break
        else:
            return None
    return tuple(cams)


def _sensor(scene: Scene, T: np.ndarray, kind: str, seed: int, kw: dict) -> tuple[np.ndarray, np.ndarray]:
    """Noisy and noise-free clouds of one camera: a frame, or a fragment starting there."""
    if kind == "frame":
        frame_kw = {k: v for k, v in kw.items() if k not in _FRAGMENT_KEYS}
        full = {"width": 160, "height": 120, "fov_deg": (58.0, 45.0), "min_range": 0.4, "max_range": 4.5,
                **frame_kw}
        return _frame(scene, T, rng=np.random.default_rng(seed), **full)
    noisy, clean, _ = _fragment(scene, T, seed=seed, **{"n_frames": 10, "path_length": 0.3, "turn_deg": 15.0,
                                                        "voxel": 0.01, **kw})
    return noisy, clean


def _coarse(kw: dict) -> dict:
    """The sensor at a quarter of the resolution (4x the fusion voxel): a cheap estimate of the overlap."""
    return {**kw, "width": max(8, kw.get("width", 160) // 4), "height": max(6, kw.get("height", 120) // 4),
            "voxel": 4.0 * kw.get("voxel", 0.01)}


@dataclass(frozen=True, eq=False)
class RoomPair:
    """A drawn pair of ``draw_room_pair``, with what ``room_pair`` leaves out.

    Attributes
    ----------
    source, target : (N, 3), (M, 3) arrays
        The clouds, each in its camera's frame (a fragment's: its first camera's; m, x forward, y
        left, z up).
    source_clean, target_clean : arrays
        The same without noise (a frame: the same pixels, row-aligned; a fragment: the voxel means
        of the noise-free points over the noisy points' voxels, row-aligned too).
    T_target_source : (4, 4) array
        Exact: ``inv(T_world_target) @ T_world_source``.
    T_world_source, T_world_target : (4, 4) arrays
        The (first) cameras' poses in the room.
    overlap : float
        Share of ``source_clean`` with a ``target_clean`` point within 2 cm, mapped by the truth.
    draws : int
        Camera pairs rendered before this one fitted (1: the first).
    """

    source: np.ndarray
    target: np.ndarray
    source_clean: np.ndarray
    target_clean: np.ndarray
    T_target_source: np.ndarray
    T_world_source: np.ndarray
    T_world_target: np.ndarray
    overlap: float
    draws: int


def _render(scene: Scene, cams, kind: str, kw: dict, radius: float, draws: int = 0) -> RoomPair:
    """The clouds and the overlap (within ``radius`` m) of a drawn camera pair."""
    (T_t, seed_t), (T_s, seed_s) = cams
    tgt, tgt_clean = _sensor(scene, T_t, kind, seed_t, kw)
    src, src_clean = _sensor(scene, T_s, kind, seed_s, kw)
    T = lie.inverse(T_t) @ T_s
    ov = overlap_ratio(src_clean @ T[:3, :3].T + T[:3, 3], tgt_clean, radius)
    return RoomPair(src, tgt, src_clean, tgt_clean, T, T_s, T_t, ov, draws)


def room_pair(seed: int = 0, kind: str = "frame", overlap=(0.3, 0.6),
              **kw) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Two depth frames or fragments of ``room_scene(seed)`` with their exact relative pose and overlap.

    ``draw_room_pair`` (the same arguments), reduced to the clouds, the truth and the overlap.

    Returns
    -------
    source, target : (N, 3), (M, 3) arrays
        In their own camera frames (a fragment's: its first camera's), m, x forward, y left, z up.
    T_target_source : (4, 4) array
        Exact: ``inv(T_world_target) @ T_world_source``.
    overlap : float
        The share of the source's noise-free points that, mapped by the truth, have a noise-free
        target point within 2 cm.
    """
    pair = draw_room_pair(seed, kind, overlap, **kw)
    return pair.source, pair.target, pair.T_target_source, pair.overlap


def draw_room_pair(seed: int = 0, kind: str = "frame", overlap=(0.3, 0.6), index: int = 0, max_draws: int = 100,
                   clearance: float = 0.3, **kw) -> RoomPair:
    """Draw two cameras in ``room_scene(seed)`` until their frames' or fragments' overlap is in a range.

    Camera pairs are drawn from ``(seed, kind, index)`` until the overlap falls in ``overlap``: the
    target camera anywhere in the room at a height of 1.0-1.8 m, any yaw, pitched down by 5-20 deg
    (roll within 2 deg); the source camera 0.3-1.5 m away horizontally (height within 0.2 m), its
    yaw 10-60 deg off, its own pitch. Every camera of the pair (each frame of a fragment's path)
    keeps ``clearance`` m from the walls and the furniture, and both see valid depths in at least
    half of their image. The overlap is the share of the source's noise-free points that, mapped
    by the truth, have a noise-free target point within 2 cm; it is estimated on a
    quarter-resolution render first, and the pair rendered in full only when that estimate is
    within 0.1 of the range.

    Parameters
    ----------
    seed : int
        The room's seed, and of the draws and the noise: the pair is a function of the arguments.
    kind : {"frame", "fragment"}
        Single depth frames (``depth_frame``) or fused fragments (``room_fragment``).
    overlap : (float, float)
        Accepted range of the overlap (fractions).
    index : int
        The pair's number in its room: other indices draw other cameras.
    max_draws : int
        Camera pairs rendered at most (a draw that fails the clearance or the half-image check is
        drawn again, up to ``50 * max_draws`` times in all).
    clearance : float
        Horizontal distance (m) every camera keeps from walls and furniture.
    **kw
        Passed to ``depth_frame`` (``width``, ``height``, ``fov_deg``, ``min_range``, ``max_range``,
        ``noise_scale``) and, for fragments, to ``room_fragment`` (``n_frames``, ``path_length``,
        ``turn_deg``, ``voxel``).

    Returns
    -------
    RoomPair

    Raises
    ------
    ValueError
        An unknown ``kind``, or no pair within ``overlap`` in ``max_draws`` draws.
    """
    if kind not in ("frame", "fragment"):
        raise ValueError(f"kind must be 'frame' or 'fragment', not {kind!r}")
    scene = room_scene(seed)
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, _TAG_PAIRS, 0 if kind == "frame" else 1,
                                 int(index) & 0xFFFFFFFF])
    lo, hi = float(overlap[0]), float(overlap[1])
    drawn = 0
    for _ in range(50 * int(max_draws)):
        cams = None if drawn >= max_draws else _draw_cameras(rng, scene, kind, clearance, kw)
        if cams is None:
            continue
        drawn += 1
        # a quarter-resolution render first (its overlap within ~0.06 of the full one, 3x the radius
        # for its 4x sparser points), the full one only where the pair may fit
        if lo - 0.1 <= _render(scene, cams, kind, _coarse(kw), 3.0 * _OVERLAP_RADIUS).overlap <= hi + 0.1:
            pair = _render(scene, cams, kind, kw, _OVERLAP_RADIUS, drawn)
            if lo <= pair.overlap <= hi:
                return pair
    raise ValueError(f"room {seed}: no {kind} pair with an overlap in [{lo}, {hi}] in {drawn} draws "
                     "(widen the range, or raise max_draws)")
