"""CARMEN laser logs (``.clf``, ``.clf.bz2``, ``.clf.gz``) and relation files (``.relations``).

CARMEN ``FLASER`` line (Montemerlo et al., CARMEN robot navigation toolkit)::

    FLASER n r_1 ... r_n  x y theta  odom_x odom_y odom_theta  ipc_timestamp hostname logger_timestamp

``x y theta`` is the laser's pose, ``odom_*`` the robot's odometry pose (metres, radians, world
frame). Beams: ``n`` readings over ``fov`` (default 180 deg), the first at ``-fov/2``
(x forward, y left), ``angle_increment = fov / n`` (CARMEN's convention for front lasers: 180 beams
at 1 deg). Ranges at or beyond ``max_range`` are no-returns.

Malformed lines. A ``FLASER`` line with 0 beams (a laser that returned nothing; real logs can hold
them) is skipped and counted (:attr:`ParsedLog.skipped_empty`): it is no scan, so it has no index
and no ``#tT`` selector finds it. Every other defect is a one-line ``RegistrationError`` naming the
file and line (``log.clf:17: ...``): a beam count that is not a whole number or is negative, too few
fields for the beam count, a field that is not a number (any but the hostname), or a pose or IPC
timestamp that is NaN or infinite. Ranges may be NaN or inf (no-returns; :func:`scan_to_cloud` drops them).

Parsing once. A log is parsed once per process (an in-memory cache keyed by the resolved path,
size, modification time and field of view), and the parsed arrays are kept on disk as ``.npz`` in
``$REGISTRATION_CACHE/logs/`` (default ``$XDG_CACHE_HOME/registration/logs/``, i.e.
``~/.cache/registration/logs/``), so another process loads them instead of decompressing and
parsing the log again (Intel log, 13631 scans: 0.54 s to read and parse, 0.015 s to load, in a
fresh process each; the file is 20 MB, uncompressed because ``savez_compressed`` took 0.65 s to
write and 0.05 s to load). Logs that parse in under 0.05 s are not written to disk.
``REGISTRATION_CACHE=off`` turns the disk cache off. A cache file is written atomically, checked
against its key and its zip checksums when read, and ignored (then rewritten) when it is corrupt,
truncated or foreign; an unwritable cache folder is skipped silently. The cached scans share
read-only arrays: copy a scan's ``ranges`` before changing them.

Relations file (Kümmerle et al., *On measuring the accuracy of SLAM algorithms*, 2009)::

    t1 t2 dx dy dz droll dpitch dyaw

the pose of the scan at ``t2`` in the frame of the scan at ``t1``.
"""

from __future__ import annotations

import glob
import hashlib
import math
import os
import re
import stat
import tempfile
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import lie
from ..types import Cloud, RegistrationError

__all__ = [
    "LaserScan",
    "ParsedLog",
    "Relation",
    "log_odometry_guess",
    "odometry_T_target_source",
    "parse_log",
    "parse_scan_index",
    "read_carmen",
    "read_relations",
    "scan_to_cloud",
]


@dataclass(frozen=True)
class LaserScan:
    """One 2D laser scan of a log.

    Attributes
    ----------
    ranges : (n,) array
        Range of each beam (m).
    angle_min, angle_increment : float
        Bearing of beam 0 and the step between beams (rad), sensor frame.
    laser_pose, odom_pose : (3,) arrays
        ``(x, y, theta)`` in the log's world frame (m, rad).
    timestamp : float
        The IPC timestamp (s); relations refer to it.
    index : int
        Position of the scan in the log (0-based, FLASER lines only).
    """

    ranges: np.ndarray
    angle_min: float
    angle_increment: float
    laser_pose: np.ndarray
    odom_pose: np.ndarray
    timestamp: float
    index: int

    @property
    def T_world_laser(self) -> np.ndarray:
        """(3, 3) SE(2) pose of the laser in the world frame."""
        return lie.from_xytheta(*self.laser_pose)


@dataclass(frozen=True)
class Relation:
    """A reference relative pose: ``T_t1_t2`` is the pose of the scan at ``t2`` in the frame at ``t1``."""

    t1: float
    t2: float
    T_t1_t2: np.ndarray


