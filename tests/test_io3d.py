"""3D cloud files: PCD, PLY, KITTI .bin, LAS/LAZ, compressed wrappers; writers; broken files; LZF."""

from __future__ import annotations

import io
import lzma
import re
import struct
import tempfile
import time
from pathlib import Path

import laspy
import numpy as np
import open3d as o3d
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from registration.io import load_cloud, save_cloud
from registration.io.formats._lzf import LZFError, lzf_decompress
from registration.io.formats.pcd import encode_pcd, read_pcd
from registration.io.formats.ply import encode_ply, read_ply
from registration.types import Cloud, RegistrationError

DATA = Path(__file__).resolve().parents[1] / "registration" / "resources" / "data"
SETTINGS = settings(deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow])


def o3d_cloud(points, normals=None, colors=None):
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(points, dtype=float)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.array(normals, dtype=float))
    if colors is not None:
        pc.colors = o3d.utility.Vector3dVector(np.array(colors, dtype=float))
    return pc


def random_cloud(n=200, normals=True, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.normal(scale=10.0, size=(n, 3))
    nrm = rng.normal(size=(n, 3))
    return Cloud(pts, normals=nrm / np.linalg.norm(nrm, axis=1, keepdims=True) if normals else None)


def expect_error(path, *needles):
    """load_cloud(path) raises a one-line RegistrationError naming the file (and each needle)."""
    with pytest.raises(RegistrationError) as info:
        load_cloud(path)
    msg = str(info.value)
    assert type(info.value) is RegistrationError
    assert Path(path).name in msg and "\n" not in msg, msg
    assert "unexpected reader failure" not in msg, msg
    for needle in needles:
        assert needle in msg, msg
    return msg


# ----------------------------------------------------------------------------------------------
# round trips

ROUND_TRIPS = [  # (file name, save_cloud options, float32 storage, normals kept)
    ("c.pcd", {}, False, True),
    ("c.pcd", {"ascii": True}, False, True),
    ("c.pcd", {"float32": True}, True, True),
    ("c.pcd", {"ascii": True, "float32": True}, True, True),
    ("c.ply", {}, False, True),
    ("c.ply", {"float32": True}, True, True),
    ("c.npy", {}, False, False),
    ("c.xyz", {}, False, False),
    ("c.txt", {}, False, False),
    ("c.csv", {}, False, False),
    ("c.bin", {}, True, False),
    ("c.ply.xz", {}, False, True),
    ("c.pcd.gz", {"ascii": True}, False, True),
    ("c.xyz.bz2", {}, False, False),
    ("c.bin.xz", {}, True, False),
]


@pytest.mark.parametrize(("fname", "opts", "f32", "has_normals"), ROUND_TRIPS, ids=lambda v: str(v))
def test_round_trip_every_format(tmp_path, fname, opts, f32, has_normals):
    cloud = random_cloud()
    save_cloud(tmp_path / fname, cloud, **opts)
    back = load_cloud(tmp_path / fname)
    # float32 storage: equal as float32 (ASCII PCD keeps the 9-digit text's double value, as Open3D does)
    cast = (lambda a: a.astype(np.float32)) if f32 else (lambda a: a)
    np.testing.assert_array_equal(cast(back.points), cast(cloud.points))
    if has_normals:
        np.testing.assert_array_equal(cast(back.normals), cast(cloud.normals))
    else:
        assert back.normals is None
    assert not list(tmp_path.glob(".*.tmp"))


def test_round_trip_keeps_nan_points(tmp_path):
    pts = random_cloud(50, normals=False).points.copy()
    pts[[3, 7]] = np.nan
    for fname in ("n.pcd", "n.ply", "n.npy", "n.xyz"):
        save_cloud(tmp_path / fname, Cloud(pts))
        back = load_cloud(tmp_path / fname)
        np.testing.assert_array_equal(back.points, pts)  # NaNs compare equal in assert_array_equal
    save_cloud(tmp_path / "n_ascii.pcd", Cloud(pts), ascii=True)
    np.testing.assert_array_equal(load_cloud(tmp_path / "n_ascii.pcd").points, pts)


def test_2d_clouds_round_trip_in_plain_formats_and_are_refused_by_3d_ones(tmp_path):
    pts = np.random.default_rng(3).normal(size=(40, 2))
    for fname in ("p.npy", "p.xyz", "p.csv"):
        save_cloud(tmp_path / fname, Cloud(pts))
        np.testing.assert_array_equal(load_cloud(tmp_path / fname).points, pts)
    for fname in ("p.pcd", "p.ply", "p.bin"):
        with pytest.raises(RegistrationError, match=r"p\.(pcd|ply|bin).*3D"):
            save_cloud(tmp_path / fname, Cloud(pts))
        assert not (tmp_path / fname).exists()
    with pytest.raises(RegistrationError, match="cannot write"):
        save_cloud(tmp_path / "p.obj", Cloud(pts))


def test_saved_files_are_readable_by_open3d(tmp_path):
    cloud = random_cloud(100)
    for fname, opts in (("a.pcd", {"float32": True}), ("b.pcd", {"ascii": True, "float32": True}), ("c.ply", {})):
        save_cloud(tmp_path / fname, cloud, **opts)
        pc = o3d.io.read_point_cloud(str(tmp_path / fname))
        cast = np.float32 if opts.get("float32") else np.float64
        np.testing.assert_array_equal(np.asarray(pc.points).astype(cast), cloud.points.astype(cast))


# ----------------------------------------------------------------------------------------------
# files written by Open3D read the same as Open3D reads them

O3D_WRITES = {
    "pcd_ascii": ("o.pcd", {"write_ascii": True}),
    "pcd_binary": ("o.pcd", {}),
    "pcd_compressed": ("o.pcd", {"compressed": True}),
    "ply_ascii": ("o.ply", {"write_ascii": True}),
    "ply_binary": ("o.ply", {}),
}


@pytest.mark.parametrize("kind", list(O3D_WRITES))
@pytest.mark.parametrize("with_colors", [False, True])
def test_files_written_by_open3d_match_open3d_reader(tmp_path, kind, with_colors):
    fname, kw = O3D_WRITES[kind]
    c = random_cloud(500, seed=5)
    colors = np.random.default_rng(6).uniform(size=(500, 3)) if with_colors else None
    path = tmp_path / fname
    assert o3d.io.write_point_cloud(str(path), o3d_cloud(c.points, c.normals, colors), **kw)
    ref = o3d.io.read_point_cloud(str(path))
    ours = load_cloud(path)
    np.testing.assert_array_equal(ours.points, np.asarray(ref.points))
    np.testing.assert_array_equal(ours.normals, np.asarray(ref.normals))


def test_lzf_decompression_of_a_large_open3d_file_is_fast_and_exact(tmp_path):
    src = DATA / "lidar-pair" / "source.ply"
    ref = o3d.io.read_point_cloud(str(src))
    rng = np.random.default_rng(0)
    ref.normals = o3d.utility.Vector3dVector(rng.normal(size=(len(ref.points), 3)))
    path = tmp_path / "big.pcd"
    assert o3d.io.write_point_cloud(str(path), ref, compressed=True)
    assert path.stat().st_size > 1_000_000 and b"DATA binary_compressed" in path.read_bytes()[:400]
    t0 = time.perf_counter()
    ours = load_cloud(path)
    elapsed = time.perf_counter() - t0
    back = o3d.io.read_point_cloud(str(path))
    np.testing.assert_array_equal(ours.points, np.asarray(back.points))
    np.testing.assert_array_equal(ours.normals, np.asarray(back.normals))
    assert elapsed < 0.5, f"{elapsed:.2f} s to read {path.stat().st_size} bytes"


# ----------------------------------------------------------------------------------------------
# the bundled real files


def test_lidar_pair_source_ply():
    path = DATA / "lidar-pair" / "source.ply"
    cloud = load_cloud(path)
    assert len(cloud) == 69_792 and cloud.dim == 3 and cloud.normals is None
    assert int(np.all(cloud.points == 0.0, axis=1).sum()) == 5_107  # kept: dropping them is preprocessing's job
    np.testing.assert_array_equal(cloud.points, np.asarray(o3d.io.read_point_cloud(str(path)).points))
    assert len(load_cloud(DATA / "lidar-pair" / "target.ply")) == 69_088


def test_bunny_pcd_with_normals():
    path = DATA / "bunny-pcl" / "bun0.pcd"
    cloud = load_cloud(path)
    assert len(cloud) == 397 and cloud.normals is not None
    ref = o3d.io.read_point_cloud(str(path))
    np.testing.assert_array_equal(cloud.points, np.asarray(ref.points))
    np.testing.assert_array_equal(cloud.normals, np.asarray(ref.normals))
    assert len(load_cloud(DATA / "bunny-pcl" / "bun4.pcd")) == 361


def test_bunny_scans_ply_xz(tmp_path):
    counts = {"bun000": 40_256, "bun045": 40_097, "bun090": 30_379}
    for stem, n in counts.items():
        assert len(load_cloud(DATA / "bunny-scans" / f"{stem}.ply.xz")) == n
    plain = tmp_path / "bun000.ply"
    plain.write_bytes(lzma.decompress((DATA / "bunny-scans" / "bun000.ply.xz").read_bytes()))
    ref = o3d.io.read_point_cloud(str(plain))
    np.testing.assert_array_equal(load_cloud(DATA / "bunny-scans" / "bun000.ply.xz").points, np.asarray(ref.points))


# ----------------------------------------------------------------------------------------------
# PCD header and layout variants


def pcd_header(fields, size, typ, count, width, height, points, data, version="0.7"):
    return (
        f"# .PCD v{version}\nVERSION {version}\nFIELDS {fields}\nSIZE {size}\nTYPE {typ}\nCOUNT {count}\n"
        f"WIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA {data}\n"
    ).encode()


def test_pcd_mixed_types_counts_and_organised_cloud_with_nans():
    w, h = 4, 3
    n = w * h
    rec = np.dtype([("x", "<f8"), ("rgb", "u1", (3,)), ("y", "<f4"), ("ring", "<u2"), ("z", "<i4"), ("t", "<f8")])
    arr = np.zeros(n, dtype=rec)
    arr["x"] = np.arange(n) * 0.5
    arr["y"] = -np.arange(n, dtype=np.float32)
    arr["z"] = np.arange(n) * 3
    arr["x"][[2, 5]] = np.nan
    hdr = pcd_header("x rgb y ring z t", "8 1 4 2 4 8", "F U F U I F", "1 3 1 1 1 1", w, h, n, "binary")
    cloud = read_pcd(hdr + arr.tobytes(), "org.pcd")
    expect = np.column_stack([arr["x"], arr["y"].astype(float), arr["z"].astype(float)])
    np.testing.assert_array_equal(cloud.points, expect)
    assert len(cloud) == n and np.isnan(cloud.points[[2, 5], 0]).all() and cloud.normals is None
    # the same as ASCII, with the multi-count field spread over 3 columns
    rows = "\n".join(
        f"{a['x']} {a['rgb'][0]} {a['rgb'][1]} {a['rgb'][2]} {a['y']} {a['ring']} {a['z']} {a['t']}" for a in arr
    )
    hdr = pcd_header("x rgb y ring z t", "8 1 4 2 4 8", "F U F U I F", "1 3 1 1 1 1", w, h, n, "ascii")
    np.testing.assert_array_equal(read_pcd(hdr + rows.encode() + b"\n", "org_ascii.pcd").points, expect)


def test_pcd_old_headers():
    pts = np.arange(12, dtype=np.float32).reshape(4, 3)
    body = "\n".join(" ".join(str(v) for v in r) for r in pts) + "\n"
    # v0.5 style: COLUMNS, no SIZE/TYPE/COUNT, no WIDTH/HEIGHT, no DATA line
    old = f"# .PCD v.5\nCOLUMNS x y z\nPOINTS 4\n{body}".encode()
    np.testing.assert_array_equal(read_pcd(old, "old.pcd").points, pts)
    # v0.6: FIELDS, SIZE, TYPE, COUNT, WIDTH only (no HEIGHT, no VIEWPOINT), binary
    v6 = b"VERSION .6\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 4\nPOINTS 4\nDATA binary\n"
    np.testing.assert_array_equal(read_pcd(v6 + pts.tobytes(), "v6.pcd").points, pts)
    # no POINTS: WIDTH x HEIGHT; CRLF line ends
    crlf = b"FIELDS x y z\r\nWIDTH 2\r\nHEIGHT 2\r\nDATA ascii\r\n" + body.replace("\n", "\r\n").encode()
    np.testing.assert_array_equal(read_pcd(crlf, "crlf.pcd").points, pts)


# ----------------------------------------------------------------------------------------------
# PLY variants


def ply_bytes(fmt, elements, body):
    lines = ["ply", f"format {fmt} 1.0", "comment test"]
    for name, count, props in elements:
        lines.append(f"element {name} {count}")
        lines += [f"property {p}" for p in props]
    return ("\n".join(lines) + "\nend_header\n").encode() + body


@pytest.mark.parametrize("order", ["<", ">"])
def test_binary_ply_types_aliases_and_other_elements(order):
    fmt = {"<": "binary_little_endian", ">": "binary_big_endian"}[order]
    n = 30
    rng = np.random.default_rng(1)
    cam = np.zeros(2, dtype=[("a", order + "f8"), ("b", order + "u1")])
    vert = np.zeros(n, dtype=[("x", order + "f8"), ("red", "u1"), ("y", order + "f4"), ("z", order + "i2"),
                              ("nx", order + "f4"), ("ny", order + "f4"), ("nz", order + "f4")])
    vert["x"] = rng.normal(size=n)
    vert["y"] = rng.normal(size=n)
    vert["z"] = rng.integers(-100, 100, n)
    vert["nz"] = 1.0
    face = struct.pack(order + "B3i", 3, 0, 1, 2)  # a face after vertex is ignored
    data = ply_bytes(
        fmt,
        [("camera", 2, ["double a", "uchar b"]),
         ("vertex", n, ["float64 x", "uint8 red", "float32 y", "short z", "float nx", "float ny", "float nz"]),
         ("face", 1, ["list uchar int vertex_indices"])],
        cam.tobytes() + vert.tobytes() + face,
    )
    cloud = read_ply(data, "v.ply")
    np.testing.assert_array_equal(cloud.points, np.column_stack([vert["x"], vert["y"], vert["z"]]).astype(float))
    np.testing.assert_array_equal(cloud.normals[:, 2], np.ones(n))


def test_ascii_ply_with_list_element_before_vertex_and_faces_after():
    body = b"3 0 1 2\n4 0 1 2 3\n" + b"1 2 3 9\n4.5 5 -6e-3 9\n7 8 9 9\n" + b"3 0 1 2\n"
    data = ply_bytes("ascii", [("face0", 2, ["list uchar int idx"]),
                               ("vertex", 3, ["float x", "float y", "float z", "uchar q"]),
                               ("face", 1, ["list uchar int vertex_indices"])], body)
    np.testing.assert_array_equal(read_ply(data, "a.ply").points, [[1, 2, 3], [4.5, 5, -6e-3], [7, 8, 9]])


def test_binary_ply_with_list_element_before_vertex_is_refused(tmp_path):
    data = ply_bytes("binary_little_endian", [("face", 1, ["list uchar int vertex_indices"]),
                                              ("vertex", 1, ["float x", "float y", "float z"])],
                     struct.pack("<B3i3f", 3, 0, 1, 2, 1, 2, 3))
    (tmp_path / "listfirst.ply").write_bytes(data)
    expect_error(tmp_path / "listfirst.ply", "list properties")


# ----------------------------------------------------------------------------------------------
# KITTI .bin and LAS / LAZ


def test_kitti_bin(tmp_path):
    rec = np.random.default_rng(2).normal(size=(100, 4)).astype("<f4")
    (tmp_path / "000000.bin").write_bytes(rec.tobytes())
    np.testing.assert_array_equal(load_cloud(tmp_path / "000000.bin").points, rec[:, :3].astype(float))


@pytest.mark.parametrize("ext", ["las", "laz"])
def test_las_and_laz(tmp_path, ext):
    pts = np.random.default_rng(4).uniform(-100, 100, size=(300, 3))
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales, header.offsets = [0.001] * 3, [10.0, -20.0, 0.5]
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts.T
    las.write(str(tmp_path / f"c.{ext}"))
    ref = laspy.read(str(tmp_path / f"c.{ext}"))
    cloud = load_cloud(tmp_path / f"c.{ext}")
    np.testing.assert_array_equal(cloud.points, np.column_stack([ref.x, ref.y, ref.z]).astype(float))
    assert np.abs(cloud.points - pts).max() <= 0.0005 + 1e-9


# ----------------------------------------------------------------------------------------------
# broken files: a clear one-line RegistrationError naming the file, nothing else


def _pcd_binary(n=20):
    return encode_pcd(random_cloud(n, normals=False), float32=True)


def _o3d_compressed(tmp_path, n=300):
    path = tmp_path / "_src_compressed.pcd"
    o3d.io.write_point_cloud(str(path), o3d_cloud(random_cloud(n, normals=False).points), compressed=True)
    return path.read_bytes()


def _corrupt_lzf(tmp_path):
    data = bytearray(_o3d_compressed(tmp_path))
    start = data.index(b"binary_compressed\n") + len(b"binary_compressed\n") + 8
    data[start] = 0xFF  # a long back-reference before the start of the output
    return bytes(data)


def _bad_las():
    return b"LASF" + bytes(range(256)) * 2


BROKEN = {  # file name -> (bytes maker (tmp_path -> bytes), text expected in the message)
    "truncated.pcd": (lambda t: _pcd_binary()[:-7], "truncated"),
    "header_only.pcd": (lambda t: _pcd_binary()[: _pcd_binary().index(b"DATA binary\n") + 12], "header only"),
    "header_only_ascii.pcd": (lambda t: pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 5, 1, 5, "ascii"), "header"),
    "no_data_line.pcd": (lambda t: b"VERSION 0.7\nFIELDS x y z\nPOINTS 3\n", "no DATA line"),
    "no_z.pcd": (lambda t: pcd_header("x y", "4 4", "F F", "1 1", 1, 1, 1, "ascii") + b"1 2\n", "no field z"),
    "too_many_rows.pcd": (lambda t: pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 1, 1, 1, "ascii")
                          + b"1 2 3\n4 5 6\n", "2 data rows"),
    "too_few_rows.pcd": (lambda t: pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 3, 1, 3, "ascii")
                         + b"1 2 3\n4 5 6\n", "2 data rows"),
    "ragged.pcd": (lambda t: pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 2, 1, 2, "ascii")
                   + b"1 2 3\n4 5\n", "bad ASCII"),
    "wh_mismatch.pcd": (lambda t: pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 4, 2, 7, "binary") + bytes(84),
                        "POINTS says 7"),
    "extra_binary.pcd": (lambda t: _pcd_binary() + bytes(12), "more than"),
    "bad_type.pcd": (lambda t: pcd_header("x y z", "3 4 4", "F F F", "1 1 1", 1, 1, 1, "binary") + bytes(11),
                     "unsupported SIZE"),
    "corrupt_lzf.pcd": (_corrupt_lzf, "LZF"),
    "lzf_truncated.pcd": (lambda t: _o3d_compressed(t)[:-50], "truncated"),
    "binary_junk.pcd": (lambda t: bytes(range(256)) * 4, "not a PCD"),
    "truncated.ply": (lambda t: encode_ply(random_cloud(20))[:-3], "truncated"),
    "header_only.ply": (lambda t: encode_ply(random_cloud(20))[: encode_ply(random_cloud(20)).index(b"end_header")
                                                                  + 11], "header only"),
    "no_z.ply": (lambda t: ply_bytes("ascii", [("vertex", 1, ["float x", "float y"])], b"1 2\n"), "no property z"),
    "no_vertex.ply": (lambda t: ply_bytes("ascii", [("face", 0, ["list uchar int i"])], b""), "no vertex"),
    "bad_header.ply": (lambda t: b"ply\nformat ascii 1.0\nelement vertex three\nproperty float x\nend_header\n",
                       "bad element vertex count"),
    "bad_type.ply": (lambda t: ply_bytes("ascii", [("vertex", 1, ["float128 x", "float y", "float z"])], b"1 2 3\n"),
                     "bad PLY header"),
    "no_end_header.ply": (lambda t: b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n", "end_header"),
    "not_ply.ply": (lambda t: b"solid cube\nfacet normal 0 0 1\n", "not a PLY"),
    "few_rows.ply": (lambda t: ply_bytes("ascii", [("vertex", 3, ["float x", "float y", "float z"])],
                                         b"1 2 3\n4 5 6\n"), "2 data rows"),
    "extra_rows.ply": (lambda t: ply_bytes("ascii", [("vertex", 1, ["float x", "float y", "float z"])],
                                           b"1 2 3\n4 5 6\n"), "more rows"),
    "text_values.ply": (lambda t: ply_bytes("ascii", [("vertex", 2, ["float x", "float y", "float z"])],
                                            b"1 2 3\n4 five 6\n"), "bad ASCII"),
    "wrong_size.bin": (lambda t: bytes(16 * 10 + 5), "multiple of 16"),
    "words.xyz": (lambda t: b"1 2 3\n4 5 6\nseven eight nine\n", "non-numeric"),
    "binary.xyz": (lambda t: bytes(range(256)), "not a text file"),
    "not_las.las": (lambda t: b"this is not a LAS file at all\n" * 20, "not a LAS"),
    "garbage_las.las": (lambda t: _bad_las(), "LAS"),
    "truncated.laz": (lambda t: b"LASF" + bytes(200), "LAS"),
    "corrupt.ply.xz": (lambda t: lzma.compress(encode_ply(random_cloud(20)))[:-20], "xz"),
    "not_gzip.pcd.gz": (lambda t: b"plain text, not gzip", "gz"),
    "not_bz2.xyz.bz2": (lambda t: b"plain text, not bzip2", "bz2"),
    "bad.npy": (lambda t: b"\x93NUMPY garbage", "npy"),
    "cloud.obj": (lambda t: b"v 1 2 3\n", "unsupported file type"),
}


