"""One BLAS thread inside a registration.

The loop's linear algebra is many small products ((N, 6)^T (N, 6) Gram matrices, (N, 3) @ (3, 3)
transforms). With numpy's OpenBLAS on its default thread count, its worker threads spin between
these calls and compete for the cores with the kd-tree queries (small_gicp, OpenMP) and Open3D.
Measured on this project's 2-core machine, native point-to-plane with trimming and Huber on the
simulated 64-beam pair at 0.25 m voxels (17 iterations): 174 ms with 2 BLAS threads, 95 ms with one.
The limit is applied with ``threadpoolctl`` for the duration of ``ICP.register`` only, so the
caller's own numpy keeps its settings; and only for our own loop on clouds of 20k points or more:
entering and leaving costs ~0.15 + 0.5 ms once OpenBLAS's workers exist (restoring the thread
count restarts them), a quarter of a 2D scan match, and the library backends do little BLAS work.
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
