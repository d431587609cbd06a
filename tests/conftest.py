"""Shared fixtures: paths to the bundled data and small synthetic scenes with exact answers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[1] / "registration" / "resources" / "data"


@pytest.fixture(scope="session", autouse=True)
def _private_caches(tmp_path_factory):
    """Parsed-log and study caches in a per-session folder, not the user's ~/.cache (subprocesses inherit it)."""
    import os

    root = tmp_path_factory.mktemp("cache")
    saved = {k: os.environ.get(k) for k in ("REGISTRATION_CACHE",)}
    os.environ["REGISTRATION_CACHE"] = str(root)
    yield root
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return DATA


def lesson_reference(n: int = 300) -> np.ndarray:
    """A smooth closed reference curve (2 cos t + 0.3 cos 5t, sin t + 0.2 sin 3t), n points."""
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.column_stack([2 * np.cos(t) + 0.3 * np.cos(5 * t), np.sin(t) + 0.2 * np.sin(3 * t)])


def room_2d(spacing: float = 0.02) -> np.ndarray:
    """An L-shaped room outline with a pillar, sampled every ``spacing`` metres (not symmetric)."""
    corners = np.array([[0, 0], [6, 0], [6, 3], [3.5, 3], [3.5, 5], [0, 5], [0, 0]], dtype=float)
    pillar = np.array([[1.5, 1.5], [2.1, 1.5], [2.1, 2.4], [1.5, 2.4], [1.5, 1.5]])
    pts = []
    for poly in (corners, pillar):
        for a, b in zip(poly[:-1], poly[1:], strict=True):
            n = max(int(np.linalg.norm(b - a) / spacing), 1)
            s = np.linspace(0.0, 1.0, n, endpoint=False)[:, None]
            pts.append(a + s * (b - a))
    return np.vstack(pts)


def room_scan(T_world_sensor: np.ndarray, n_beams: int = 360, half=(4.0, 2.5), noise=0.003, seed=0,
              pillar: bool = True) -> np.ndarray:
    """A full-circle 2D laser scan of a box room ``[-a, a] x [-b, b]`` from a pose inside it, in the
    sensor frame: exact ray casting, the first wall a beam meets. A pillar (the square
    [1.5, 2.0] x [0.5, 1.0]) breaks the room's symmetry unless ``pillar=False``."""
    from registration import lie

    rng = np.random.default_rng(seed)
    a, b = half
    ang = np.linspace(-np.pi, np.pi, n_beams, endpoint=False)
    R, o = T_world_sensor[:2, :2], T_world_sensor[:2, 2]
    dirs = np.column_stack([np.cos(ang), np.sin(ang)]) @ R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(dirs[:, 0] > 0, (a - o[0]) / dirs[:, 0], (-a - o[0]) / dirs[:, 0])
        ty = np.where(dirs[:, 1] > 0, (b - o[1]) / dirs[:, 1], (-b - o[1]) / dirs[:, 1])
        t = np.minimum(np.abs(tx), np.abs(ty))
        if pillar:  # slab method
            lo, hi = np.array([1.5, 0.5]), np.array([2.0, 1.0])
            t1, t2 = (lo - o) / dirs, (hi - o) / dirs
            tn, tf = np.nanmax(np.minimum(t1, t2), axis=1), np.nanmin(np.maximum(t1, t2), axis=1)
            t = np.where((tn <= tf) & (tn > 0), np.minimum(t, tn), t)
    t = t + rng.normal(0.0, noise, t.shape)
    return lie.transform_points(lie.inverse(T_world_sensor), o + dirs * t[:, None])
