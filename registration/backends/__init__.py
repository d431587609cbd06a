"""Backends: other libraries running the iterations of one pyramid level, mapped into our loop.

A backend module exposes ``run_level(icp, level_index, level, source, target, T) -> LevelOutcome``
where ``source`` and ``target`` are the level's prepared, centred ``Cloud``s (normals and
covariances computed by us when the variant needs them), ``T`` the centred initial pose, and
``icp`` the calling ``ICP`` (its ``cfg`` and ``solver``). The loop then computes our diagnostics at
the returned pose, so every backend reports the same fields with the same meaning.
"""

from __future__ import annotations

import importlib

from ..types import RegistrationError

_MODULES = {"open3d": "registration.backends.open3d_backend", "small_gicp": "registration.backends.small_gicp_backend"}


def get_backend(name: str):
    """The backend module called ``name`` (imported on first use)."""
    if name not in _MODULES:
        raise RegistrationError(f"unknown backend {name!r}; choose one of native, {', '.join(_MODULES)}")
    try:
        return importlib.import_module(_MODULES[name])
    except ImportError as exc:
        raise RegistrationError(f"backend {name!r} is not available: {exc}") from None
