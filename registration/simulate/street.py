"""A street scene and a spinning multi-beam LiDAR, with exact ground truth.

``simulate_lidar_scan`` ray-casts a spinning multi-beam LiDAR (HDL-64-like by default: 64 beams
from -24.8 to +2 deg, 1800 azimuth steps) against an analytic street scene: a ground plane, box
buildings along both sides, parked "cars" (boxes) and poles (vertical cylinders). Intersections
are computed in closed form for all rays at once (slab method for boxes).
"""

from __future__ import annotations

import numpy as np

from .. import lie

__all__ = ["lidar_pair", "simulate_lidar_scan", "street_scene"]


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
