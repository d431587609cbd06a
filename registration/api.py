"""The one-call API: ``align(source, target, ...)`` registers, ``diagnose(source, target, T, ...)`` judges a pose,
``global_align(source, target)`` proposes poses with no guess."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .backends.base import Progress
from .config import ICPConfig, resolve_config
from .globalreg.base import GlobalAlignment, SearchWindow
from .icp.hooks import Inspector
from .icp.loop import ICP
from .preprocess import as_cloud
from .types import Cloud, Diagnostics, RegistrationError, Result


def align(
    source: np.ndarray | Cloud,
    target: np.ndarray | Cloud,
    *,
    variant: str | None = None,
    init: np.ndarray | str | None = None,
    search: tuple[float, float] | None = None,
    config: str | Path | ICPConfig | dict | None = None,
    inspector: Inspector | None = None,
    prior_pose: np.ndarray | None = None,
    prior_information: np.ndarray | None = None,
    progress: Progress | None = None,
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
    init : (d+1, d+1) array or ``"global"``, optional
        Initial ``T_target_source`` (e.g. from odometry); identity when omitted. ``"global"``: no
        guess at all: a global alignment over the whole space (``global_align``) proposes
        hypotheses, the best ``global_alignment.hypotheses`` are refined by this registration and
        verified, and the verified best is returned (``Result.global_alignment`` says how).
    search : (float, float), optional
        ``(max_translation m, max_rotation deg)``: search a window of that size about ``init`` (or
        the identity) instead of trusting it (2D: correlative matching over the window; 3D:
        feature hypotheses outside it are dropped), then refine and verify as for ``"global"``.
    config : path, preset name, ICPConfig or dict, optional
        A YAML preset (a path, or a bundled name such as ``"scan2d_robust"``) or a config object;
        ``overrides`` win over it.
    inspector : Inspector, optional
        Receives the loop's progress (see ``registration.viz``).
    prior_pose, prior_information : optional
        A prior on ``T_target_source`` with a (k, k) information matrix (see ``solvers.prior``).
    progress : callable, optional
        ``(level, iteration, cost, n_inliers) -> None``, called after every iteration of our loop
        (the CLI's progress line: ``registration.viz.progress.ProgressLine``).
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
    icp = ICP(cfg, inspector=inspector, progress=progress)
    window = _window(init, search, src.dim)
    if window is not None:
        if prior_pose is not None:
            raise RegistrationError("prior_pose cannot be combined with a global alignment or a search window")
        from .globalreg.pipeline import register_global

        return register_global(icp, src, tgt, window)
    return icp.register(src, tgt, init=init, prior_pose=prior_pose,  # type: ignore[arg-type]
                        prior_information=prior_information)


def global_align(
    source: np.ndarray | Cloud,
    target: np.ndarray | Cloud,
    *,
    method: str | None = None,
    init: np.ndarray | None = None,
    search: tuple[float, float] | None = None,
    config: str | Path | ICPConfig | dict | None = None,
    **overrides: Any,
) -> GlobalAlignment:
    """Ranked pose hypotheses for a pair with no usable guess, before any refinement.

    For pipelines of one's own (pose-graph loop closures, relocalisation): each hypothesis is a
    ``T_target_source`` with the method's score; ``align(..., init="global")`` refines and
    verifies them.

    Parameters
    ----------
    source, target : (N, d) / (M, d) arrays or Cloud
        Points in their own frames, metres.
    method : str, optional
        A global method (``registration variants`` lists them): ``correlative`` (2D),
        ``tls``, ``ransac``, ``fgr``, ``kiss_matcher`` (3D); default ``global_alignment.method``.
    init, search : optional
        A window ``(max_translation m, max_rotation deg)`` about the guess ``init``; default the
        whole space.
    config, **overrides
        As for ``align``: the cleaning (invalid points, crop, outliers) and ``global_alignment``'s options.

    Returns
    -------
    GlobalAlignment
        ``hypotheses`` best first (empty when none was found), ``method``, ``time_s``, ``details``.

    Raises
    ------
    RegistrationError
        For unusable input or configuration, with a one-line message.
    """
    if method is not None:
        overrides["global_alignment"] = {**overrides.get("global_alignment", {}), "method": method}
    src, tgt, cfg = _inputs(source, target, None, config, overrides)
    from .globalreg.pipeline import propose

    window = _window("global" if init is None else init, search, src.dim)
    assert window is not None
    icp = ICP(cfg)
    return propose(icp.prepare(src, tgt, window.center), window, cfg)


def _window(init: np.ndarray | str | None, search: tuple[float, float] | None, dim: int) -> SearchWindow | None:
    """The search window ``init`` and ``search`` ask for, or None for a plain registration."""
    if isinstance(init, str):
        if init != "global":
            raise RegistrationError(f"init must be a {dim + 1}x{dim + 1} matrix or 'global', got {init!r}")
        if search is not None:
            raise RegistrationError("init='global' searches the whole space; a search window needs a guess "
                                    "(init=T) to centre on")
        return SearchWindow.make(dim)
    if search is None:
        return None
    return SearchWindow.make(dim, init, search)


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
    cfg = resolve_config(variant=variant, config=config, dim=src.dim, **overrides)
    return src, tgt, cfg