def odometry_T_target_source(source: LaserScan, target: LaserScan) -> np.ndarray:
    """The odometry's ``T_target_source``: points of the source scan's laser frame into the target's.

    ``T_world_laser(target)^-1 @ T_world_laser(source)`` from the logged laser poses; the initial
    guess of :func:`registration.evaluation.evaluate_relations` and of :func:`log_odometry_guess`.

    Returns
    -------
    (3, 3) array
        SE(2) transform (m, rad).
    """
    return lie.inverse(target.T_world_laser) @ source.T_world_laser


# ----------------------------------------------------------------------------------------------
# parsing


@dataclass(frozen=True, eq=False)
class ParsedLog:
    """Every ``FLASER`` scan of a log as flat arrays (what is cached), with scans built on demand.

    Attributes
    ----------
    ranges : (R,) float64 array
        All beams of all scans, scan after scan (m); read-only.
    offsets : (N + 1,) int64 array
        Scan ``i``'s ranges are ``ranges[offsets[i]:offsets[i + 1]]``.
    poses : (N, 6) float64 array
        ``x y theta`` of the laser, then of the odometry, per scan (m, rad, world frame); read-only.
    timestamps : (N,) float64 array
        IPC timestamps (s); read-only.
    fov_deg : float
        The field of view the beam bearings are computed with (deg).
    skipped_empty : int
        ``FLASER`` lines with 0 beams, skipped.
    """

    ranges: np.ndarray
    offsets: np.ndarray
    poses: np.ndarray
    timestamps: np.ndarray
    fov_deg: float
    skipped_empty: int = 0
    _scans: list[LaserScan] = field(default_factory=list, repr=False)

    def __len__(self) -> int:
        return int(self.timestamps.size)

    def scan(self, i: int) -> LaserScan:
        """Scan ``i`` (0-based; negative counts from the end); builds only that one when needed."""
        if self._scans:
            return self._scans[i]
        k = range(len(self))[i]  # IndexError when out of range, as a list would
        return self._build(range(k, k + 1))[0]

    def scans(self) -> list[LaserScan]:
        """Every scan, built once (the list is this log's own: copy it before changing it)."""
        if not self._scans:
            self._scans.extend(self._build(range(len(self))))
        return self._scans

    def _build(self, which: range) -> list[LaserScan]:
        # the same arithmetic as the per-line parser always had, so bearings stay bit-identical
        fov = np.deg2rad(self.fov_deg)
        amin = -fov / 2.0
        off, poses, ts = self.offsets.tolist(), self.poses, self.timestamps.tolist()
        return [
            LaserScan(
                ranges=self.ranges[off[i] : off[i + 1]],
                angle_min=amin,
                angle_increment=fov / (off[i + 1] - off[i]),
                laser_pose=poses[i, :3],
                odom_pose=poses[i, 3:],
                timestamp=ts[i],
                index=i,
            )
            for i in which
        ]

    @property
    def period(self) -> float:
        """The median time between consecutive scans (s); 0 for a log of one scan."""
        if len(self) < 2:
            return 0.0
        return float(np.median(np.diff(np.sort(self.timestamps))))

    def pick(self, path: str | os.PathLike, selector: str) -> int:
        """The scan a ``#`` selector names: ``N`` (0-based, negative from the end) or ``tT``.

        ``tT`` picks the scan nearest to ``T`` s, which must be finite and within one scan period
        (:attr:`period`) of it.

        Returns
        -------
        int
            The scan's index, ``0 <= i < len(self)``.

        Raises
        ------
        RegistrationError
            For an empty or malformed selector, an index out of range, or a time that is not
            finite or farther than one period from every scan; the message names the file.
        """
        spec = f"{path}#{selector}"
        n = len(self)
        if selector.startswith("t"):
            ts = _parse_time(selector[1:])
            if ts is None:
                raise RegistrationError(f"{spec}: bad scan time {selector[1:]!r} (use #tSECONDS, e.g. "
                                        f"#t{self.timestamps[0]:.6f})")
            span = f"the log's scans span {self.timestamps.min():.6f} .. {self.timestamps.max():.6f} s"
            if not math.isfinite(ts):
                raise RegistrationError(f"{spec}: time {ts} s is not finite ({span})")
            gaps = np.abs(self.timestamps - ts)
            i = int(np.argmin(gaps))
            if gaps[i] > self.period:
                raise RegistrationError(
                    f"{spec}: no scan within one scan period ({self.period:.6g} s, the median time between "
                    f"scans) of t={ts:.6f} s ({span})")
            return i
        if selector == "":
            raise RegistrationError(f"{spec}: empty scan selector (use #INDEX or #tTIMESTAMP)")
        i_or_none = parse_scan_index(selector)
        if i_or_none is None:
            raise RegistrationError(f"{spec}: bad scan selector {selector!r} (use #INDEX, e.g. #0 or #-1, or "
                                    "#tTIMESTAMP)")
        if not -n <= i_or_none < n:
            raise RegistrationError(f"{spec}: scan {i_or_none} out of range (the log has {n})")
        return i_or_none % n


