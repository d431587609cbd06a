"""Resolve a configuration: variant defaults < YAML preset (or config object) < keyword overrides."""

from __future__ import annotations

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
        if "expected" in ctx:
            msg += f" (allowed: {ctx['expected']})"
        parts.append(f"{path}: {msg}")
    return f"{where}: invalid {what}: " + "; ".join(parts)


def _read_yaml(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    if not p.exists() and not p.suffix and len(p.parts) == 1:
        p = resources.preset(p.name) or p  # a bundled preset, named without folder and extension
    if not p.is_file():
        raise RegistrationError(f"{path}: config file not found")
    return read_yaml_mapping(p, "a config file must hold a mapping of option: value")


def read_yaml_mapping(p: Path, not_a_mapping: str, error: type[RegistrationError] = RegistrationError
                      ) -> dict[str, Any]:
    """The mapping a YAML file (a preset, a study file) holds; an empty file is ``{}``.

    Raises ``error`` with a one-line message naming ``p``: ``not valid YAML (...)``, or
    ``not_a_mapping`` when the document is not a mapping.
    """
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise error(f"{p}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise error(f"{p}: {not_a_mapping}")
    return data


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
    else:
        layer = _read_yaml(config)
        where = str(config)
    default = "point_to_plane" if dim == 3 else "point_to_line"
    chosen = variant or overrides.get("variant") or layer.get("variant") or default
    backend = overrides.get("backend") or layer.get("backend") or "native"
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
