"""Solve: one module per variant, each registering one ``Variant`` in ``VARIANTS``.

A variant is its solver (``residuals`` / ``linearize`` / ``step`` on fixed pairs, see
``solvers.base``), the dimensions it applies to, what it needs from preparation (target normals,
covariances of both clouds) and the options a user who names only the variant gets. The
configuration schema's allowed ``variant`` values, ``registration variants``, the loop's dimension
check and the backends' option checks all read this registry.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from ..registry import Registry
from .base import Pairs, Solver, Truncation, make_pairs, solve_increment
from .prior import make_prior

__all__ = ["VARIANTS", "Pairs", "Solver", "Truncation", "Variant", "make_pairs", "make_prior", "solve_increment"]


@dataclass(frozen=True)
class Variant:
    """One ICP variant (an error metric and its solver).

    Attributes
    ----------
    name : str
        The configuration's ``variant`` value.
    description : str
        The metric, in one line.
    solver : callable
        ``() -> Solver``: a fresh, stateless solver (its ``needs_normals`` / ``needs_covariances``
        say what preparation it needs).
    dims : tuple of int
        The spatial dimensions (2, 3) the metric applies to.
    defaults : mapping
        The recommended options when a user names only this variant (why: docs/measurements.md).
    reference : str
        The paper the metric and its solver follow.
    order : int
        Listing order.
    """

    name: str
    description: str
    solver: Callable[[], Solver]
    dims: tuple[int, ...]
    defaults: Mapping[str, Any] = field(default_factory=dict)
    reference: str = ""
    order: int = 100


VARIANTS: Registry[Variant] = Registry("variant", discover=__name__)
