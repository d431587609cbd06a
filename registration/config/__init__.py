"""Configuration: the pydantic schema and the defaults < YAML < overrides resolution."""

from .load import load_config, resolve_config
from .schema import KERNELS, VARIANT_DEFAULTS, VARIANTS, ICPConfig, PyramidLevel, QualityGates

__all__ = [
    "ICPConfig",
    "KERNELS",
    "PyramidLevel",
    "QualityGates",
    "VARIANTS",
    "VARIANT_DEFAULTS",
    "load_config",
    "resolve_config",
]