_INDEX = re.compile(r"-?[0-9]+")
_TIME = re.compile(r"[-+]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?|nan|inf|infinity)", re.IGNORECASE)


def parse_scan_index(selector: str) -> int | None:
    """``"12"`` / ``"-1"`` as an int; None for anything else (``""``, ``"+3"``, ``" 3"``, ``"1.5"``, ``"1_0"``).

    Stricter than ``int()``, which takes signs, spaces and underscores: a selector is a plain
    decimal integer or a mistake.
    """
    return int(selector) if _INDEX.fullmatch(selector) else None


def _parse_time(text: str) -> float | None:
    """A decimal number (``nan`` / ``inf`` included, refused later by name) or None."""
    return float(text) if _TIME.fullmatch(text) else None


def _decompressed(p: Path, path: str | os.PathLike) -> bytes:
    """The whole log's bytes, decompressed by suffix as a stream within the readers' byte budget
    (:mod:`registration.io.limits`: a bzip2 bomb named ``.clf.bz2`` is abandoned at the limit)."""
    from .limits import read_capped

    suffix = p.suffix.lower()
    try:
        return read_capped(p, str(path), suffix if suffix in (".bz2", ".gz") else None)
    except MemoryError:
        raise RegistrationError(f"{path}: out of memory while reading the log") from None


def _beam_count(raw: bytes, path: str | os.PathLike, lineno: int) -> int:
    """The ``n`` of a ``FLASER n ...`` line (0 allowed); a one-line error when it is no count."""
    head = raw.split(None, 2)
    if len(head) < 2:
        raise RegistrationError(f"{path}:{lineno}: malformed FLASER line (no beam count)")
    text = head[1].decode("utf-8", errors="replace")
    if _INDEX.fullmatch(text) is None:
        raise RegistrationError(f"{path}:{lineno}: malformed FLASER line (beam count {text!r} is not a "
                                "whole number)")
    n = int(text)
    if n < 0:
        raise RegistrationError(f"{path}:{lineno}: malformed FLASER line (negative beam count {n})")
    if n > len(raw) // 2:  # each range takes at least a digit and a separator
        raise RegistrationError(f"{path}:{lineno}: malformed FLASER line (beam count {n} for a line of "
                                f"{len(raw)} bytes)")
    return n


