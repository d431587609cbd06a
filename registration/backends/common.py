"""What the library backends share: the options they cannot honour, and a finite distance gate."""

from __future__ import annotations

import numpy as np

from ..types import RegistrationError


def check_options(cfg, dim: int, backend: str, kernels: tuple[str, ...], why: str = "") -> None:
    """Raise ``RegistrationError`` for an option ``backend`` cannot honour.

    Parameters
    ----------
    cfg : ICPConfig
        The run's configuration.
    dim : int
        Dimension of the clouds.
    backend : str
        Backend name, for the message.
    kernels : tuple of str
        Kernels the backend supports for ``cfg.variant`` (``"none"`` is always accepted).
    why : str
        Why other kernels are unsupported, appended to the message.
    """
    where = f"backend={backend!r}"
    if dim != 3:
        raise RegistrationError(f"{where} registers 3D clouds only; use backend='native' for {dim}D data")
    if cfg.variant not in ("point_to_point", "point_to_plane", "gicp"):
        raise RegistrationError(f"{where} does not support variant={cfg.variant!r}")
    neutral = (
        ("mutual", cfg.mutual, False),
        ("normal_gate_deg", cfg.normal_gate_deg, None),
        ("trim_ratio", cfg.trim_ratio, 1.0),
        ("tikhonov", cfg.tikhonov, 0.0),
        ("correspondence", cfg.correspondence, "kdtree"),
    )
    for option, value, off in neutral:
        if value != off:
            raise RegistrationError(
                f"{where} does not support {option}={value!r}; set {option}={off!r} or use backend='native'"
            )
    if cfg.kernel != "none" and cfg.kernel not in kernels:
        raise RegistrationError(
            f"{where} does not support kernel={cfg.kernel!r} with variant={cfg.variant!r} "
            f"(supported: {', '.join(('none', *kernels))}){why}; use backend='native' for it"
        )


def finite_gate(dmax: float | None, src_pts: np.ndarray, tgt_pts: np.ndarray, T: np.ndarray) -> float:
    """The distance gate, or (for ``None``) one larger than any source-target distance at ``T``."""
    if dmax is not None:
        return float(dmax)
    lo_s, hi_s = src_pts.min(axis=0), src_pts.max(axis=0)
    corners = np.array([[x, y, z] for x in (lo_s[0], hi_s[0]) for y in (lo_s[1], hi_s[1]) for z in (lo_s[2], hi_s[2])])
    corners = corners @ T[:3, :3].T + T[:3, 3]
    allp = np.vstack([corners, tgt_pts.min(axis=0), tgt_pts.max(axis=0)])
    return float(np.linalg.norm(allp.max(axis=0) - allp.min(axis=0))) * 1.01 + 1.0
