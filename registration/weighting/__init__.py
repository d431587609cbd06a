"""Weight: robust IRLS kernels (one module each, ``KERNELS``), their scale, gates and trimming.

All weights multiply; gates and trimming are 0/1 and remove pairs before the kernel weighs them.
"""

from .gates import normal_gate
from .irls import IRLS
from .kernels import KERNELS, Kernel, kernel_weights
from .scale import kernel_scale_floor, mad_scale
from .trimming import trim

__all__ = ["IRLS", "KERNELS", "Kernel", "kernel_scale_floor", "kernel_weights", "mad_scale", "normal_gate", "trim"]