def _parse_flaser(data: bytes, path: str | os.PathLike, fov_deg: float) -> ParsedLog:
    """Parse the ``FLASER`` lines of a log's bytes (see the module docstring for bad lines).

    The numbers of all lines of one beam count are converted by one ``np.loadtxt`` call (numpy's
    C parser); only when it fails are the lines parsed one by one, to name the culprit.
    """
    lines: list[bytes] = []
    linenos: list[int] = []
    counts: list[int] = []
    skipped = 0
    # bytes.splitlines splits on \n, \r and \r\n, as text-mode reading (the line numbers) does
    for lineno, raw in enumerate(data.splitlines(), 1):
        if not raw.startswith(b"FLASER"):
            continue
        n = _beam_count(raw, path, lineno)
        if n == 0:
            skipped += 1
            continue
        lines.append(raw)
        linenos.append(lineno)
        counts.append(n)
    if not counts:
        extra = f" ({skipped} with 0 beams skipped)" if skipped else ""
        raise RegistrationError(f"{path}: no FLASER scans found{extra}")
    cnt = np.asarray(counts, dtype=np.int64)
    offsets = np.zeros(cnt.size + 1, dtype=np.int64)
    np.cumsum(cnt, out=offsets[1:])
    ranges = np.empty(int(offsets[-1]))
    tail = np.empty((cnt.size, 7))  # laser pose, odometry pose, ipc timestamp
    for n in np.unique(cnt).tolist():
        rows = np.flatnonzero(cnt == n)
        group = lines if rows.size == cnt.size else [lines[i] for i in rows.tolist()]
        # columns: the ranges, both poses, the ipc timestamp and (past the hostname) the logger
        # timestamp, so a line short of any field fails here
        try:
            vals = np.loadtxt(group, dtype=float, comments=None, usecols=[*range(2, n + 9), n + 10], ndmin=2)
        except ValueError as exc:
            _raise_bad_line(group, n, [linenos[i] for i in rows.tolist()], path)
            raise RegistrationError(f"{path}: malformed FLASER line ({' '.join(str(exc).split())})") from None
        if rows.size == cnt.size:
            ranges[:] = vals[:, :n].reshape(-1)
        else:
            ranges[offsets[rows][:, None] + np.arange(n)] = vals[:, :n]
        tail[rows] = vals[:, n : n + 7]
    bad = ~np.isfinite(tail).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        what = "timestamp" if np.isfinite(tail[k, :6]).all() else "pose"
        raise RegistrationError(f"{path}:{linenos[k]}: malformed FLASER line (the {what} is not finite: "
                                f"{' '.join(str(v) for v in tail[k])})")
    return _frozen(ParsedLog(ranges=ranges, offsets=offsets, poses=tail[:, :6].copy(), timestamps=tail[:, 6].copy(),
                             fov_deg=float(fov_deg), skipped_empty=skipped))


def _raise_bad_line(group: list[bytes], n: int, linenos: list[int], path: str | os.PathLike) -> None:
    """Raise the error of the first line of ``group`` (``n`` beams each) that does not parse."""
    for raw, lineno in zip(group, linenos, strict=True):
        parts = raw.decode("utf-8", errors="replace").split()
        if len(parts) < n + 11:
            raise RegistrationError(f"{path}:{lineno}: malformed FLASER line (too few fields: {len(parts)} for "
                                    f"{n} beams, expected {n + 11})")
        for tok in [*parts[2 : n + 9], parts[n + 10]]:
            try:
                float(tok)
            except ValueError:
                raise RegistrationError(f"{path}:{lineno}: malformed FLASER line ({tok!r} is not a number)"
                                        ) from None


def _frozen(log: ParsedLog) -> ParsedLog:
    """Mark the arrays read-only: every caller shares them through the caches."""
    for a in (log.ranges, log.offsets, log.poses, log.timestamps):
        a.flags.writeable = False
    return log


# ----------------------------------------------------------------------------------------------
# the caches

_CACHE_FORMAT = "registration-carmen-log-v1"  # bump when the parser's output changes
_MEMORY: OrderedDict[tuple, ParsedLog] = OrderedDict()
_MEMORY_SIZE = 4  # logs kept in memory (the Intel log is ~25 MB parsed)
# Logs that parse faster than this are not written to disk: loading would save nothing worth a
# file, and test suites' temporary logs would otherwise litter the cache folder.
_CACHE_MIN_SECONDS = 0.05


def _cache_dir() -> Path | None:
    """Where parsed logs are kept on disk; None when the disk cache is off."""
    root = os.environ.get("REGISTRATION_CACHE", "")
    if root.strip().lower() == "off":
        return None
    if root:
        return Path(root) / "logs"
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    try:
        base = Path(xdg) if xdg else Path.home() / ".cache"
    except RuntimeError:  # no home folder
        return None
    return base / "registration" / "logs"


def _cache_file(folder: Path, key: str, resolved: Path, fov_deg: float) -> Path:
    # the log's name and a hash of its path and field of view, then a hash of the whole key: the
    # stale files of a changed log share the prefix and are removed when the new one is written
    where = hashlib.sha256(f"{resolved}\0{fov_deg!r}".encode()).hexdigest()[:12]
    what = hashlib.sha256(key.encode()).hexdigest()[:16]
    return folder / f"{resolved.name}-{where}-{what}.npz"


