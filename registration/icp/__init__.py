"""The ICP loop: associate -> weight -> solve -> check, over coarse-to-fine levels."""

from .loop import ICP

__all__ = ["ICP"]
