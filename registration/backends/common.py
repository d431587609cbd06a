"""What the library backends share: the options they cannot honour, and a finite distance gate."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..types import RegistrationError
from ..weighting import KERNELS

# options a library backend cannot honour, with their neutral value
_NEUTRAL = (
    ("mutual", False),
    ("normal_gate_deg", None),
    ("trim_ratio", 1.0),
    ("tikhonov", 0.0),
    ("correspondence", "kdtree"),
)


def check_options(backend: Any, cfg: Any, dim: int, kernels: tuple[str, ...], why: str = "") -> None:
    """Raise ``RegistrationError`` for an option a library backend cannot honour.

    Parameters
    ----------
    backend : Backend
        The backend (its ``name``, ``dims`` and ``variants``).
    cfg : ICPConfig
        The run's configuration.
    dim : int
        Dimension of the clouds.
    kernels : tuple of str
        Kernels the backend supports for ``cfg.variant`` (``"none"`` is always accepted).
    why : str
        Why other kernels are unsupported, appended to the message.
    """
    where = f"backend={backend.name!r}"
    if dim not in backend.dims:
        dims = "/".join(f"{d}D" for d in backend.dims)
        raise RegistrationError(f"{where} registers {dims} clouds only; use backend='native' for {dim}D data")
    if cfg.variant not in backend.variants:
        raise RegistrationError(f"{where} does not support variant={cfg.variant!r}")
    for option, off in _NEUTRAL:
        value = getattr(cfg, option)
        if value != off:
            raise RegistrationError(
                f"{where} does not support {option}={value!r}; set {option}={off!r} or use backend='native'"
            )
    if cfg.kernel != "none" and cfg.kernel not in kernels:
        raise RegistrationError(
            f"{where} does not support kernel={cfg.kernel!r} with variant={cfg.variant!r} "
            f"(supported: {', '.join(('none', *kernels))}){why}; use backend='native' for it"
        )


def library_kernels(library: str) -> tuple[str, ...]:
    """The registered kernels ``library`` implements (``Kernel.libraries``), in listing order."""
    return tuple(k.name for k in KERNELS.entries() if library in k.libraries)


def finite_gate(dmax: float | None, src_pts: np.ndarray, tgt_pts: np.ndarray, T: np.ndarray) -> float:
    """The distance gate, or (for ``None``) one larger than any source-target distance at ``T``."""
    if dmax is not None:
        return float(dmax)
    lo_s, hi_s = src_pts.min(axis=0), src_pts.max(axis=0)
    corners = np.array([[x, y, z] for x in (lo_s[0], hi_s[0]) for y in (lo_s[1], hi_s[1]) for z in (lo_s[2], hi_s[2])])
    corners = corners @ T[:3, :3].T + T[:3, 3]
    allp = np.vstack([corners, tgt_pts.min(axis=0), tgt_pts.max(axis=0)])
    return float(np.linalg.norm(allp.max(axis=0) - allp.min(axis=0))) * 1.01 + 1.0
