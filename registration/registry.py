"""One registry per extension point: kernels, variants, backends, cloud formats.

Each extension point keeps a ``Registry`` of self-describing entries (libpointmatcher's model,
``pointmatcher/Registry.cpp``: every module says what it is and which parameters it takes). An
entry is registered once, by the module that defines it; everything else (the configuration
schema's allowed values, ``registration variants``, the CLI's help, the backends' option checks)
reads the registry. Adding a kernel, a variant, a backend or a reader is therefore one new module
in the extension point's package plus its test.

A registry may name the package whose modules define its entries (``discover=``): on first use it
imports every module of that package once, in name order, and each module registers its entries at
import time. Nothing else needs to import them, so a new module is found without editing a list.
Entries must not import heavy libraries at module level (Open3D, small_gicp): discovery imports
every module of the package.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Iterator
from typing import Generic, Protocol, TypeVar

from .types import RegistrationError

__all__ = ["Described", "Registry"]


class Described(Protocol):
    """What an entry needs: a unique ``name``, a one-line ``description`` and an ``order``.

    ``order`` sorts the entries where they are listed (allowed values, ``registration variants``);
    ties keep the registration order, which discovery makes the modules' name order.
    """

    @property
    def name(self) -> str: ...

    @property
    def description(self) -> str: ...

    @property
    def order(self) -> int: ...


E = TypeVar("E", bound=Described)


class Registry(Generic[E]):
    """Named, self-describing entries of one extension point.

    Parameters
    ----------
    kind : str
        What the entries are, for messages (``"kernel"``, ``"backend"``, ...).
    discover : str, optional
        Dotted name of the package whose modules register the entries (imported on first use).
    """

    def __init__(self, kind: str, discover: str | None = None) -> None:
        self.kind = kind
        self._discover = discover
        self._entries: dict[str, E] = {}
        self._sorted: tuple[E, ...] | None = None
        self._loaded = discover is None

    def register(self, entry: E) -> E:
        """Add ``entry`` under ``entry.name``; a second entry of the same name is an error."""
        if entry.name in self._entries:
            raise ValueError(f"{self.kind} {entry.name!r} is registered twice")
        self._entries[entry.name] = entry
        self._sorted = None
        return entry

    def _load(self) -> None:
        if self._loaded:
            return
        self._loaded = True  # set first: a module that reads the registry while it loads sees it
        assert self._discover is not None
        pkg = importlib.import_module(self._discover)
        for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
            if not info.name.startswith("_"):
                importlib.import_module(f"{self._discover}.{info.name}")

    def get(self, name: str) -> E:
        """The entry called ``name``; ``RegistrationError`` listing the choices when there is none."""
        self._load()
        try:
            return self._entries[name]
        except (KeyError, TypeError):
            raise RegistrationError(
                f"unknown {self.kind} {name!r}; choose one of {', '.join(self.names())}"
            ) from None

    def names(self) -> tuple[str, ...]:
        """Registered names, by ``order`` (then registration order)."""
        return tuple(e.name for e in self.entries())

    def entries(self) -> tuple[E, ...]:
        """Registered entries, by ``order`` (then registration order)."""
        self._load()
        if self._sorted is None:
            self._sorted = tuple(sorted(self._entries.values(), key=lambda e: e.order))  # stable
        return self._sorted

    def describe(self) -> list[tuple[str, str]]:
        """``(name, description)`` of every entry: what ``registration variants`` prints."""
        return [(e.name, e.description) for e in self.entries()]

    def __contains__(self, name: object) -> bool:
        self._load()
        try:
            return name in self._entries
        except TypeError:  # an unhashable value (a list where a name belongs) is not a name
            return False

    def __iter__(self) -> Iterator[str]:  # names, as for a dict
        return iter(self.names())

    def __len__(self) -> int:
        self._load()
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {list(self._entries)})"
