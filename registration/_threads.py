"""One BLAS thread inside a registration.

The loop's linear algebra is many small products ((N, 6)^T (N, 6) Gram matrices, (N, 3) @ (3, 3)
transforms). With numpy's OpenBLAS on its default thread count, its worker threads spin between
these calls and compete for the cores with the kd-tree queries (small_gicp, OpenMP) and Open3D.
The limit is applied with ``threadpoolctl`` for the duration of ``ICP.register`` only, so the
caller's own numpy keeps its settings; and only for our own loop on large clouds
(``NativeBackend.single_blas_thread_from``): entering and leaving restarts OpenBLAS's workers,
which costs more than it saves on a 2D scan, and the library backends do little BLAS work.
The measurements are in docs/measurements.md, "The loop".
"""

from __future__ import annotations

import contextlib

_controller = None


def single_blas_thread():
    """Context manager limiting BLAS libraries to one thread (a no-op without threadpoolctl)."""
    global _controller
    try:
        if _controller is None:
            from threadpoolctl import ThreadpoolController

            # created on first use, after numpy / scipy have loaded their BLAS
            _controller = ThreadpoolController()
        return _controller.limit(limits=1, user_api="blas")
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        return contextlib.nullcontext()
