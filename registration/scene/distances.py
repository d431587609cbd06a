"""Every distance default, derived from the two clouds' profiles (``scene.profile``) and the guess.

``resolve(cfg, source, target, guess)`` turns each ``auto`` / ``None`` length of a configuration into a
number and says why (``SceneReport.settings``); a value the user gave is kept as it is. The
formulas, with ``s`` the larger of the two clouds' median point spacings, ``n`` the larger point
count, ``σ`` the larger noise and ``L`` the target's lever arm:

* **lever arm** ``L``: the target's RMS radius about its centroid, or its median range from the
  sensor when that is smaller (a single-viewpoint scan: the near structure its matches come from);
* **guess uncertainty** ``e = t + θ L``: how far (m) the initial guess may put a point from its
  place. ``init_uncertainty`` gives ``(t, θ)``; by default ``t = GUESS_TRANSLATION L`` and ``θ =
  GUESS_ROTATION_DEG`` (an object scan or a fused fragment, placed anyhow) or ``VIEWPOINT_ROTATION_DEG``
  (a single-viewpoint scan: a robot's sensor, whose guess comes from its motion) for a plain guess.
  Wider is not safer: on partial overlap a wider first gate slides a right start along floors and
  walls onto poses that explain as much (on the tuning split of the simulated rooms, from the truth:
  88 % within 2 cm at 30 deg, 100 % at 15 deg); narrower loses object scans from 30 deg. For a
  global hypothesis the global step's own accuracy, ``noise_bound`` feature voxels (3D) or
  ``HYPOTHESIS_CELLS`` grid cells (2D) and ``HYPOTHESIS_ROTATION_DEG``; none for a pose being judged (``Guess``);
* **voxel pyramid** (3D, ``voxel_size: auto``): the finest level keeps every point up to
  ``MAX_FINE_POINTS`` points, else the voxel at which the larger cloud keeps about that many
  (``finest_voxel``); coarser levels start at ``v0 = min(e / GATE_VOXELS, L / 2)`` and halve while
  they stay at least ``MIN_VOXEL_SPACINGS`` spacings (at most ``MAX_LEVELS``). 2D scans keep every point
  (their beam order) in one level. The profiles are those of the finest level's clouds;
* **gates** (``max_correspondence_distance: auto``): the first level of an auto pyramid covers the
  guess, ``max(e, GATE_VOXELS v0)``; each later voxel level's is ``GATE_VOXELS`` voxels (a voxel
  size the user gave too: the gate follows it; ``gate_voxels`` replaces ``GATE_VOXELS`` after the
  first level: small_gicp recommends 2 for point-to-plane, which it runs without a robust kernel);
  the finest level of an auto pyramid has ``FINE_GATE_GAPS`` sampling gaps at the 90th-percentile
  range (``SceneProfile.gap_at``: a single-viewpoint scan's far points are sparser), at least
  ``NOISE_GATE`` noise sigmas: wider gates pair what does not overlap and drag a partial-overlap
  pair away from a right start (measured on simulated rooms: 1-2 cm gates stay within 2 cm of the
  truth, 10 cm gates drift up to 25 cm); one level at full resolution (2D scans, ``voxel_size:
  None``) covers the guess, ``max(e, GATE_VOXELS s)``;
* **kernel-scale floor**: ``max(σ, FLOOR_SPACING s)`` (the residual spread a right alignment cannot
  go below: the noise, and the sampling of two independent scans of one surface -- exact synthetic
  data have no noise, and a floor of 0 makes IRLS stop at the guess), annealed from the first
  level's voxel size;
* **step tolerance**: ``s / 100``;
* **normal neighbourhood**: counts of nearest neighbours, scale-free: 7 on voxel levels, 15 on
  full-resolution 3D levels (``preprocess.neighbours``; the profile's ``line_share`` shows why: on
  a spinning LiDAR most 7-neighbourhoods lie along one ring);
* **2D scan-normal gap**: each scan's own 90th-percentile distance between consecutive returns
  (``preprocess.scan_normals``);
* **verification**: the sensor origin is the target frame's origin when the target is a
  single-viewpoint scan seen from there (``SceneProfile.viewpoint``), else unknown (free space is
  then skipped); the resolution is ``scene.resolution.resolution_model``'s: the largest of the finest voxel,
  the target's sampling gap at the point's range (``SceneProfile.gap_at``) and twice its noise.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from .profile import SceneProfile

if TYPE_CHECKING:
    from ..config.schema import ICPConfig
    from ..types import Cloud

__all__ = ["GATE_VOXELS", "Guess", "SceneReport", "Setting", "finest_voxel", "resolve"]

#: default rotation uncertainty of a guess (degrees): an object scan or a fused fragment ...
GUESS_ROTATION_DEG = 30.0
#: ... and a single-viewpoint scan (a robot's sensor: its guess comes from odometry or the last pose)
VIEWPOINT_ROTATION_DEG = 15.0
#: ... and translation uncertainty (times the lever arm)
GUESS_TRANSLATION = 0.1
#: a global hypothesis is within this many degrees ...
HYPOTHESIS_ROTATION_DEG = 5.0
#: ... and (2D correlative) this many grid cells of the truth
HYPOTHESIS_CELLS = 3.0
#: the kernel-scale floor is at least this many point spacings
FLOOR_SPACING = 0.1
#: the gate of a voxel level, in voxels (``gate_voxels`` when given)
GATE_VOXELS = 4.0
#: the finest level's gate after an auto pyramid, in sampling gaps at the 90th-percentile range ...
FINE_GATE_GAPS = 2.0
#: ... and at least this many noise sigmas
NOISE_GATE = 3.0
#: the finest voxel level is at least this many point spacings
MIN_VOXEL_SPACINGS = 4.0
#: the finest level keeps every point up to this many
MAX_FINE_POINTS = 150_000
#: most levels of an auto pyramid
MAX_LEVELS = 6


@dataclass(frozen=True)
class Guess:
    """How good the initial pose is known to be: ``(translation m, rotation deg)``, None for the default.

    ``kind`` says where it comes from: ``init`` (a user's guess, or the identity), ``hypothesis``
    (a global alignment's), ``exact`` (a pose being judged, ``registration.diagnose``).
    """

    kind: str = "init"
    translation: float | None = None
    rotation_deg: float | None = None


@dataclass(frozen=True)
class Setting:
    """One derived (or given) option: its path in the configuration, value, and the rule behind it
    (``rule``: formatted when first read -- a registration of a small scan must not pay for the
    report's text)."""

    name: str
    value: Any
    why: str | Callable[[], str]
    given: bool = False

    @property
    def rule(self) -> str:
        """The rule that gave ``value``, with its numbers (empty for a value the user gave)."""
        return self.why if isinstance(self.why, str) else self.why()

    def to_dict(self) -> dict:
        return {"name": self.name, "value": self.value, "rule": self.rule, "given": self.given}


@dataclass(frozen=True)
class SceneReport:
    """The two clouds' profiles and the lengths derived from them (``Result.scene``).

    Attributes
    ----------
    source, target : SceneProfile
        As measured during preparation, each in its own frame.
    settings : tuple of Setting
        Every scale-dependent option of the run, with its value and the rule that gave it
        (``given``: the user's value, kept).
    lever_arm, guess_error : float
        ``L`` and ``e`` of the formulas (m).
    """

    source: SceneProfile
    target: SceneProfile
    settings: tuple[Setting, ...] = ()
    lever_arm: float = float("nan")
    guess_error: float = float("nan")
    _by_name: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._by_name.update({s.name: s for s in self.settings})

    def setting(self, name: str) -> Setting | None:
        """The setting called ``name`` (e.g. ``"max_correspondence_distance"``), or None."""
        return self._by_name.get(name)

    def to_dict(self) -> dict:
        """JSON-ready fields."""
        return {"source": self.source.to_dict(), "target": self.target.to_dict(),
                "lever_arm": self.lever_arm, "guess_error": self.guess_error,
                "settings": [s.to_dict() for s in self.settings]}

    def describe(self) -> list[str]:
        """Lines for ``registration align -v``."""
        lines = [f"scene: target {self.target.describe()}", f"scene: source {self.source.describe()}",
                 f"scene: lever arm {self.lever_arm:.3g} m, guess uncertainty {self.guess_error:.3g} m"]
        lines += [f"  {s.name} = {_fmt(s.value)}   ({'given' if s.given else s.rule})" for s in self.settings]
        return lines


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


class _Rules:
    """The formulas of the module docstring for one pair, as the settings are derived."""

    def __init__(self, cfg: ICPConfig, source: SceneProfile, target: SceneProfile, guess: Guess,
                 fine: float | None) -> None:
        self.cfg, self.src, self.tgt, self.guess, self.fine = cfg, source, target, guess, fine
        self.s = max(source.spacing, target.spacing)
        self.sigma = max(source.noise, target.noise)
        self.n = max(source.n_points, target.n_points)
        self.L = min(target.range_median, target.radius) if target.viewpoint else target.radius
        if not (math.isfinite(self.L) and self.L > 0):
            self.L = max(target.radius, self.s, 1e-12)
        t, deg = self._uncertainty()
        self.e = t + math.radians(deg) * self.L
        self.gv = GATE_VOXELS if cfg.gate_voxels is None else float(cfg.gate_voxels)
        self.settings: list[Setting] = []

    def _uncertainty(self) -> tuple[float, float]:
        given = self.cfg.init_uncertainty or [None, None]
        t, deg = self._default_uncertainty()
        return (t if given[0] is None else float(given[0])), (deg if given[1] is None else float(given[1]))

    def _default_uncertainty(self) -> tuple[float, float]:
        g = self.guess
        if g.kind == "hypothesis":
            t_default, deg_default = self._hypothesis_accuracy()
        elif g.kind == "exact":
            t_default, deg_default = 0.0, 0.0
        else:
            deg = VIEWPOINT_ROTATION_DEG if self.tgt.viewpoint else GUESS_ROTATION_DEG
            t_default, deg_default = GUESS_TRANSLATION * self.L, deg
        t = t_default if g.translation is None else g.translation
        deg = deg_default if g.rotation_deg is None else g.rotation_deg
        return t, deg

    def _hypothesis_accuracy(self) -> tuple[float, float]:
        """How far a global hypothesis may be from the truth: ``noise_bound`` feature voxels (3D; the
        feature voxel given, else the one at which a surface of the target's ``n`` points at spacing
        ``s`` keeps ``feature_points``: ``s sqrt(n / feature_points)``) or ``HYPOTHESIS_CELLS`` grid
        cells (2D correlative: its grid, else the target's spacing), and ``HYPOTHESIS_ROTATION_DEG``."""
        opts = self.cfg.global_alignment
        if self.tgt.dim == 3:
            fv = opts.feature_voxel or self.tgt.spacing * math.sqrt(self.tgt.n_points / opts.feature_points)
            return opts.noise_bound * fv, HYPOTHESIS_ROTATION_DEG
        cell = opts.resolution or self.tgt.spacing
        return HYPOTHESIS_CELLS * cell, HYPOTHESIS_ROTATION_DEG

    def add(self, name: str, value: Any, rule: str | Callable[[], str], given: bool = False) -> Any:
        self.settings.append(Setting(name, value, rule, given))
        return value

    # ------------------------------------------------------------------ the pyramid and its gates
    def levels(self) -> dict[str, Any]:
        """``voxel_size``, ``pyramid`` and ``max_correspondence_distance`` of the resolved configuration."""
        cfg = self.cfg
        vox, gate, pyr = cfg.voxel_size, cfg.max_correspondence_distance, cfg.pyramid
        if pyr:
            return self._user_pyramid()
        if isinstance(vox, list):
            return self._voxel_list(vox)
        if vox == "auto" and self.tgt.dim == 3:
            return self._auto_pyramid()
        v = None if vox == "auto" else vox
        if vox == "auto":
            self.add("voxel_size", None, "2D: every point, one level (the scan keeps its beam order)")
        else:
            self.add("voxel_size", v, "", given=True)
        if gate == "auto" and v is not None:
            g = self.add("max_correspondence_distance", self.gv * v, lambda: f"{self.gv:g} x the voxel")
        elif gate == "auto":
            g = self.add("max_correspondence_distance", max(self.e, GATE_VOXELS * self.s),
                         lambda: f"one level at full resolution: the guess uncertainty e = {self.e:.3g} m, at least "
                         f"{GATE_VOXELS:g} spacings")
        else:
            g = self.add("max_correspondence_distance", gate, "", given=True)
        return {"voxel_size": v, "pyramid": None, "max_correspondence_distance": g}

    def _auto_pyramid(self) -> dict[str, Any]:
        fine = self.fine
        base = self.s if fine is None else max(fine, self.s)
        v0 = min(self.e / GATE_VOXELS, self.L / 2.0)
        voxels: list[float] = []
        v = v0
        while v >= MIN_VOXEL_SPACINGS * base and len(voxels) < MAX_LEVELS - 1:
            voxels.append(v)
            v /= 2.0
        self.add("voxel_size", (voxels + [fine]) if voxels else fine,
                 lambda: f"coarse to fine from min(e / {GATE_VOXELS:g}, L / 2) = {v0:.3g} m, halving while >= "
                 f"{MIN_VOXEL_SPACINGS:g} spacings ({MIN_VOXEL_SPACINGS * base:.3g} m); finest: "
                 + ("every point" if fine is None else f"the voxel keeping about the point limit, {fine:.3g} m"))
        gate = self.cfg.max_correspondence_distance
        if not voxels:
            res = base
            if gate == "auto":
                g = self.add("max_correspondence_distance", max(self.e, GATE_VOXELS * res),
                             lambda: f"one level: the guess uncertainty e = {self.e:.3g} m, at least {GATE_VOXELS:g} x "
                             f"{res:.3g} m")
            else:
                g = self.add("max_correspondence_distance", gate, "", given=True)
            return {"voxel_size": fine, "pyramid": None, "max_correspondence_distance": g}
        if gate == "auto":
            gap = self.far_gap()
            g = self.add("max_correspondence_distance", max(FINE_GATE_GAPS * gap, NOISE_GATE * self.sigma),
                         lambda: f"{FINE_GATE_GAPS:g} x the sampling gap at the 90th-percentile range ({gap:.3g} "
                         f"m), at least {NOISE_GATE:g} noise sigmas: wider gates pair what does not overlap")
            gates = [max(self.e, self.gv * voxels[0])] + [self.gv * v for v in voxels[1:]]
        else:
            g = self.add("max_correspondence_distance", gate, "", given=True)
            v_fine = fine if fine is not None else voxels[-1] / 2.0
            gates = [None if gate is None else float(gate) * v / v_fine for v in voxels]
        if gate == "auto":
            self.add("pyramid.max_correspondence_distance", gates,
                     lambda: f"first level e = {self.e:.3g} m (at least {self.gv:g} voxels), then "
                     f"{self.gv:g} voxels")
        else:
            self.add("pyramid.max_correspondence_distance", gates,
                     lambda: "no gate at any level" if gate is None else
                     "the given gate, scaled with each level's voxel")
        return {"voxel_size": fine, "max_correspondence_distance": g,
                "pyramid": [{"voxel_size": v, "max_correspondence_distance": gg} for v, gg in zip(voxels, gates,
                                                                                                     strict=True)]}

    def _voxel_list(self, vox: list[float]) -> dict[str, Any]:
        self.add("voxel_size", list(vox), "", given=True)
        gate = self.cfg.max_correspondence_distance
        if gate == "auto":
            g = self.add("max_correspondence_distance", self.gv * vox[-1],
                         lambda: f"{self.gv:g} x the finest voxel")
            gates = [self.gv * v for v in vox[:-1]]  # the user chose the voxels: the gates follow them
        else:
            g = self.add("max_correspondence_distance", gate, "", given=True)
            gates = [None if gate is None else float(gate) * v / vox[-1] for v in vox[:-1]]
        pyramid = [{"voxel_size": v, "max_correspondence_distance": gg} for v, gg in zip(vox[:-1], gates, strict=True)]
        return {"voxel_size": vox[-1], "max_correspondence_distance": g, "pyramid": pyramid or None}

    def _user_pyramid(self) -> dict[str, Any]:
        cfg = self.cfg
        vox = None if cfg.voxel_size == "auto" else cfg.voxel_size
        self.add("pyramid", "given", "", given=True)
        res = vox if isinstance(vox, float) else self.s
        gate = cfg.max_correspondence_distance
        if gate == "auto":
            coarsest = max(lv.stride for lv in cfg.pyramid or [])
            g = self.add("max_correspondence_distance", max(self.e / max(coarsest, 1), GATE_VOXELS * res),
                         lambda: f"the guess uncertainty e = {self.e:.3g} m over the coarsest stride {coarsest}")
        else:
            g = self.add("max_correspondence_distance", gate, "", given=True)
        levels = []
        for lv in cfg.pyramid or []:
            d = lv.model_dump()
            if d["max_correspondence_distance"] is None and g is not None:
                scale = (lv.voxel_size / res) if (lv.voxel_size and res) else float(lv.stride)
                d["max_correspondence_distance"] = float(g) * max(scale, 1.0)
            levels.append(d)
        return {"voxel_size": vox, "max_correspondence_distance": g, "pyramid": levels}

    def far_gap(self) -> float:
        """The larger cloud's sampling length at its 90th-percentile range (``SceneProfile.gap_at``)."""
        return max(float(p.gap_at(p.range_p90)) for p in (self.src, self.tgt))

    # ------------------------------------------------------------------ the other lengths
    def others(self) -> dict[str, Any]:
        cfg = self.cfg
        out: dict[str, Any] = {}
        if cfg.kernel_scale_min is None:
            out["kernel_scale_min"] = self.add("kernel_scale_min", max(self.sigma, FLOOR_SPACING * self.s, 1e-300),
                                               lambda: f"the larger measured noise of the two clouds, at least "
                                               f"{FLOOR_SPACING:g} point spacings")
            out["kernel_scale_anneal"] = True if cfg.kernel_scale_anneal is None else cfg.kernel_scale_anneal
        else:
            self.add("kernel_scale_min", cfg.kernel_scale_min, "", given=True)
        if cfg.vgicp_resolution == "auto":
            finest = self.fine if self.fine is not None else self.s
            out["vgicp_resolution"] = self.add("vgicp_resolution", GATE_VOXELS * finest,
                                               lambda: f"{GATE_VOXELS:g} x the finest voxel (or spacing)")
        if cfg.translation_tolerance is None:
            out["translation_tolerance"] = self.add("translation_tolerance", self.s / 100.0,
                                                    "a hundredth of the point spacing")
        else:
            self.add("translation_tolerance", cfg.translation_tolerance, "", given=True)
        if cfg.normal_k is None:  # what preprocess.neighbours takes (k nearest: a count, scale-free)
            raw = 15 if self.tgt.dim == 3 else 7
            self.add("normal_k", 7 if self.fine is not None else raw,
                     lambda: "7 neighbours on voxel levels" + (", 15 on full-resolution 3D levels (a spinning LiDAR's "
                                                               "7 nearest lie along its ring)" if raw == 15 else ""))
        return out

    def verification(self) -> dict[str, Any]:
        opts = self.cfg.verify
        out: dict[str, Any] = {}
        if opts.sensor_origin == "auto":
            view = self.tgt.viewpoint
            why = ("an ordered 2D scan" if self.tgt.ordering == "beams" else
                   f"{100 * self.tgt.self_occlusion:.1f} % of its points hidden from its frame's origin")
            kind = "a single-viewpoint scan" if view else "not a single-viewpoint scan"
            state = "on" if view else "off"
            out["sensor_origin"] = self.add("verify.sensor_origin", "frame" if view else "none",
                                            lambda: f"the target is {kind} ({why}): free space {state}")
        else:
            self.add("verify.sensor_origin", opts.sensor_origin, "", given=True)
        return out


def finest_voxel(cfg: ICPConfig, source: Cloud, target: Cloud) -> float | None:
    """The finest level's voxel size (m), None for every point: the one the user gave (a size, or
    the last of a list), else (``voxel_size: auto``) every point up to ``MAX_FINE_POINTS`` points in
    the larger cloud (``voxel_points`` when given; always in 2D, where scans keep their beam
    order), else the voxel at which it keeps about that many (counted with the voxel filter itself)."""
    vox = cfg.voxel_size
    if isinstance(vox, list):
        return float(vox[-1])
    if isinstance(vox, float):
        return vox
    if vox is None or cfg.pyramid or source.dim == 2:
        return None
    big = source if len(source) >= len(target) else target
    limit = cfg.voxel_points or MAX_FINE_POINTS
    if len(big) <= limit:
        return None
    from ..globalreg.features import voxel_for_count
    from ..preprocess import voxel_downsample

    return voxel_for_count(lambda v: len(voxel_downsample(big, v, cfg.threads)), big.points, limit)


def resolve(cfg: ICPConfig, source: SceneProfile, target: SceneProfile, guess: Guess | None = None,
            fine: float | None = None) -> tuple[ICPConfig, SceneReport]:
    """``cfg`` with every ``auto`` length replaced by its derived value, and the report of how.

    Parameters
    ----------
    cfg : ICPConfig
        The configuration as the user resolved it (``registration.config.resolve_config``).
    source, target : SceneProfile
        The profiles of the cleaned clouds as the finest level sees them, each in its own frame.
    guess : Guess, optional
        How good the initial pose is (default: a plain guess).
    fine : float, optional
        The finest level's voxel (``finest_voxel``; None: every point).

    Returns
    -------
    ICPConfig
        No ``auto`` left: the voxel pyramid as ``pyramid`` + ``voxel_size`` (the finest level), every
        gate, the kernel floor, the tolerance, the normal neighbourhood, the verification's sensor
        origin.
    SceneReport
    """
    rules = _Rules(cfg, source, target, guess or Guess(), fine)
    update: dict[str, Any] = dict(rules.levels())
    other = rules.others()
    update.update(other)
    verify = rules.verification()
    from ..config.schema import PyramidLevel  # (the schema imports the registries, which import us)

    if update.get("pyramid") is not None:
        update["pyramid"] = [PyramidLevel(**lv) for lv in update["pyramid"]]
    if verify:
        update["verify"] = cfg.verify.model_copy(update=verify)
    # model_copy: the derived values are valid by construction (validating them again would cost
    # more than the rest of a small scan's registration)
    out = cfg.model_copy(update=update)
    report = SceneReport(source, target, tuple(rules.settings), rules.L, rules.e)
    return out, report
