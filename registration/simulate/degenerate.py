"""Two independent noisy samplings of scenes that leave some directions unconstrained (exact truth).

``degenerate_scene`` samples a 2D corridor, a 3D tunnel or a 3D floor; ``degenerate_offset`` is an
initial guess wrong only along the scene's degenerate directions.
"""

from __future__ import annotations

import numpy as np

from .. import lie

__all__ = ["degenerate_offset", "degenerate_scene"]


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