def _load_cached(file: Path, key: str) -> ParsedLog | None:
    """The parsed log from ``file`` if it is whole and made for ``key``; None for anything else."""
    try:
        with np.load(file, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            ranges, offsets, poses, ts = z["ranges"], z["offsets"], z["poses"], z["timestamps"]
            fov, skipped = float(z["fov_deg"]), int(z["skipped_empty"])
    except Exception:  # noqa: BLE001 -- a foreign or broken file may raise anything: it is a miss
        return None
    n = ts.shape[0] if ts.ndim == 1 else -1
    ok = (
        ranges.dtype == np.float64 and ranges.ndim == 1
        and poses.dtype == np.float64 and poses.shape == (n, 6)
        and ts.dtype == np.float64 and n >= 1
        and offsets.dtype == np.int64 and offsets.shape == (n + 1,)
        and offsets[0] == 0 and offsets[-1] == ranges.size and bool((np.diff(offsets) > 0).all())
        and bool(np.isfinite(poses).all() and np.isfinite(ts).all())
    )
    if not ok:
        return None
    return _frozen(ParsedLog(ranges=ranges, offsets=offsets, poses=poses, timestamps=ts, fov_deg=fov,
                             skipped_empty=skipped))


def _store_cached(file: Path, key: str, log: ParsedLog) -> None:
    """Write atomically (temporary file, then rename); any failure leaves no file and no error."""
    tmp = None
    try:
        file.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=file.parent, prefix=f".{file.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            # uncompressed: loading is the point, and zlib would cost more than it saves
            np.savez(fh, key=np.array(key), ranges=log.ranges, offsets=log.offsets, poses=log.poses,
                     timestamps=log.timestamps, fov_deg=np.array(log.fov_deg),
                     skipped_empty=np.array(log.skipped_empty))
        # no fsync: a file torn by a crash fails its checks on the next read and is rewritten
        os.replace(tmp, file)
        tmp = None
        prefix = file.name.rsplit("-", 1)[0] + "-"
        for stale in file.parent.glob(f"{glob.escape(prefix)}*.npz"):
            if stale != file:
                stale.unlink(missing_ok=True)
    except OSError:
        pass
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)


def parse_log(path: str | os.PathLike, fov_deg: float = 180.0) -> ParsedLog:
    """The parsed ``FLASER`` scans of a CARMEN log, from the caches when they hold it.

    Parameters
    ----------
    path : str or path-like
        The log (``.clf``, ``.clf.bz2``, ``.clf.gz``).
    fov_deg : float
        Field of view the beams span (deg).

    Returns
    -------
    ParsedLog
        Shared with every other caller in this process: its arrays are read-only.

    Raises
    ------
    RegistrationError
        When the file is missing, unreadable (corrupt compression) or holds a malformed or no
        valid FLASER line; the message names the file and the first bad line.
    """
    p = Path(path)
    try:
        resolved = p.resolve()
        st = resolved.stat()
    except FileNotFoundError:
        raise RegistrationError(f"{path}: no such file") from None
    except OSError as exc:
        raise RegistrationError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):  # a folder, or a FIFO that would block the read
        raise RegistrationError(f"{path}: not a regular file")
    mem_key = (str(resolved), st.st_size, st.st_mtime_ns, float(fov_deg))
    log = _MEMORY.get(mem_key)
    if log is not None:
        _MEMORY.move_to_end(mem_key)
        return log
    key = "\0".join([_CACHE_FORMAT, *map(repr, mem_key)])
    folder = _cache_dir()
    file = _cache_file(folder, key, resolved, float(fov_deg)) if folder is not None else None
    log = _load_cached(file, key) if file is not None and file.is_file() else None
    if log is None:
        t0 = time.perf_counter()
        log = _parse_flaser(_decompressed(p, path), path, fov_deg)
        if file is not None and time.perf_counter() - t0 >= _CACHE_MIN_SECONDS:
            _store_cached(file, key, log)
    _MEMORY[mem_key] = log
    while len(_MEMORY) > _MEMORY_SIZE:
        _MEMORY.popitem(last=False)
    return log