@pytest.mark.parametrize("fname", list(BROKEN))
def test_broken_file_gives_one_line_registration_error(tmp_path, fname):
    make, needle = BROKEN[fname]
    path = tmp_path / fname
    path.write_bytes(make(tmp_path))
    expect_error(path, needle)


def test_lzf_decompressor_edge_cases():
    assert lzf_decompress(b"\x02abc", 3) == b"abc"
    # literal "ab" then a back-reference of length 7 at distance 2 (overlapping: "ababab...")
    assert lzf_decompress(b"\x01ab" + bytes([(5 << 5) | 0, 1]), 9) == b"ababababa"
    # long back-reference: length code 7 plus an extra byte (7 + 10 + 2 = 19), distance 1
    assert lzf_decompress(b"\x00z" + bytes([7 << 5, 10, 0]), 20) == b"z" * 20
    for stream, size in ((b"\x05ab", 6), (b"\x00a" + bytes([1 << 5, 5]), 4), (b"\x02abc", 4), (b"\x02abc", 2),
                         (b"\x00a" + bytes([1 << 5]), 4), (b"\x00a" + bytes([7 << 5]), 4)):
        with pytest.raises(LZFError):
            lzf_decompress(stream, size)


# ----------------------------------------------------------------------------------------------
# property tests


