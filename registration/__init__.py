"""registration: rigid scan registration (ICP and its variants) for 2D laser scans and 3D clouds.

The public face: ``align`` (one call), ``diagnose`` (our quality report of any pose),
``global_align`` (ranked pose hypotheses with no initial guess), ``ICP`` (a
configured, reusable registration), ``Result`` / ``Diagnostics`` and ``Cloud`` (the data types),
``ICPConfig`` (every option), and ``registration.io`` (reading and writing clouds and logs).
"""

from . import io, lie
from .api import align, diagnose, global_align
from .config import ICPConfig, load_config, resolve_config
from .globalreg.base import GlobalAlignment, Hypothesis, SearchWindow
from .icp.loop import ICP
from .types import (
    Cloud,
    Diagnostics,
    GlobalReport,
    IterationRecord,
    QualityVerdict,
    RegistrationError,
    Result,
    StopReason,
)

__version__ = "0.1.0"

__all__ = [
    "Cloud",
    "Diagnostics",
    "GlobalAlignment",
    "GlobalReport",
    "Hypothesis",
    "ICP",
    "ICPConfig",
    "IterationRecord",
    "QualityVerdict",
    "RegistrationError",
    "Result",
    "SearchWindow",
    "StopReason",
    "align",
    "diagnose",
    "global_align",
    "io",
    "lie",
    "load_config",
    "resolve_config",
    "__version__",
]
