"""Resolve a configuration: variant defaults < YAML preset (or config object) < keyword overrides."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from .. import resources
from ..types import RegistrationError
from .schema import ICPConfig, recommended_defaults


def validation_message(err: ValidationError, where: str, what: str = "configuration") -> str:
    """One line naming every error of a pydantic validation with its key path.

    ``"<where>: invalid <what>: datasets.1.voxel_size: Input should be a valid number; ..."``;
    an unknown key reads ``unknown key``, a value outside a choice lists the allowed ones.
    """
    parts = []
    for e in err.errors():
        path = ".".join(str(p) for p in e["loc"]) or "(root)"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        ctx = e.get("ctx") or {}
        if "expected" in ctx and str(ctx["expected"]) not in msg:
            msg += f" (allowed: {ctx['expected']})"
        parts.append(f"{path}: {msg}")
    return f"{where}: invalid {what}: " + "; ".join(parts)


def _read_yaml(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    if not os.path.exists(p) and not p.suffix and len(p.parts) == 1:
        p = resources.preset(p.name) or p  # a bundled preset, named without folder and extension
    if not os.path.exists(p):  # (os.path: a name too long for the OS is "not found", not an exception)
        raise RegistrationError(f"{str(path)[:200]}: config file not found")
    from ..io.limits import check_regular_file  # a FIFO or a device would block or never end

    check_regular_file(p, str(path))
    return read_yaml_mapping(p, "a config file must hold a mapping of option: value")


def read_yaml_mapping(p: Path, not_a_mapping: str, error: type[RegistrationError] = RegistrationError
                      ) -> dict[str, Any]:
    """The mapping a YAML file (a preset, a study file) holds; an empty file is ``{}``.

    Raises ``error`` with a one-line message naming ``p``: ``not valid YAML (...)``, or
    ``not_a_mapping`` when the document is not a mapping.
    """
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise error(f"{p}: cannot read ({exc.strerror or exc})") from None
    if len(raw) > MAX_YAML_BYTES:
        raise error(f"{p}: {len(raw):,} bytes; a config or study file is at most {MAX_YAML_BYTES:,}")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise error(f"{p}: not a text file (not UTF-8); a YAML file of option: value lines is expected") from None
    try:
        loader = yaml.SafeLoader(text)  # one parse: the node graph is measured, then built
        try:
            node = loader.get_single_node()
            _check_expansion(node, p, error)
            data = None if node is None else loader.construct_document(node)
        finally:
            loader.dispose()
    except yaml.YAMLError as exc:
        raise error(f"{p}: not valid YAML ({str(exc).splitlines()[0]})") from None
    except RecursionError:
        raise error(f"{p}: nested too deeply to be a config or study file") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise error(f"{p}: {not_a_mapping}")
    try:
        _check_keys(data, p, error, ())
    except RecursionError:
        raise error(f"{p}: nested too deeply to be a config or study file") from None
    return data


MAX_YAML_BYTES = 4_000_000
"""Largest config or study file read (bytes); ours are a few kB."""
MAX_YAML_NODES = 200_000
"""Largest number of values a YAML document may expand to once its aliases are followed."""


def _yaml_children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.MappingNode):
        return [x for kv in node.value for x in kv]
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    return []


def _check_expansion(root: yaml.Node | None, p: Path, error: type[RegistrationError]) -> None:
    """Refuse a document that expands past :data:`MAX_YAML_NODES` values, or refers to itself.

    PyYAML builds a "billion laughs" document cheaply -- every alias is the same Python object --
    and what explodes is anything that walks the result as a tree (validation, the studies' spec
    hashes, JSON): 9 levels of 9 aliases are 9^9 values. The node graph is measured before
    anything is built: the expanded size of every node once (by identity), with an explicit
    stack; a node that is its own ancestor (``&a [*a]``) is a cycle.
    """
    if root is None:
        return
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, closing = stack.pop()
        nid = id(node)
        if closing:
            open_nodes.discard(nid)
            sizes[nid] = 1 + sum(sizes[id(c)] for c in _yaml_children(node))
            if sizes[nid] > MAX_YAML_NODES:
                raise error(f"{p}: expands to more than {MAX_YAML_NODES:,} values through its aliases "
                            f"(an alias bomb?); refused")
            continue
        if nid in sizes:
            continue
        if nid in open_nodes:
            raise error(f"{p}: a YAML alias refers to its own anchor (a recursive document); refused")
        open_nodes.add(nid)
        stack.append((node, True))
        stack.extend((c, False) for c in _yaml_children(node) if id(c) not in sizes)


def _check_keys(data: object, p: Path, error: type[RegistrationError], where: tuple) -> None:
    """Every mapping key is a string (``1:``, ``null:`` or ``[a]:`` keys are refused with their path)."""
    if isinstance(data, dict):
        for k, v in data.items():
            if not isinstance(k, str):
                at = ".".join(map(str, where)) or "(top level)"
                raise error(f"{p}: key {k!r} ({type(k).__name__}) under {at}: option names are strings")
            _check_keys(v, p, error, (*where, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            _check_keys(v, p, error, (*where, i))


def load_config(path: str | Path) -> ICPConfig:
    """Load and validate a YAML preset (with the defaults of the variant it names)."""
    return resolve_config(config=path)


def resolve_config(
    variant: str | None = None, config: str | Path | ICPConfig | dict | None = None, *, dim: int | None = None,
    **overrides: Any,
) -> ICPConfig:
    """Build the effective configuration.

    Precedence, lowest first: the schema defaults, the recommended defaults of the chosen
    variant on the chosen backend (``recommended_defaults``: the backend's, else the variant's),
    the YAML file / config object / dict, then ``overrides``.
    The variant is ``variant`` if given, else the one the config names, else the data's default:
    point-to-line for 2D (``dim=2`` or unknown), point-to-plane for 3D (``dim=3``).

    Raises
    ------
    RegistrationError
        With the key's path and the allowed values when something does not validate.
    """
    where = "config"
    if config is None:
        layer: dict = {}
    elif isinstance(config, ICPConfig):
        layer = config.model_dump(exclude_unset=True)
        where = "config object"
    elif isinstance(config, dict):
        layer = dict(config)
    elif isinstance(config, (str, os.PathLike)):
        layer = _read_yaml(config)
        where = str(config)
    else:
        raise RegistrationError(f"config: expected a preset name, a YAML path, an ICPConfig or a dict, got "
                                f"{type(config).__name__}")
    default = "point_to_plane" if dim == 3 else "point_to_line"
    chosen = variant or overrides.get("variant") or layer.get("variant") or default
    backend = overrides.get("backend") or layer.get("backend") or "native"
    for key, value in (("variant", chosen), ("backend", backend)):
        if not isinstance(value, str):  # a list or mapping where a name belongs cannot key the defaults
            raise RegistrationError(f"{where}: invalid configuration: {key}: expected a name, "
                                    f"got {type(value).__name__} {value!r:.60}")
    merged: dict = {}
    merged.update(recommended_defaults(backend, chosen))
    merged.update(layer)
    where_over = "options" if not layer else where
    for k, v in overrides.items():
        # nested sections (quality, verify): an override changes the keys it names, not the whole section
        if isinstance(v, Mapping) and isinstance(merged.get(k), Mapping):
            merged[k] = {**merged[k], **v}
        else:
            merged[k] = v
    merged["variant"] = chosen
    # a kernel switched off by a later layer must not keep an earlier layer's scale
    if merged.get("kernel") == "none" and "kernel_scale" not in layer and "kernel_scale" not in overrides:
        merged.pop("kernel_scale", None)
    try:
        return ICPConfig(**merged)
    except ValidationError as exc:
        raise RegistrationError(validation_message(exc, where_over)) from None
