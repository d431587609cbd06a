"""Configuration: the pydantic schema and the defaults < YAML < overrides resolution."""

from .load import load_config, resolve_config, validation_message
from .schema import ICPConfig, PyramidLevel, QualityGates, recommended_defaults

__all__ = [
    "ICPConfig",
    "PyramidLevel",
    "QualityGates",
    "load_config",
    "recommended_defaults",
    "resolve_config",
    "validation_message",
]
