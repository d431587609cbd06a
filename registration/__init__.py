"""registration: rigid scan registration (ICP and its variants) for 2D laser scans and 3D clouds.

The public face: ``align`` (one call), ``ICP`` (a configured, reusable registration),
``Result`` and ``Cloud`` (the data types), ``ICPConfig`` (every option).
"""

from .api import align
from .config import ICPConfig, load_config, resolve_config
from .icp import ICP
from .types import Cloud, IterationRecord, QualityVerdict, RegistrationError, Result

__version__ = "0.1.0"

__all__ = [
    "Cloud",
    "ICP",
    "ICPConfig",
    "IterationRecord",
    "QualityVerdict",
    "RegistrationError",
    "Result",
    "align",
    "load_config",
    "resolve_config",
    "__version__",
]
