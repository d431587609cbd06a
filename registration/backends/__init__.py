"""Backends: who runs the iterations of a registration, one module each, registered in ``BACKENDS``.

``native`` is our own loop; ``open3d``, ``open3d_tensor`` and ``small_gicp`` map our variants,
kernels and levels onto those libraries. Every backend implements the contract in
``backends.base`` (``Backend``: ``check``, ``prepare``, ``run``), receives the same prepared
levels and configuration, and returns a ``LevelOutcome``; the loop then computes our diagnostics
at the returned pose, so every backend reports the same ``Result`` fields with the same meaning.

Backend modules import their libraries lazily (the registry imports every module to list them).
"""

from __future__ import annotations

from ..registry import Registry
from .base import Backend

__all__ = ["BACKENDS", "Backend"]

BACKENDS: Registry[Backend] = Registry("backend", discover=__name__)
