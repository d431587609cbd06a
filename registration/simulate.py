"""Simulated sensor data with exact ground truth, for tests and benchmarks.

``simulate_lidar_scan`` ray-casts a spinning multi-beam LiDAR (HDL-64-like by default: 64 beams
from -24.8 to +2 deg, 1800 azimuth steps) against an analytic street scene: a ground plane, box
buildings along both sides, parked "cars" (boxes) and poles (vertical cylinders). Intersections
are computed in closed form for all rays at once (slab method for boxes).
"""

from __future__ import annotations

import numpy as np

from . import lie

__all__ = ["degenerate_offset", "degenerate_scene", "lidar_pair", "street_scene", "simulate_lidar_scan"]


def street_scene(seed: int = 0, length: float = 120.0) -> dict:
    """A random street: boxes ``(B, 2, 3)`` as (min corner, max corner) and poles ``(P, 3)`` (x, y, radius)."""
    rng = np.random.default_rng(seed)
    boxes = []
    x = -length / 2
    while x < length / 2:  # building blocks on both sides, with gaps
        w = rng.uniform(8, 20)
        for side in (-1, 1):
            y0 = side * rng.uniform(9, 12)
            depth = rng.uniform(6, 12)
            ylo, yhi = sorted((y0, y0 + side * depth))
            boxes.append([[x, ylo, 0.0], [x + w, yhi, rng.uniform(6, 20)]])
        x += w + rng.uniform(2, 6)
    for _ in range(14):  # cars
        cx, side = rng.uniform(-length / 2, length / 2), rng.choice([-1, 1])
        cy = side * rng.uniform(4.0, 6.0)
        yaw_long = rng.uniform(3.8, 4.8)
        boxes.append([[cx, cy - 0.9, 0.0], [cx + yaw_long, cy + 0.9, rng.uniform(1.4, 1.8)]])
    poles = np.column_stack([rng.uniform(-length / 2, length / 2, 20), rng.choice([-7.5, 7.5], 20),
                             np.full(20, 0.15)])
    return {"boxes": np.array(boxes), "poles": poles}


