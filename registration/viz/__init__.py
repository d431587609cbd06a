"""Inspect a registration while it runs: the inspector protocol and its null object."""

from .inspector import Inspector, IterationState, NullInspector

__all__ = ["Inspector", "IterationState", "NullInspector"]
