"""The verification contract: what a signal reads (``VerifyContext``), what it is (``Signal``), how the
verdict combines the gates and the signals (``combine``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ...registry import Registry
from ...types import Check, Cloud, QualityVerdict

if TYPE_CHECKING:
    from ...backends.base import LevelOutcome
    from ...config.schema import ICPConfig
    from ...correspondences.kdtree import KDTreeMatcher

__all__ = ["SAMPLE", "SIGNALS", "Signal", "VerifyContext", "combine", "median_spacing", "run_signals",
           "sample_indices"]


#: the verification's statistics (shares, medians) are taken over at most this many points
SAMPLE = 4000


def sample_indices(n: int) -> np.ndarray:
    """At most ``SAMPLE`` indices out of ``n``, an even stride (deterministic; a share over 4000
    points is within about 1 % of the share over all of them)."""
    if n <= SAMPLE:
        return np.arange(n)
    return np.linspace(0, n - 1, SAMPLE).astype(np.int64)


def median_spacing(points: np.ndarray, tree: KDTreeMatcher | None = None) -> float:
    """The cloud's median point spacing (m): the median distance of up to ``SAMPLE`` of its points
    (``sample_indices``: an even stride) to their nearest other point. ``tree`` indexes ``points``
    (built here when not given); 0 for fewer than 2 points."""
    n = len(points)
    if n < 2:
        return 0.0
    if tree is None:
        from ...correspondences.kdtree import KDTreeMatcher

        tree = KDTreeMatcher(points)
    return float(np.median(tree.neighbour_spacing(points[sample_indices(n)])))


@dataclass(frozen=True, eq=False)
class VerifyContext:
    """Everything a signal may read about one pose. Shared intermediate results are cached.

    Attributes
    ----------
    source, target : Cloud
        The finest level's clouds, in their centred frames (``preprocess.CentredFrame``).
    T : (d+1, d+1) array
        The centred pose ``T_target_source`` to verify.
    cfg : ICPConfig
        The registration's configuration (``cfg.verify``: the signals' settings).
    resolution : float
        The scene's length scale (m): ``Diagnostics.resolution`` (at the target's median range).
    resolution_of : callable
        ``(points (n, d), centred target frame) -> (n,)``: the resolution at each point
        (``quality.diagnostics.resolution_model``: it grows with range for a single-viewpoint target).
    gate : float
        The distance gate (m) of the finest level (``inf`` without one).
    sensor_origin : (d,) array or None
        The target sensor's origin in the centred target frame; None when unknown.
    matcher : KDTreeMatcher
        The kd-tree of the target (shared with the diagnostics' association).
    sensor_why : str
        Why the sensor origin is what it is, when the scene profile decided it (``verify.sensor_origin:
        auto``); empty otherwise.
    source_matcher : KDTreeMatcher or None
        A kd-tree of the source's points in the centred *source* frame, when preparation built one
        (``source_tree``, which builds one otherwise).
    T_original : (d+1, d+1) array
        The pose between the original frames (for ``swap``).
    rerun : callable or None
        Thorough signals: ``(T_init_centred) -> LevelOutcome``, the same registration from
        another guess on the same prepared pair; None where it cannot run.
    swap : callable or None
        Thorough: ``(T_target_source) -> (T_source_target, converged)`` between the original
        frames, target registered onto source from the inverse of the pose; None where it
        cannot run.
    adopt : bool
        Whether a better alignment a restart finds becomes the result (a registration) or fails
        the pose (``registration.diagnose`` of a given pose).
    """

    source: Cloud
    target: Cloud
    T: np.ndarray
    cfg: ICPConfig
    resolution: float
    resolution_of: Callable[[np.ndarray], np.ndarray]
    gate: float
    sensor_origin: np.ndarray | None
    matcher: KDTreeMatcher
    T_original: np.ndarray
    source_matcher: KDTreeMatcher | None = None
    sensor_why: str = ""
    rerun: Callable[[np.ndarray], LevelOutcome] | None = None
    swap: Callable[[np.ndarray], tuple[np.ndarray, bool]] | None = None
    adopt: bool = False
    _cache: dict = field(default_factory=dict)

    def better(self) -> LevelOutcome | None:
        """A better alignment a thorough signal found (the registration then takes it), or None."""
        return self._cache.get("better")

    @property
    def sample(self) -> np.ndarray:
        """(n,) indices of the source points the statistics are taken over (``sample_indices``:
        all of them up to ``SAMPLE``, an even stride beyond)."""
        return sample_indices(len(self.source))

    def aligned_source(self) -> np.ndarray:
        """(N, d) source points at the pose, in the centred target frame."""
        if "src_t" not in self._cache:
            d = self.source.dim
            self._cache["src_t"] = self.source.points @ self.T[:d, :d].T + self.T[:d, d]
        return self._cache["src_t"]

    def aligned_sample(self) -> np.ndarray:
        """(n, d) the sampled source points (``sample``) at the pose."""
        return self.aligned_source()[self.sample]

    def source_tree(self) -> KDTreeMatcher:
        """The kd-tree of the source in its own centred frame (preparation's, else built once here)."""
        if self.source_matcher is not None:
            return self.source_matcher
        if "source_tree" not in self._cache:
            from ...correspondences.kdtree import KDTreeMatcher

            self._cache["source_tree"] = KDTreeMatcher(self.source.points, self.cfg.threads)
        return self._cache["source_tree"]

    def local_resolution(self) -> np.ndarray:
        """(n,) the resolution at each sampled aligned source point (``resolution_of``); computed once."""
        if "res" not in self._cache:
            self._cache["res"] = self.resolution_of(self.aligned_sample())
        return self._cache["res"]

    def nn_distance(self) -> np.ndarray:
        """(n,) Euclidean distance of every sampled aligned source point to its nearest target
        point (``inf`` where none is within the gate); computed once."""
        if "nn" not in self._cache:
            dist, idx = self.matcher.match(self.aligned_sample(), self.gate if np.isfinite(self.gate) else None)
            self._cache["nn"] = np.where(idx >= 0, dist, np.inf)
        return self._cache["nn"]

    def score(self, T_c: np.ndarray) -> float:
        """The tight fitness (share of the sampled source points within their resolution of the
        target) at any centred pose ``T_c``: compares restarts with the result."""
        d = self.source.dim
        q = self.source.points[self.sample] @ T_c[:d, :d].T + T_c[:d, d]
        res = self.resolution_of(q)
        dist, idx = self.matcher.match(q, float(res.max()) if res.size else self.resolution)
        return float(np.mean((idx >= 0) & (dist <= res)))


@dataclass(frozen=True)
class Signal:
    """A registered verification signal.

    Attributes
    ----------
    name, description : str
        As listed by ``registration variants``.
    order : int
        Listing and evaluation order.
    thorough : bool
        Only in ``verify.mode = "thorough"`` (it runs more registrations).
    measure : callable
        ``(VerifyContext) -> Check``.
    higher_passes : bool
        Whether larger values are the accepted side (for the studies' ROC curves).
    """

    name: str
    description: str
    order: int
    thorough: bool
    measure: Callable[[VerifyContext], Check]
    higher_passes: bool = True


SIGNALS: Registry[Signal] = Registry("verification signal", discover="registration.quality.verify.signals")


def skipped(name: str, why: str) -> Check:
    """A signal that could not run, and why."""
    return Check(name, float("nan"), float("nan"), None, f"{name} skipped: {why}")


def run_signals(ctx: VerifyContext, mode: str) -> tuple[Check, ...]:
    """Measure the signals of ``mode`` (``off``, ``cheap``, ``thorough``) at the context's pose.

    A signal that raises, or returns a non-finite value without saying it was skipped, is a
    failed check (never a pass).
    """
    if mode == "off":
        return ()
    out = []
    for sig in SIGNALS.entries():
        if sig.thorough and mode != "thorough":
            continue
        try:
            c = sig.measure(ctx)
        except Exception as exc:  # a signal that cannot be computed must not turn into a pass
            c = Check(sig.name, float("nan"), float("nan"), False,
                      f"{sig.name} could not be computed: {type(exc).__name__}: {exc}".splitlines()[0])
        if c.passed and not np.isfinite(c.value):
            c = Check(c.name, c.value, c.limit, False, f"{c.name}: the measured value is not finite")
        out.append(c)
    return tuple(out)


def combine(gates: QualityVerdict, checks: tuple[Check, ...]) -> QualityVerdict:
    """The verdict: the gates' reasons, then one reason per failed signal (skipped ones do not fail)."""
    reasons = list(gates.reasons) + [c.detail for c in checks if c.passed is False]
    return QualityVerdict(passed=not reasons, reasons=tuple(reasons))
