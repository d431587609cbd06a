"""The cloud-format registry: it lists exactly what load_cloud reads and save_cloud writes."""

from __future__ import annotations

import io
import subprocess
import sys
import textwrap

import laspy
import numpy as np
import pytest

from registration.io import cloud_suffixes, load_cloud, save_cloud
from registration.io import clouds as clouds_module
from registration.io.clouds import find_format, supported_suffixes
from registration.io.compression import WRAPPERS, wrap
from registration.io.formats import FORMATS, CloudFormat, WriteOptions
from registration.io.formats._common import header_int, make_cloud, parse_ascii_table
from registration.registry import Registry
from registration.types import Cloud, RegistrationError

N = 12


def small_cloud(normals: bool = True) -> Cloud:
    """Float32-representable coordinates: every writer (KITTI .bin stores float32) round-trips them exactly."""
    rng = np.random.default_rng(7)
    pts = rng.normal(scale=5.0, size=(N, 3)).astype(np.float32).astype(np.float64)
    nrm = rng.normal(size=(N, 3)).astype(np.float32).astype(np.float64)
    return Cloud(pts, normals=nrm if normals else None)


def _las(suffix: str) -> bytes:
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = [0.001] * 3
    las = laspy.LasData(header)
    las.x, las.y, las.z = small_cloud().points.T
    buf = io.BytesIO()
    las.write(buf, do_compress=suffix == ".laz")
    return buf.getvalue()


def _carmen(suffix: str) -> bytes:
    line = "FLASER 4 1.0 1.5 2.0 2.5 0 0 0 0 0 0 12.5 host 12.5\n"
    text = ("# a two-scan log\n" + line + line.replace("12.5", "13.5")).encode()
    return text if suffix == ".clf" else wrap(text, suffix.removeprefix(".clf"))


SAMPLES = {  # formats without a writer, or whose writer is not save_cloud's: suffix -> file bytes
    "las": _las,
    "carmen": _carmen,
    "ranges_csv": lambda suffix: b"# ranges angle_min_deg=-90 angle_increment_deg=45\n1,2,3,2,1\n",
}


def sample(fmt: CloudFormat, suffix: str) -> bytes:
    if fmt.name in SAMPLES:
        return SAMPLES[fmt.name](suffix)
    assert fmt.write is not None, f"format {fmt.name!r} has no writer: add a sample file to SAMPLES"
    return fmt.write(small_cloud(), WriteOptions(suffix))


def variants():
    """(format, suffix, wrapper) for every registered suffix, wrapped in each compression where allowed."""
    for fmt in FORMATS.entries():
        for s in fmt.suffixes:
            for w in (None, *WRAPPERS) if fmt.wrappable else (None,):
                yield pytest.param(fmt, s, w, id=f"{fmt.name}-{s}{w or ''}")


@pytest.mark.parametrize(("fmt", "suffix", "wrapper"), list(variants()))
def test_every_registered_suffix_is_read_by_its_format(tmp_path, fmt, suffix, wrapper):
    data = sample(fmt, suffix)
    path = tmp_path / f"Sample{suffix.upper()}{wrapper or ''}"  # suffixes match in any case
    path.write_bytes(data if wrapper is None else wrap(data, wrapper))
    assert find_format(path) == (fmt, wrapper)
    cloud = load_cloud(f"{path}#0" if fmt.selector else path)
    assert len(cloud) > 0 and cloud.dim in (2, 3)


def test_a_sniffing_format_wins_over_the_plain_one_sharing_its_suffix(tmp_path):
    (tmp_path / "scans.csv").write_bytes(SAMPLES["ranges_csv"](".csv"))
    (tmp_path / "points.csv").write_text("x,y\n1,2\n3,4\n5,6\n")
    assert find_format(tmp_path / "scans.csv")[0].name == "ranges_csv"
    assert find_format(tmp_path / "points.csv")[0].name == "text"
    assert load_cloud(tmp_path / "scans.csv").ordered and not load_cloud(tmp_path / "points.csv").ordered


