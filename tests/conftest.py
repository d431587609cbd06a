"""Shared fixtures: paths to the bundled data and small synthetic scenes with exact answers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[1] / "registration" / "resources" / "data"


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