def _lzf_reference(stream: bytes) -> bytes:
    """Byte-by-byte liblzf decoding (slow, obviously right) to check the sliced one against."""
    out, ip = bytearray(), 0
    while ip < len(stream):
        ctrl = stream[ip]
        ip += 1
        if ctrl < 32:
            out += stream[ip:ip + ctrl + 1]
            ip += ctrl + 1
            continue
        length = ctrl >> 5
        if length == 7:
            length += stream[ip]
            ip += 1
        ref = len(out) - ((ctrl & 31) << 8) - stream[ip] - 1
        ip += 1
        for k in range(length + 2):
            out.append(out[ref + k])
    return bytes(out)


@st.composite
def lzf_streams(draw):
    """Valid LZF streams: literal runs and (often overlapping) back-references."""
    stream, produced = bytearray(), 0
    for _ in range(draw(st.integers(1, 25))):
        if produced == 0 or draw(st.booleans()):
            lit = draw(st.binary(min_size=1, max_size=32))
            stream += bytes([len(lit) - 1]) + lit
            produced += len(lit)
        else:
            length = draw(st.integers(3, 264))
            dist = draw(st.integers(1, min(produced, 8192)))
            code = length - 2
            hi = (dist - 1) >> 8
            if code < 7:
                stream += bytes([(code << 5) | hi, (dist - 1) & 255])
            else:
                stream += bytes([(7 << 5) | hi, code - 7, (dist - 1) & 255])
            produced += length
    return bytes(stream)