def read_carmen(path: str | os.PathLike, fov_deg: float = 180.0) -> list[LaserScan]:
    """Read every ``FLASER`` scan of a CARMEN log (parsed once per process, see :func:`parse_log`).

    Returns
    -------
    list of LaserScan
        A new list each call; the scans in it are shared and their arrays read-only.

    Raises
    ------
    RegistrationError
        When the file is missing, unreadable (corrupt compression) or holds a malformed or no
        valid FLASER line; the message names the file and the first bad line.
    """
    return list(parse_log(path, fov_deg).scans())


def log_odometry_guess(source_spec: str, target_spec: str) -> tuple[np.ndarray, str] | None:
    """The log's odometry as the initial ``T_target_source`` when both specs are scans of one log.

    Parameters
    ----------
    source_spec, target_spec : str
        ``load_cloud`` specs, e.g. ``"intel.clf.bz2#5000"`` and ``"intel.clf.bz2#4970"`` (``#N``
        or ``#tT`` selectors).

    Returns
    -------
    ((3, 3) array, str) or None
        :func:`odometry_T_target_source` of the two scans (points of the source scan's laser frame
        into the target's; m, rad) and a one-line description of it; None when the specs are not
        two scans of the same CARMEN log, or when a selector or the log is bad (``load_cloud``
        reports those).
    """
    from .clouds import _split_selector, find_format  # clouds imports the formats, which import us

    (src_path, src_sel), (tgt_path, tgt_sel) = _split_selector(str(source_spec)), _split_selector(str(target_spec))
    if src_sel is None or tgt_sel is None:
        return None
    try:
        if not os.path.samefile(src_path, tgt_path):
            return None
        fmt, _ = find_format(src_path)
        if fmt is None or fmt.name != "carmen":
            return None
        log = parse_log(src_path)
        i, j = log.pick(src_path, src_sel), log.pick(tgt_path, tgt_sel)
    except (OSError, RegistrationError):
        return None
    T = odometry_T_target_source(log.scan(i), log.scan(j))
    yaw = math.degrees(math.atan2(T[1, 0], T[0, 0]))
    return T, (f"initial guess from the log's odometry (scan {i} -> {j}: x={T[0, 2]:.3f} m "
               f"y={T[1, 2]:.3f} m yaw={yaw:.1f} deg)")


# ----------------------------------------------------------------------------------------------
# scans as clouds, relations


def scan_to_cloud(scan: LaserScan, max_range: float = 50.0, min_range: float = 0.01) -> Cloud:
    """Points of a scan in its sensor frame, as an ordered ``Cloud``.

    Beams with range ``>= max_range`` (no return) or ``< min_range`` are left out; the others
    keep their beam number so projective matching and scan normals know the order.
    """
    r = scan.ranges
    with np.errstate(invalid="ignore"):  # NaN ranges are no-returns, dropped by isfinite
        beams = np.flatnonzero((r < max_range) & (r >= min_range) & np.isfinite(r))
    ang = scan.angle_min + beams * scan.angle_increment
    pts = np.column_stack([r[beams] * np.cos(ang), r[beams] * np.sin(ang)])
    return Cloud(
        pts,
        ordered=True,
        beam_index=beams,
        angle_min=scan.angle_min,
        angle_increment=scan.angle_increment,
    )


def read_relations(path: str | Path) -> list[Relation]:
    """Read a relations file; each line ``t1 t2 dx dy dz droll dpitch dyaw`` (planar part used)."""
    from .limits import read_capped  # regular files only, within the readers' byte budget

    data = read_capped(Path(path), str(path))
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise RegistrationError(f"{path}: not a text file; a relations file holds lines of 8 numbers") from None
    out = []
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            v = [float(x) for x in line.split()]
            if len(v) != 8:
                raise ValueError(f"{len(v)} fields, expected 8")
            if not np.all(np.isfinite(v)):
                raise ValueError("a value is not finite")
        except ValueError as exc:
            raise RegistrationError(f"{path}:{lineno}: malformed relation ({exc})") from None
        out.append(Relation(v[0], v[1], lie.from_xytheta(v[2], v[3], v[7])))
    if not out:
        raise RegistrationError(f"{path}: no relations found")
    return out
