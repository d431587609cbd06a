"""Weight: robust IRLS kernels, gates and trimming. All weights multiply; gates and trimming are 0/1."""

from .gates import normal_gate
from .kernels import KERNEL_TUNING, kernel_weights, mad_scale
from .trimming import trim

__all__ = ["KERNEL_TUNING", "kernel_weights", "mad_scale", "normal_gate", "trim"]