def simulate_lidar_scan(
    T_world_sensor: np.ndarray,
    scene: dict | None = None,
    beams: int = 64,
    cols: int = 1800,
    elevation_deg: tuple[float, float] = (-24.8, 2.0),
    sensor_height: float = 1.8,
    max_range: float = 100.0,
    noise: float = 0.01,
    seed: int = 0,
) -> np.ndarray:
    """Points of one simulated scan, in the sensor frame.

    Parameters
    ----------
    T_world_sensor : (4, 4) array
        Sensor pose on the street (the sensor is additionally raised by ``sensor_height``).
    scene : dict, optional
        From ``street_scene`` (default: ``street_scene(0)``).
    beams, cols : int
        Elevation beams and azimuth steps per revolution (``beams * cols`` rays).
    noise : float
        Gaussian range noise (m).

    Returns
    -------
    (N, 3) array
        Returns of the rays that hit something within ``max_range`` (no-returns are left out).
    """
    scene = street_scene(0) if scene is None else scene
    rng = np.random.default_rng(seed)
    el = np.radians(np.linspace(elevation_deg[0], elevation_deg[1], beams))
    az = np.linspace(-np.pi, np.pi, cols, endpoint=False)
    E, A = np.meshgrid(el, az, indexing="ij")
    d_s = np.column_stack([(np.cos(E) * np.cos(A)).ravel(), (np.cos(E) * np.sin(A)).ravel(), np.sin(E).ravel()])
    T = T_world_sensor.copy()
    T[2, 3] += sensor_height
    o = T[:3, 3]
    d = d_s @ T[:3, :3].T  # ray directions in the world
    t = np.full(d.shape[0], np.inf)
    # ground plane z = 0
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = -o[2] / d[:, 2]
    t = np.where((tg > 0) & np.isfinite(tg), np.minimum(t, tg), t)
    # boxes, slab method, all rays x all boxes
    lo, hi = scene["boxes"][:, 0], scene["boxes"][:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (lo[None, :, :] - o) * inv[:, None, :]
        t2 = (hi[None, :, :] - o) * inv[:, None, :]
    tmin = np.nanmax(np.minimum(t1, t2), axis=2)
    tmax = np.nanmin(np.maximum(t1, t2), axis=2)
    hit = (tmax >= np.maximum(tmin, 0.0)) & (tmin > 0)
    tb = np.where(hit, tmin, np.inf).min(axis=1)
    t = np.minimum(t, tb)
    # vertical poles (infinite cylinders, height 6 m)
    for px, py, rad in scene["poles"]:
        ox, oy = o[0] - px, o[1] - py
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = 2 * (ox * d[:, 0] + oy * d[:, 1])
        c = ox * ox + oy * oy - rad * rad
        disc = b * b - 4 * a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            tc = (-b - np.sqrt(disc)) / (2 * a)
        z = o[2] + tc * d[:, 2]
        ok = (disc >= 0) & (tc > 0) & (z >= 0) & (z <= 6.0)
        t = np.where(ok, np.minimum(t, tc), t)
    ok = t < max_range
    r = t[ok] + rng.normal(0.0, noise, int(ok.sum()))
    return d_s[ok] * r[:, None]


def lidar_pair(seed: int = 0, motion=(1.0, 0.2, 0.0, 0.0, 0.0, np.radians(2.0)), **kw):
    """Two simulated scans and the exact ``T_target_source`` (source scanned after moving by ``motion``)."""
    scene = street_scene(seed)
    T_w_t = np.eye(4)
    T_w_s = lie.exp(np.asarray(motion, float))
    tgt = simulate_lidar_scan(T_w_t, scene, seed=seed + 1, **kw)
    src = simulate_lidar_scan(T_w_s, scene, seed=seed + 2, **kw)
    # both sensor frames are raised by the sensor height: the relative pose is between those
    h = kw.get("sensor_height", 1.8)
    T_t = T_w_t.copy()
    T_t[2, 3] += h
    T_s = T_w_s.copy()
    T_s[2, 3] += h
    return src, tgt, lie.inverse(T_t) @ T_s


def degenerate_scene(kind: str, seed: int = 0, n: int = 800, noise: float = 0.005,
                     motion=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two independent noisy samplings of a scene that does not constrain every direction.

    Parameters
    ----------
    kind : {"corridor", "tunnel", "floor"}
        ``corridor``: 2D, two parallel walls 3 m apart, 40 m long, no end walls (degenerate along x).
        ``tunnel``: 3D, a 4 m x 3 m box section 60 m long, open ends (degenerate along x only: the
        rectangular section fixes the roll). ``floor``: 3D, a flat 30 m x 30 m floor (degenerate in
        x, y and yaw).
    seed : int
        Random seed of both samplings and their noise.
    n : int
        Points per cloud.
    noise : float
        Gaussian noise (m) on every coordinate.
    motion : sequence, optional
        Twist ``(v, omega)`` of the true ``T_target_source``; a small default motion otherwise.

    Returns
    -------
    source, target : (n, d) arrays
    T_target_source : (d+1, d+1) array
        The exact transform mapping source points into the target frame.
    """
    rng = np.random.default_rng(seed)
    if kind == "corridor":
        motion = (0.4, 0.1, np.radians(1.0)) if motion is None else motion

        def sample() -> np.ndarray:
            x = rng.uniform(-20.0, 20.0, n)
            y = np.where(rng.random(n) < 0.5, -1.5, 1.5)
            return np.column_stack([x, y])
    elif kind == "tunnel":
        motion = (0.5, 0.1, -0.05, np.radians(0.5), np.radians(-0.3), np.radians(1.0)) if motion is None else motion

        def sample() -> np.ndarray:
            x = rng.uniform(-30.0, 30.0, n)
            face = rng.integers(0, 4, n)  # floor, ceiling, left wall, right wall
            u = rng.uniform(-1.0, 1.0, n)
            y = np.where(face < 2, 2.0 * u, np.where(face == 2, -2.0, 2.0))
            z = np.where(face == 0, -1.5, np.where(face == 1, 1.5, 1.5 * u))
            return np.column_stack([x, y, z])
    elif kind == "floor":
        motion = (0.3, -0.2, 0.05, np.radians(0.8), np.radians(-0.5), np.radians(2.0)) if motion is None else motion

        def sample() -> np.ndarray:
            return np.column_stack([rng.uniform(-15.0, 15.0, n), rng.uniform(-15.0, 15.0, n), np.zeros(n)])
    else:
        raise ValueError(f"unknown degenerate scene {kind!r}: corridor, tunnel or floor")
    T = lie.exp(np.asarray(motion, float))
    tgt = sample()
    src_world = sample()
    d = tgt.shape[1]
    # source points in the source frame: x_src = T^-1 x_tgt
    Ti = lie.inverse(T)
    src = src_world @ Ti[:d, :d].T + Ti[:d, d]
    return (src + rng.normal(0.0, noise, src.shape), tgt + rng.normal(0.0, noise, tgt.shape), T)


def degenerate_offset(kind: str) -> np.ndarray:
    """An initial guess's error for ``degenerate_scene(kind)``, wrong only along its degenerate directions.

    A left factor in the target frame (``init = degenerate_offset(kind) @ T_target_source``):
    0.3 m along the corridor or the tunnel; 0.3 m, -0.2 m and 3 deg of yaw in the floor's plane.
    """
    d = 2 if kind == "corridor" else 3
    P = np.eye(d + 1)
    P[0, d] = 0.3
    if kind == "floor":
        P[1, d] = -0.2
        P[:3, :3] = lie.exp(np.r_[0.0, 0.0, 0.0, 0.0, 0.0, np.radians(3.0)])[:3, :3]
    return P
