"""Files that ship inside the package: the presets, the study files and the bundled real data.

They are found through ``importlib.resources``, so a source checkout, an editable install and a
wheel installed anywhere see the same files. Layout::

    registration/resources/presets/<name>.yaml     configuration presets (``--config <name>``)
    registration/resources/studies/<name>.yaml     comparison studies (``registration study <name>``)
    registration/resources/data/...                real data with its attribution (data/README.md)

Study files name their datasets relative to their own folder (``../data/carmen-2d/aces.clf.bz2``),
so they run from wherever the package is installed.
"""

from __future__ import annotations

import os
from importlib.resources import files
from pathlib import Path

__all__ = ["data", "preset", "presets", "root", "studies", "study"]


def root() -> Path:
    """The folder holding ``presets/``, ``studies/`` and ``data/`` (a real directory on disk)."""
    return Path(str(files(__name__)))


def _named(folder: str, name: str) -> Path | None:
    p = root() / folder / f"{name}.yaml"
    return p if os.path.isfile(p) else None  # os.path: a name too long for the OS is no preset


def preset(name: str) -> Path | None:
    """The bundled preset called ``name`` (no folder, no extension), or None."""
    return _named("presets", name)


def presets() -> list[str]:
    """Names of the bundled presets, sorted."""
    return sorted(p.stem for p in (root() / "presets").glob("*.yaml"))


def study(name: str) -> Path | None:
    """The bundled study file called ``name`` (no folder, no extension), or None."""
    return _named("studies", name)


def studies() -> list[str]:
    """Names of the bundled study files, sorted."""
    return sorted(p.stem for p in (root() / "studies").glob("*.yaml"))


def data(relative: str = "") -> Path:
    """A path inside the bundled data folder (``data("carmen-2d/aces.clf.bz2")``)."""
    return root() / "data" / relative
