"""2D laser scans as CSV rows of ranges, with the beam geometry in a header line.

Format (one scan per row; the first line says how to turn ranges into points)::

    # ranges angle_min_deg=-135 angle_increment_deg=0.25 max_range=30
    1.52,1.53,1.55,...
    1.50,1.51,nan,...

``angle_min_deg`` and ``angle_increment_deg`` are required (``angle_min``/``angle_increment`` in
radians are accepted too); ``max_range`` (default inf) and ``min_range`` (default 0.01) mark
no-returns, as do empty, NaN and non-positive entries. ``load_cloud("scans.csv#N")`` picks row N.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..types import Cloud, RegistrationError

MAGIC = "# ranges"


def is_ranges_csv(path: Path) -> bool:
    """True when the file's first line starts with ``# ranges``."""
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
    """Read scan ``row`` (0-based; required when the file holds several) as an ordered 2D ``Cloud``."""
    p = Path(path)
    lines = [ln for ln in p.read_text(errors="replace").splitlines() if ln.strip()]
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