def test_the_unsupported_message_lists_every_registered_suffix(tmp_path):
    path = tmp_path / "cloud.obj"
    path.write_text("v 1 2 3\n")
    with pytest.raises(RegistrationError) as info:
        load_cloud(path)
    msg = str(info.value)
    assert msg == f"{path}: unsupported file type '.obj'; supported: {supported_suffixes()}"
    for fmt in FORMATS.entries():
        for s in fmt.suffixes:
            assert s in msg, (fmt.name, s)
    assert FORMATS.get("carmen").selector in msg  # how to pick a scan of a log


@pytest.mark.parametrize("name", ["c.obj", "c.e57", "c.ply2", "c.xyzrgb", "c.clf.xz", "c.pcd.zip", ".ply", "ply"])
def test_what_no_format_claims_is_refused(tmp_path, name):
    (tmp_path / name).write_bytes(b"1 2 3\n")
    assert find_format(tmp_path / name) == (None, None)
    with pytest.raises(RegistrationError, match="unsupported file type"):
        load_cloud(tmp_path / name)


def test_cloud_suffixes_are_the_plain_cloud_files_load_cloud_reads(tmp_path):
    plain, every = cloud_suffixes(wrapped=False), cloud_suffixes()
    assert every[: len(plain)] == plain and len(set(every)) == len(every)
    assert ".clf" not in every and ".clf.bz2" not in every  # a log is many scans: not a frame
    assert {".ply", ".ply.xz", ".pcd.gz", ".las", ".laz", ".bin", ".npy", ".xyz", ".csv.bz2"} <= set(every)
    for suffix in every:
        fmt, wrapper = find_format(f"frame{suffix}")
        assert fmt is not None and fmt.selector is None, suffix
        data = sample(fmt, suffix.removesuffix(wrapper or ""))
        path = tmp_path / f"frame{suffix}"
        path.write_bytes(data if wrapper is None else wrap(data, wrapper))
        assert len(load_cloud(path)) > 0, suffix


def writer_variants():
    for fmt in FORMATS.entries():
        if fmt.write is None:
            continue
        for s in fmt.suffixes:
            for w in (None, *WRAPPERS) if fmt.wrappable else (None,):
                yield pytest.param(s + (w or ""), id=f"{fmt.name}-{s}{w or ''}")


@pytest.mark.parametrize("suffix", list(writer_variants()))
def test_every_writer_round_trips_through_save_and_load(tmp_path, suffix):
    cloud = small_cloud()
    path = tmp_path / f"c{suffix}"
    save_cloud(path, cloud)
    back = load_cloud(path)
    np.testing.assert_array_equal(back.points, cloud.points)
    if back.normals is not None:
        np.testing.assert_array_equal(back.normals, cloud.normals)


def test_the_cannot_write_message_lists_the_writers(tmp_path):
    with pytest.raises(RegistrationError) as info:
        save_cloud(tmp_path / "c.las", small_cloud())
    assert str(info.value).startswith(f"{tmp_path / 'c.las'}: cannot write '.las'; use .pcd, .ply, .bin, .npy, ")
    listed = str(info.value).split("; use ")[1]
    assert all(s in listed for f in FORMATS.entries() if f.write for s in f.suffixes)


# ----------------------------------------------------------------------------------------------
# how an entry is built: a format in a throw-away registry


def read_pts(data: bytes, name: str) -> Cloud:
    """A minimal Leica-style ``.pts``: the point count, then one ``x y z`` row per point."""
    head, _, body = data.partition(b"\n")
    n = header_int(head.decode("ascii", errors="replace").strip(), name, "point count")
    arr = parse_ascii_table(body, 3, n, name, "PTS")
    return make_cloud(name, [arr[:, 0], arr[:, 1], arr[:, 2]], None)


