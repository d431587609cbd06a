"""The global-alignment contract: a search window, a method, its ranked hypotheses.

A global method looks at both clouds without an initial guess (or with a window around one) and
proposes ranked poses (``Hypothesis``). Methods are registered once in ``GLOBAL_METHODS`` by their
module in ``registration.globalreg.methods`` and describe themselves (name, dimensions, whether
their library is installed). ``registration.globalreg.pipeline`` refines the best hypotheses with
the configured ICP and lets the verification decide between them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import lie
from ..registry import Registry
from ..types import Cloud, RegistrationError

if TYPE_CHECKING:
    from ..config.schema import ICPConfig

__all__ = ["GLOBAL_METHODS", "GlobalAlignment", "GlobalMethod", "Hypothesis", "MethodOutput", "SearchWindow",
           "parse_search"]


@dataclass(frozen=True)
class SearchWindow:
    """Where the pose is looked for.

    Attributes
    ----------
    center : (d+1, d+1) array
        The guess ``T_target_source`` the window is centred on (identity for a global search).
    max_translation : float or None
        Half-width (m) of the translation window about ``center``'s translation (2D: a square in
        x and y; 3D: a ball); None = unbounded (the whole scene).
    max_rotation_deg : float
        Largest rotation (degrees) away from ``center``'s rotation; 180 = any rotation.
    """

    center: np.ndarray
    max_translation: float | None = None
    max_rotation_deg: float = 180.0

    @staticmethod
    def make(dim: int, center: np.ndarray | None = None, search: tuple[float, float] | None = None) -> SearchWindow:
        """A validated window: ``search = (max_translation m, max_rotation deg)`` about ``center``
        (identity when None); no ``search`` = the whole space."""
        T = np.eye(dim + 1) if center is None else np.asarray(center, dtype=float)
        if T.shape != (dim + 1, dim + 1) or not lie.is_rigid(T):
            raise RegistrationError(f"the search window's centre must be a rigid {dim + 1}x{dim + 1} transform")
        if search is None:
            return SearchWindow(T)
        t, r = parse_search(search)
        return SearchWindow(T, t, min(r, 180.0))

    @property
    def is_global(self) -> bool:
        """True when the window is the whole space (no translation bound, any rotation)."""
        return self.max_translation is None and self.max_rotation_deg >= 180.0

    def contains(self, T: np.ndarray) -> bool:
        """Whether the pose ``T`` lies inside the window (translation of ``center^-1 T`` in x, y
        (2D) / in norm (3D), and its rotation angle)."""
        d = T.shape[0] - 1
        delta_t = T[:d, d] - self.center[:d, d]
        if self.max_translation is not None:
            reach = np.max(np.abs(delta_t)) if d == 2 else np.linalg.norm(delta_t)
            if reach > self.max_translation * (1 + 1e-9):
                return False
        dR = self.center[:d, :d].T @ T[:d, :d]
        angle = np.degrees(lie.rotation_angle(_rotation_only(dR)))
        return bool(angle <= self.max_rotation_deg + 1e-9)

    def describe(self) -> str:
        """``whole space`` or ``±3 m / ±180 deg about the guess``."""
        if self.is_global:
            return "the whole space"
        t = "any translation" if self.max_translation is None else f"±{self.max_translation:g} m"
        return f"{t} / ±{self.max_rotation_deg:g} deg about the guess"


def parse_search(search: str | Iterable[object]) -> tuple[float, float]:
    """``(max_translation m, max_rotation deg)`` from a pair of numbers (or a ``"3,180"`` string).

    Raises
    ------
    RegistrationError
        Unless it is two numbers, the translation finite and > 0, the rotation finite and >= 0.
    """
    parts = search.split(",") if isinstance(search, str) else search
    try:
        t, r = (float(v) for v in parts)  # type: ignore[arg-type]  # what float() refuses is caught
    except (TypeError, ValueError):
        raise RegistrationError(f"search must be (max_translation m, max_rotation deg), got {search!r}") from None
    if not (np.isfinite(t) and t > 0):
        raise RegistrationError(f"search translation must be a positive number of metres, got {t}")
    if not (np.isfinite(r) and r >= 0):
        raise RegistrationError(f"search rotation must be >= 0 degrees, got {r}")
    return t, r


def _rotation_only(R: np.ndarray) -> np.ndarray:
    d = R.shape[0]
    T = np.eye(d + 1)
    T[:d, :d] = R
    return T


@dataclass(frozen=True)
class Hypothesis:
    """One pose a global method proposes.

    Attributes
    ----------
    T : (d+1, d+1) array
        ``T_target_source`` between the clouds' own frames.
    score : float
        The method's own score (higher is better; its unit is the method's: the correlative
        matcher's mean likelihood in [0, 1], the number of feature matches consistent with the
        pose for the feature methods).
    """

    T: np.ndarray
    score: float

    def to_dict(self) -> dict[str, Any]:
        return {"T": np.asarray(self.T).tolist(), "score": float(self.score)}


@dataclass(frozen=True)
class MethodOutput:
    """What a method's ``run`` returns: its hypotheses, best first, and facts for the report."""

    hypotheses: tuple[Hypothesis, ...]
    details: dict = field(default_factory=dict)


@dataclass(frozen=True)
class GlobalAlignment:
    """The outcome of ``registration.global_align``: ranked hypotheses, before any refinement.

    Attributes
    ----------
    method : str
        The global method that ran (``GLOBAL_METHODS``).
    hypotheses : tuple of Hypothesis
        Best first; empty when the method found none (too few features, no consistent matches).
    window : SearchWindow
        Where the pose was looked for; hypotheses outside it were dropped.
    time_s : float
        Wall time of the method, features included (s).
    details : dict
        The method's facts, JSON-ready (feature voxel, matches, lattice size, ...).
    """

    method: str
    hypotheses: tuple[Hypothesis, ...]
    window: SearchWindow
    time_s: float
    details: dict = field(default_factory=dict)

    @property
    def best(self) -> Hypothesis | None:
        """The first hypothesis, or None."""
        return self.hypotheses[0] if self.hypotheses else None


@dataclass(frozen=True)
class GlobalMethod:
    """A registered global method.

    Attributes
    ----------
    name, description : str
        As listed by ``registration variants``.
    order : int
        Listing order.
    dims : tuple of int
        The dimensions it handles (2, 3).
    run : callable
        ``(source, target, window, config) -> MethodOutput`` on the clouds in their own frames
        (``config.global_alignment`` holds the method's options; the verification's sensor
        origin is in ``config.verify``).
    missing : callable
        ``() -> str | None``: why the method cannot run here (a library that is not installed), or None.
    """

    name: str
    description: str
    order: int
    dims: tuple[int, ...]
    run: Callable[[Cloud, Cloud, SearchWindow, ICPConfig], MethodOutput]
    missing: Callable[[], str | None] = field(default=lambda: None)


GLOBAL_METHODS: Registry[GlobalMethod] = Registry("global method", discover="registration.globalreg.methods")
