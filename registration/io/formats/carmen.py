"""One scan of a CARMEN laser log (``FLASER`` lines; Montemerlo et al., CARMEN toolkit).

``load_cloud("log.clf#N")`` reads scan N (0-based; negative counts from the end) of the log,
``load_cloud("log.clf#tT")`` the scan whose timestamp is nearest to T seconds, which must be within
one scan period (the log's median time between scans) of it. Selectors are strict: ``#``,
``#1.5``, ``#+3``, ``# 3``, ``#tnan``, ``#tinf`` and times outside the log are refused with a
one-line error naming the file. Logs may be stored as ``.clf``, ``.clf.bz2`` or ``.clf.gz``; each is
parsed once per process (and cached on disk). The parser, the selector rules and the beam geometry
a scan becomes a 2D cloud with are in :mod:`registration.io.scans2d`.
"""

from __future__ import annotations

from ...types import Cloud, RegistrationError
from ..scans2d import ParsedLog, parse_log, scan_to_cloud
from . import FORMATS, CloudFormat

__all__ = ["read_carmen_scan"]


def _pick(log: ParsedLog, path: str, selector: str) -> int:
    """The index ``0 <= i < len(log)`` that ``selector`` names (:meth:`ParsedLog.pick`)."""
    return log.pick(path, selector)


def read_carmen_scan(path: str, selector: str | None, max_range: float = 50.0) -> Cloud:
    """Read one scan of a CARMEN log as an ordered 2D cloud.

    Parameters
    ----------
    path : str
        The log (``.clf``, ``.clf.bz2``, ``.clf.gz``).
    selector : str or None
        ``"N"`` (scan number, 0-based, negative from the end) or ``"tT"`` (the scan nearest to T s,
        within one scan period); required.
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
        For an unreadable or malformed log, no selector, a bad selector, a scan number out of
        range or a time no scan is near.
    """
    log = parse_log(path)
    if selector is None:
        raise RegistrationError(f"{path}: a log holds {len(log)} scans; pick one as {path}#INDEX")
    return scan_to_cloud(log.scan(_pick(log, path, selector)), max_range=max_range)


FORMATS.register(CloudFormat(
    name="carmen",
    description="CARMEN laser log, one FLASER scan (Montemerlo et al., CARMEN toolkit)",
    order=80,
    suffixes=(".clf", ".clf.bz2", ".clf.gz"),
    read_path=read_carmen_scan,
    selector="#N (scan N, 0-based) or #tT (the scan nearest to T s)",
    wrappable=False,
))
