"""2D laser scans as CSV rows of ranges, with the beam geometry in a header line.

Format (one scan per row; the first line says how to turn ranges into points)::

    # ranges angle_min_deg=-135 angle_increment_deg=0.25 max_range=30
    1.52,1.53,1.55,...
    1.50,1.51,nan,...

``angle_min_deg`` and ``angle_increment_deg`` are required (``angle_min``/``angle_increment`` in
radians are accepted too); ``max_range`` (default inf) and ``min_range`` (default 0.01) mark
no-returns, as do empty, NaN and non-positive entries. Beam ``k`` has bearing
``angle_min + k * angle_increment`` in the sensor frame (x forward, y left), the convention of ROS
``sensor_msgs/LaserScan``. ``load_cloud("scans.csv#N")`` picks row N (0-based, negative from the
end; a plain decimal integer: ``#``, ``#1.5``, ``#+3`` are refused); a file of one row needs no
selector. The file shares ``.csv`` with plain point tables (:mod:`.text`): the ``# ranges`` first
line tells them apart.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ...types import Cloud, RegistrationError
from ..scans2d import parse_scan_index
from . import FORMATS, CloudFormat

__all__ = ["MAGIC", "is_ranges_csv", "read_ranges_csv"]

MAGIC = "# ranges"


def is_ranges_csv(path: Path) -> bool:
    """True when the file's first line starts with ``# ranges`` (False when it cannot be read)."""
    try:
        with open(path, errors="replace") as fh:
            return fh.readline().lstrip().lower().startswith(MAGIC)
    except OSError:
        return False


def _header(line: str, path: Path) -> dict:
    spec = {}
    for tok in line.strip()[len(MAGIC):].replace(",", " ").split():
        if "=" not in tok:
            raise RegistrationError(f"{path}: header entry {tok!r} is not key=value")
        k, v = tok.split("=", 1)
        try:
            spec[k.strip().lower()] = float(v)
        except ValueError:
            raise RegistrationError(f"{path}: header value {tok!r} is not a number") from None
    if "angle_min_deg" in spec:
        spec["angle_min"] = math.radians(spec.pop("angle_min_deg"))
    if "angle_increment_deg" in spec:
        spec["angle_increment"] = math.radians(spec.pop("angle_increment_deg"))
    missing = {"angle_min", "angle_increment"} - spec.keys()
    if missing:
        raise RegistrationError(
            f"{path}: header needs angle_min_deg and angle_increment_deg (missing {sorted(missing)})"
        )
    if spec["angle_increment"] == 0:
        raise RegistrationError(f"{path}: angle_increment must not be 0")
    return spec


def read_ranges_csv(path: str | Path, row: int | None = None) -> Cloud:
    """Read one scan of a ranges CSV as an ordered 2D cloud.

    Parameters
    ----------
    path : str or path-like
        The file.
    row : int, optional
        The scan's row (0-based, after the header; negative counts from the end). Required when
        the file holds several.

    Returns
    -------
    Cloud
        The scan's returns in the sensor frame (the ranges' units), ``ordered`` with their beam
        numbers.

    Raises
    ------
    RegistrationError
        For a bad header, no rows, a missing or out-of-range row, or a non-numeric range.
    """
    p = Path(path)
    lines = [ln for ln in p.read_text(errors="replace").splitlines() if ln.strip()]
    if not lines:
        raise RegistrationError(f"{p}: empty file (expected a '{MAGIC} ...' header line)")
    spec = _header(lines[0], p)
    rows = [ln for ln in lines[1:] if not ln.lstrip().startswith("#")]
    if not rows:
        raise RegistrationError(f"{p}: no scans after the header")
    if row is None:
        if len(rows) > 1:
            raise RegistrationError(f"{p}: holds {len(rows)} scans; pick one as {p}#ROW")
        row = 0
    if not -len(rows) <= row < len(rows):
        raise RegistrationError(f"{p}: scan {row} out of range (the file has {len(rows)})")
    cells = rows[row].replace(";", ",").split(",")
    try:
        r = np.array([float(c) if c.strip() else np.nan for c in cells])
    except ValueError:
        raise RegistrationError(f"{p}: row {row} has a non-numeric range") from None
    max_r = spec.get("max_range", np.inf)
    min_r = spec.get("min_range", 0.01)
    with np.errstate(invalid="ignore"):
        beams = np.flatnonzero(np.isfinite(r) & (r >= min_r) & (r < max_r))
    ang = spec["angle_min"] + beams * spec["angle_increment"]
    pts = np.column_stack([r[beams] * np.cos(ang), r[beams] * np.sin(ang)])
    return Cloud(pts, ordered=True, beam_index=beams, angle_min=spec["angle_min"],
                 angle_increment=spec["angle_increment"])


def _read(path: str, selector: str | None, max_range: float = 50.0) -> Cloud:
    """``load_cloud``'s entry: ``selector`` is the row; ``max_range`` is the file's own, not this one."""
    row = None if selector is None else parse_scan_index(selector)
    if selector is not None and row is None:  # int() would take "+3", " 3 " and "1_0"
        what = "empty scan selector" if selector == "" else f"bad scan selector {selector!r}"
        raise RegistrationError(f"{path}#{selector}: {what} (use #ROW, e.g. #0 or #-1)")
    return read_ranges_csv(Path(path), row)


FORMATS.register(CloudFormat(
    name="ranges_csv",
    description="2D laser scans as CSV rows of ranges, beam geometry in a '# ranges' first line",
    order=70,
    suffixes=(".csv",),
    read_path=_read,
    selector="#ROW (scan ROW, 0-based; needed when the file holds several)",
    sniff=is_ranges_csv,
    wrappable=False,
))
