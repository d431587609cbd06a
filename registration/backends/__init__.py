"""Backends: other libraries running the iterations of one pyramid level, mapped into our loop.

A backend module exposes ``run_level(icp, level_index, level, source, target, T) -> LevelOutcome``
where ``source`` and ``target`` are the level's prepared, centred ``Cloud``s (normals and
covariances computed by us when the variant needs them), ``T`` the centred initial pose, and
``icp`` the calling ``ICP`` (its ``cfg`` and ``solver``). The loop then computes our diagnostics at
the returned pose, so every backend reports the same fields with the same meaning.

A module may also expose ``features(icp, cloud, want_normals, want_cov, voxelised, is_target) ->
(Cloud, handle)``: the library estimates a level's normals / covariances itself (read back into
our ``Cloud`` for the diagnostics) and keeps its own objects as ``handle``, passed back as
``run_level(..., handles=(source_handle, target_handle))`` (``small_gicp``: its point clouds, target
kd-tree and VGICP voxel map, built once per level during preparation).

A module may instead expose ``run_pyramid(icp, levels, source, target, T, cache) -> LevelOutcome``,
called once with all levels and the prepared, centred full-resolution clouds, when the library runs
the coarse-to-fine pyramid itself (``open3d_tensor``: Open3D's ``multi_scale_icp``).
"""

from __future__ import annotations

import importlib

from ..types import RegistrationError

_MODULES = {
    "open3d": "registration.backends.open3d_backend",
    "open3d_tensor": "registration.backends.open3d_tensor_backend",
    "small_gicp": "registration.backends.small_gicp_backend",
}


def get_backend(name: str):
    """The backend module called ``name`` (imported on first use)."""
    if name not in _MODULES:
        raise RegistrationError(f"unknown backend {name!r}; choose one of native, {', '.join(_MODULES)}")
    try:
        return importlib.import_module(_MODULES[name])
    except ImportError as exc:
        raise RegistrationError(f"backend {name!r} is not available: {exc}") from None