@SETTINGS
@given(lzf_streams())
def test_lzf_matches_a_byte_by_byte_decoder(stream):
    expected = _lzf_reference(stream)
    assert lzf_decompress(stream, len(expected)) == expected


FORMATS = [("pcd", {}), ("pcd", {"ascii": True}), ("ply", {}), ("npy", {}), ("xyz", {}), ("bin", {}),
           ("pcd", {"float32": True}), ("ply.gz", {})]
finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, width=64)


@settings(SETTINGS, max_examples=60)
@given(
    st.integers(1, 40).flatmap(lambda n: st.lists(st.tuples(finite, finite, finite), min_size=n, max_size=n)),
    st.booleans(),
    st.sampled_from(range(len(FORMATS))),
)
def test_random_clouds_round_trip(rows, with_normals, fmt_index):
    ext, opts = FORMATS[fmt_index]
    pts = np.array(rows, dtype=float)
    cloud = Cloud(pts, normals=pts[::-1].copy() if with_normals else None)
    f32 = ext == "bin" or opts.get("float32", False)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"r.{ext}"
        save_cloud(path, cloud, **opts)
        back = load_cloud(path)
    cast = (lambda a: a.astype(np.float32)) if f32 else (lambda a: a)
    np.testing.assert_array_equal(cast(back.points), cast(pts))
    if with_normals and ext.split(".")[0] in ("pcd", "ply"):
        np.testing.assert_array_equal(cast(back.normals), cast(cloud.normals))


