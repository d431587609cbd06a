"""The compiled core, ``registration._core`` (C++17, nanobind; sources in ``src/core``).

It runs a whole pyramid level of our loop in one call, and the preparation (voxels, Morton
order, normals). The numpy code stays the reference implementation and the fallback:

* ``REGISTRATION_PURE_PYTHON=1`` forces the numpy code (read at every registration, so a test
  can switch it);
* where the extension was not built (no compiler at install time) the numpy code runs, and
  ``registration --version`` says so.

``REGISTRATION_CORE_PATH`` (developers only) loads ``_core`` from a build folder instead of the
installed package, so that several builds can be tested side by side.
"""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

import numpy as np

__all__ = ["PURE_ENV", "c_array", "core", "forced_pure", "status", "threads_arg"]

PURE_ENV = "REGISTRATION_PURE_PYTHON"
DEV_ENV = "REGISTRATION_CORE_PATH"
#: the ``_core.ABI`` this Python code calls; an older build is not used
ABI = 1

_loaded: tuple[ModuleType | None, str] | None = None


def _import() -> tuple[ModuleType | None, str]:
    folder = os.environ.get(DEV_ENV)
    try:
        if folder:
            for suffix in importlib.machinery.EXTENSION_SUFFIXES:
                path = Path(folder) / f"_core{suffix}"
                if path.is_file():
                    spec = importlib.util.spec_from_file_location("registration._core", path)
                    assert spec is not None and spec.loader is not None
                    mod = importlib.util.module_from_spec(spec)
                    sys.modules["registration._core"] = mod
                    spec.loader.exec_module(mod)
                    break
            else:
                return None, f"not found in {DEV_ENV}={folder}"
        else:
            # by name, not ``from . import _core``: this module must not import its own package
            mod = importlib.import_module(f"{__package__}._core")
    except ImportError as exc:
        return None, f"not built ({exc})"
    if getattr(mod, "ABI", None) != ABI:
        return None, f"built for ABI {getattr(mod, 'ABI', None)}, this code needs {ABI}: reinstall"
    return mod, "compiled core"


def forced_pure() -> bool:
    """Whether ``REGISTRATION_PURE_PYTHON`` asks for the numpy code (any value but empty or ``0``)."""
    return os.environ.get(PURE_ENV, "") not in ("", "0")


def c_array(a: np.ndarray) -> np.ndarray:
    """``a`` as the C-contiguous float64 array the core's functions take (no copy when it is one)."""
    return np.ascontiguousarray(a, dtype=np.float64)


def threads_arg(threads: int | None) -> int:
    """A thread count as the core takes it: ``threads``, or 0 for None (the core's measured default)."""
    return 0 if threads is None else int(threads)


def core() -> ModuleType | None:
    """The ``_core`` module, or None when it is switched off (``REGISTRATION_PURE_PYTHON``) or not built."""
    global _loaded
    if forced_pure():
        return None
    if _loaded is None:
        _loaded = _import()
    return _loaded[0]


def status() -> str:
    """One line for ``--version`` and reports: which implementation a registration runs."""
    if forced_pure():
        return f"numpy loop ({PURE_ENV}=1)"
    core()
    assert _loaded is not None
    return _loaded[1] if _loaded[0] is not None else f"numpy loop: the compiled core is {_loaded[1]}"
