"""One scan of a CARMEN laser log (``FLASER`` lines; Montemerlo et al., CARMEN toolkit).

``load_cloud("log.clf#N")`` reads scan N (0-based; negative counts from the end) of the log,
``load_cloud("log.clf#tT")`` the scan whose timestamp is nearest to T seconds. Logs may be stored
as ``.clf``, ``.clf.bz2`` or ``.clf.gz``. The parser, and the beam geometry a scan becomes a 2D
cloud with, are in :mod:`registration.io.scans2d`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...types import Cloud, RegistrationError
from ..scans2d import LaserScan, read_carmen, scan_to_cloud
from . import FORMATS, CloudFormat

__all__ = ["read_carmen_scan"]


def _pick(scans: list[LaserScan], path: str, selector: str) -> int:
    spec = f"{path}#{selector}"
    try:
        if selector.startswith("t"):
            ts = float(selector[1:])
            i = int(np.argmin([abs(s.timestamp - ts) for s in scans]))
        else:
            i = int(selector)
    except ValueError:
        raise RegistrationError(f"{spec}: bad scan selector {selector!r} (use #INDEX or #tTIMESTAMP)") from None
    if not -len(scans) <= i < len(scans):
        raise RegistrationError(f"{spec}: scan {i} out of range (the log has {len(scans)})")
    return i


def read_carmen_scan(path: str, selector: str | None, max_range: float = 50.0) -> Cloud:
    """Read one scan of a CARMEN log as an ordered 2D cloud.

    Parameters
    ----------
    path : str
        The log (``.clf``, ``.clf.bz2``, ``.clf.gz``).
    selector : str or None
        ``"N"`` (scan number, 0-based) or ``"tT"`` (the scan nearest to T s); required.
    max_range : float
        Ranges at or beyond this (m) are no-returns and dropped.

    Returns
    -------
    Cloud
        The scan's returns in the laser frame (m; x forward, y left), ``ordered`` with their beam
        numbers.

    Raises
    ------
    RegistrationError
        For an unreadable log, no selector, a bad selector, or a scan number out of range.
    """
    scans = read_carmen(Path(path))
    if selector is None:
        raise RegistrationError(f"{path}: a log holds {len(scans)} scans; pick one as {path}#INDEX")
    return scan_to_cloud(scans[_pick(scans, path, selector)], max_range=max_range)


FORMATS.register(CloudFormat(
    name="carmen",
    description="CARMEN laser log, one FLASER scan (Montemerlo et al., CARMEN toolkit)",
    order=80,
    suffixes=(".clf", ".clf.bz2", ".clf.gz"),
    read_path=read_carmen_scan,
    selector="#N (scan N, 0-based) or #tT (the scan nearest to T s)",
    wrappable=False,
))