N_FUZZ = 25


def _text_rows(arr):
    buf = io.StringIO()
    np.savetxt(buf, arr, fmt="%.9g")
    return buf.getvalue().encode()


def _fuzz_sources():
    base = random_cloud(N_FUZZ, seed=9)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "c.pcd"
        o3d.io.write_point_cloud(str(path), o3d_cloud(base.points, base.normals), compressed=True)
        compressed = path.read_bytes()
    return {
        "binary.pcd": (read_pcd, encode_pcd(base, float32=True)),
        "compressed.pcd": (read_pcd, compressed),
        "ascii.pcd": (read_pcd, encode_pcd(base, ascii=True)),
        "binary.ply": (read_ply, encode_ply(base, float32=True)),
        "ascii.ply": (read_ply, ply_bytes("ascii", [("vertex", N_FUZZ, ["float x", "float y", "float z"])],
                                          _text_rows(base.points))),
    }


FUZZ = _fuzz_sources()
BYTE = st.one_of(st.integers(0, 255), st.sampled_from(b"0123456789 \n.-e"))  # text edits hit headers harder


@settings(SETTINGS, max_examples=1000)
@given(
    st.sampled_from(sorted(FUZZ)),
    st.lists(st.tuples(st.floats(0, 1, exclude_max=True), BYTE), max_size=4),
    st.one_of(st.none(), st.floats(0, 1, exclude_max=True)),
    st.booleans(),
)
def test_corrupt_or_truncated_files_only_raise_registration_error(name, edits, cut, in_header):
    reader, data = FUZZ[name]
    b = bytearray(data)
    header_len = data.index(b"DATA") if name.endswith(".pcd") else data.index(b"end_header")
    for where, value in edits:
        b[int(where * (header_len if in_header else len(b)))] = value
    if cut is not None:
        b = b[: int(cut * len(b))]
    try:
        cloud = reader(bytes(b), name)
    except RegistrationError as exc:
        assert type(exc) is RegistrationError
        assert str(exc).startswith(name + ":") and "\n" not in str(exc)
        return
    # accepted: then the whole declared cloud came back, never a part of it
    assert len(cloud) == N_FUZZ
    assert cloud.points.shape == (N_FUZZ, 3)


