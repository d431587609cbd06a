"""The one-call API: ``align(source, target, ...)`` registers, ``diagnose(source, target, T, ...)`` judges a pose."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .config import ICPConfig, resolve_config
from .icp.hooks import Inspector
from .icp.loop import ICP
from .preprocess import as_cloud
from .types import Cloud, Diagnostics, Result


def align(
    source: np.ndarray | Cloud,
    target: np.ndarray | Cloud,
    *,
    variant: str | None = None,
    init: np.ndarray | None = None,
    config: str | Path | ICPConfig | dict | None = None,
    inspector: Inspector | None = None,
    prior_pose: np.ndarray | None = None,
    prior_information: np.ndarray | None = None,
    **overrides: Any,
) -> Result:
    """Register ``source`` onto ``target`` and report how well it went.

    Parameters
    ----------
    source, target : (N, d) / (M, d) arrays or Cloud
        Points in their own frames, d = 2 or 3, metres. NaN/inf rows and exact zeros are dropped
        (counted in the result).
    variant : str, optional
        ``point_to_point``, ``point_to_line`` (2D), ``point_to_plane`` (3D), ``gicp``, or ``auto``
        (``registration.choose.choose_variant``: the variant choice from the data's local structure). Defaults to
        the config's variant, else ``point_to_line`` for 2D and ``point_to_plane`` for 3D data.
        Naming only the variant gives its recommended
        configuration (``Variant.defaults`` in ``registration.solvers``).
    init : (d+1, d+1) array, optional
        Initial ``T_target_source`` (e.g. from odometry). Identity when omitted.
    config : path, preset name, ICPConfig or dict, optional
        A YAML preset (a path, or a bundled name such as ``"scan2d_robust"``) or a config object;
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
        ``T_target_source`` maps source points into the target frame; see ``Result`` (and
        ``Diagnostics``, its base) for every field.

    Raises
    ------
    RegistrationError
        For unusable input or configuration, with a one-line message.
    """
    src, tgt, cfg = _inputs(source, target, variant, config, overrides)
    return ICP(cfg, inspector=inspector).register(
        src, tgt, init=init, prior_pose=prior_pose, prior_information=prior_information
    )


def diagnose(
    source: np.ndarray | Cloud,
    target: np.ndarray | Cloud,
    T_target_source: np.ndarray,
    *,
    variant: str | None = None,
    config: str | Path | ICPConfig | dict | None = None,
    init: np.ndarray | None = None,
    **overrides: Any,
) -> Diagnostics:
    """Our quality report of a given pose, as ``align`` computes it at the end of a registration.

    For any estimate (another library's, a pose-graph edge, a guess): the clouds are prepared as
    for a registration with the same configuration, and the diagnostics are computed at
    ``T_target_source`` on the finest level with one fresh association.

    Parameters
    ----------
    source, target : (N, d) / (M, d) arrays or Cloud
        Points in their own frames, metres.
    T_target_source : (d+1, d+1) array
        The pose to judge (rigid).
    variant, config, **overrides
        As for ``align``: the metric, gates, kernel and quality thresholds of the report.
    init : (d+1, d+1) array, optional
        The guess the pose started from, for the jump gates (``quality.max_translation`` /
        ``max_rotation_deg``); default: the pose itself (no jump).

    Returns
    -------
    Diagnostics
        ``n_inliers``, ``fitness``, ``inlier_rmse``, ``hessian``, eigen-analysis, ``covariance``,
        ``quality`` -- each as defined in ``registration.types.Diagnostics``.

    Raises
    ------
    RegistrationError
        For unusable input or configuration, with a one-line message.
    """
    src, tgt, cfg = _inputs(source, target, variant, config, overrides)
    return ICP(cfg).diagnose(src, tgt, np.asarray(T_target_source, dtype=float), init=init)


def _inputs(source: np.ndarray | Cloud, target: np.ndarray | Cloud, variant: str | None,
            config: str | Path | ICPConfig | dict | None, overrides: dict[str, Any]) -> tuple[Cloud, Cloud, ICPConfig]:
    """Both clouds and the resolved configuration (``variant="auto"``: chosen from the data)."""
    src = as_cloud(source, "source")
    tgt = as_cloud(target, "target")
    if variant == "auto" or overrides.get("variant") == "auto":
        from .choose import choose_variant

        overrides.pop("variant", None)
        choice = choose_variant(src, tgt)
        variant = choice.variant
        overrides = {**choice.overrides, **overrides}
    return src, tgt, resolve_config(variant=variant, config=config, dim=src.dim, **overrides)
