"""The one-call API: ``align(source, target, variant=..., init=..., config=..., **overrides)``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .config import ICPConfig, resolve_config
from .icp import ICP
from .preprocess import as_cloud
from .types import Cloud, Result


def align(
    source: np.ndarray | Cloud,
    target: np.ndarray | Cloud,
    *,
    variant: str | None = None,
    init: np.ndarray | None = None,
    config: str | Path | ICPConfig | dict | None = None,
    inspector=None,
    prior_pose: np.ndarray | None = None,
    prior_information: np.ndarray | None = None,
    **overrides,
) -> Result:
    """Register ``source`` onto ``target`` and report how well it went.

    Parameters
    ----------
    source, target : (N, d) / (M, d) arrays or Cloud
        Points in their own frames, d = 2 or 3, metres. NaN/inf rows and exact zeros are dropped
        (counted in the result).
    variant : str, optional
        ``point_to_point``, ``point_to_line`` (2D), ``point_to_plane`` (3D), ``gicp``, or ``auto``
        (``registration.choose.choose_variant``: the lesson's flowchart on the data). Defaults to
        the config's variant, else ``point_to_line`` for 2D and ``point_to_plane`` for 3D data.
        Naming only the variant gives its recommended
        configuration (``config.schema.VARIANT_DEFAULTS``).
    init : (d+1, d+1) array, optional
        Initial ``T_target_source`` (e.g. from odometry). Identity when omitted.
    config : path, preset name, ICPConfig or dict, optional
        A YAML preset (``configs/*.yaml`` or a name such as ``"lesson_2d"``) or a config object;
        ``overrides`` win over it.
    inspector : Inspector, optional
        Receives the loop's progress (see ``registration.viz``).
    prior_pose, prior_information : optional
        A prior on ``T_target_source`` with a (k, k) information matrix (see ``solvers.prior``).
    **overrides
        Any option of ``ICPConfig``: ``kernel="huber"``, ``kernel_scale=0.05``, ``trim_ratio=0.9``,
        ``max_correspondence_distance=0.5``, ``mutual=True``, ``tikhonov=1e-3``,
        ``max_iterations=60``, ...

    Returns
    -------
    Result
        ``T_target_source`` maps source points into the target frame; see ``Result`` for the
        diagnostics.

    Raises
    ------
    RegistrationError
        For unusable input or configuration, with a one-line message.
    """
    src = as_cloud(source, "source")
    tgt = as_cloud(target, "target")
    if variant == "auto" or overrides.get("variant") == "auto":
        from .choose import choose_variant

        overrides.pop("variant", None)
        choice = choose_variant(src, tgt)
        variant = choice.variant
        overrides = {**choice.overrides, **overrides}
    cfg = resolve_config(variant=variant, config=config, dim=src.dim, **overrides)
    return ICP(cfg, inspector=inspector).register(
        src, tgt, init=init, prior_pose=prior_pose, prior_information=prior_information
    )