@settings(SETTINGS, max_examples=40)
@given(st.sampled_from(sorted(FUZZ)), st.floats(0, 1, exclude_max=True), st.integers(0, 255))
def test_corrupt_files_through_load_cloud(tmp_path_factory, name, where, value):
    _, data = FUZZ[name]
    b = bytearray(data)
    b[int(where * len(b))] = value
    path = tmp_path_factory.mktemp("fuzz") / name
    path.write_bytes(bytes(b))
    try:
        cloud = load_cloud(path)
    except RegistrationError as exc:
        assert name in str(exc) and "unexpected reader failure" not in str(exc)
        return
    assert len(cloud) == N_FUZZ


def _las_sources():
    out = {}
    rng = np.random.default_rng(12)
    with tempfile.TemporaryDirectory() as tmp:
        for version, fmt, ext in (("1.2", 3, "las"), ("1.4", 6, "las"), ("1.2", 1, "laz"), ("1.4", 7, "laz")):
            header = laspy.LasHeader(point_format=fmt, version=version)
            header.scales = [0.01] * 3
            las = laspy.LasData(header)
            las.x, las.y, las.z = rng.uniform(-10, 10, size=(3, N_FUZZ))
            path = Path(tmp) / f"v{version}_{fmt}.{ext}"
            las.write(str(path))
            out[path.name] = path.read_bytes()
    return out