def test_a_format_in_a_throwaway_registry(tmp_path, monkeypatch):
    reg: Registry[CloudFormat] = Registry("cloud format")
    pts = reg.register(CloudFormat(name="pts", description="point count, then x y z rows", order=10,
                                   suffixes=(".pts",), read_bytes=read_pts))
    assert reg.names() == ("pts",) and reg.describe() == [("pts", "point count, then x y z rows")]
    with pytest.raises(ValueError, match="registered twice"):
        reg.register(pts)
    assert find_format("scan.PTS.gz", reg) == (pts, ".gz") and find_format("scan.ply", reg) == (None, None)
    assert supported_suffixes(reg) == ".pts (optionally .xz/.gz/.bz2)"
    assert cloud_suffixes(registry=reg) == (".pts", ".pts.xz", ".pts.gz", ".pts.bz2")
    path = tmp_path / "scan.pts.xz"
    path.write_bytes(wrap(b"2\n1 2 3\n4 5 6\n", ".xz"))
    monkeypatch.setattr(clouds_module, "FORMATS", reg)  # load_cloud reads whichever registry it is given
    np.testing.assert_array_equal(load_cloud(path).points, [[1, 2, 3], [4, 5, 6]])
    (tmp_path / "bad.pts").write_bytes(b"3\n1 2 3\n")
    with pytest.raises(RegistrationError, match=r"bad\.pts: PTS: 1 data rows, the header declares 3"):
        load_cloud(tmp_path / "bad.pts")


def test_the_throwaway_pts_format_refuses_bad_files_with_one_line(tmp_path, monkeypatch):
    reg: Registry[CloudFormat] = Registry("cloud format")
    reg.register(CloudFormat(name="pts", description="-", order=1, suffixes=(".pts",), read_bytes=read_pts))
    monkeypatch.setattr(clouds_module, "FORMATS", reg)
    (tmp_path / "c.ply").write_bytes(b"ply\n")
    with pytest.raises(RegistrationError, match=r"unsupported file type '\.ply'; supported: \.pts \(optionally"):
        load_cloud(tmp_path / "c.ply")
    with pytest.raises(RegistrationError, match="cannot write"):
        save_cloud(tmp_path / "c.pts", small_cloud())


@pytest.mark.parametrize(("kwargs", "needle"), [
    ({"suffixes": (".PTS",), "read_bytes": read_pts}, "lower-case"),
    ({"suffixes": ("pts",), "read_bytes": read_pts}, "start with"),
    ({"suffixes": (".pts",)}, "exactly one"),
    ({"suffixes": (".pts",), "read_bytes": read_pts, "read_path": lambda p, s, m: None}, "exactly one"),
    ({"suffixes": (".pts",), "read_path": lambda p, s, m: None}, "cannot be wrappable"),
    ({"suffixes": (".pts",), "read_bytes": read_pts, "selector": "#N"}, "read_path"),
])
def test_cloud_format_checks_its_fields(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        CloudFormat(name="pts", description="-", **kwargs)


def test_importing_io_loads_no_heavy_library_and_laspy_only_for_las(tmp_path):
    las, ply = tmp_path / "c.las", tmp_path / "c.ply"
    las.write_bytes(_las(".las"))
    save_cloud(ply, small_cloud())
    code = textwrap.dedent(f"""
        import sys
        import registration.io
        from registration.io.formats import FORMATS
        FORMATS.names()  # every format module imported
        registration.io.load_cloud({str(ply)!r})
        heavy = [m for m in ("open3d", "laspy") if m in sys.modules]
        assert not heavy, heavy
        registration.io.load_cloud({str(las)!r})
        assert "laspy" in sys.modules and "open3d" not in sys.modules
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr


def test_pts_blocks_with_intensity_and_colour(tmp_path):
    """Two Leica PTS blocks (x y z intensity r g b, then x y z intensity), concatenated; a short block is refused."""
    path = tmp_path / "scan.pts"
    path.write_text("2\n1 2 3 -1200 10 20 30\n4 5 6 300 0 0 0\n\n1\n7.5 8 9 12\n")
    np.testing.assert_array_equal(load_cloud(path).points, [[1, 2, 3], [4, 5, 6], [7.5, 8, 9]])
    path.write_text("3\n1 2 3\n4 5 6\n")
    with pytest.raises(RegistrationError, match=r"scan\.pts: PTS: a block declares 3 points but 2 lines follow"):
        load_cloud(path)