LAS_FUZZ = _las_sources()


@settings(SETTINGS, max_examples=150, deadline=3000)
@given(
    st.sampled_from(sorted(LAS_FUZZ)),
    st.lists(st.tuples(st.integers(0, 520), st.integers(0, 255)), max_size=3),
    st.one_of(st.none(), st.floats(0, 1, exclude_max=True)),
)
def test_corrupt_las_headers_and_truncation_fail_cleanly_and_fast(name, edits, cut):
    """laspy trusts header counts (a bad VLR count loops for minutes): the header is checked first."""
    from registration.io.formats.las import read_las

    b = bytearray(LAS_FUZZ[name])
    for where, value in edits:  # the public header block and the VLRs (LASzip's among them)
        b[where % len(b)] = value
    if cut is not None:
        b = b[: int(cut * len(b))]
    try:
        cloud = read_las(bytes(b), name)
    except RegistrationError as exc:
        assert type(exc) is RegistrationError and str(exc).startswith(name + ":") and "\n" not in str(exc)
        return
    if name.endswith(".las"):
        assert len(cloud) == N_FUZZ


@settings(SETTINGS, max_examples=300)
@given(st.sampled_from(sorted(FUZZ)), st.data())
def test_a_changed_header_number_never_yields_a_different_cloud(name, data):
    """POINTS, WIDTH, HEIGHT, SIZE, COUNT, element counts... edited: an error, or the whole cloud."""
    reader, raw = FUZZ[name]
    end = raw.index(b"DATA") if name.endswith(".pcd") else raw.index(b"end_header")
    numbers = list(re.finditer(rb"\d+", raw[:end]))
    m = data.draw(st.sampled_from(numbers))
    new = data.draw(st.one_of(st.integers(0, 3 * N_FUZZ), st.integers(0, 10**7)).filter(lambda v: v != int(m.group())))
    b = raw[: m.start()] + str(new).encode() + raw[m.end():]
    try:
        cloud = reader(b, name)
    except RegistrationError as exc:
        assert type(exc) is RegistrationError and str(exc).startswith(name + ":")
        return
    assert len(cloud) == N_FUZZ
