"""Per-point attributes (intensity, colour, ring, time, ...): Cloud.attributes, the readers and writers
that keep them, and aligned_cloud (what --save-aligned writes: valid points only, moved, with them)."""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import laspy
import numpy as np
import open3d as o3d
import pytest

from registration import lie
from registration.io import load_cloud, save_cloud
from registration.io.aligned import aligned_cloud
from registration.io.formats.kitti_bin import encode_kitti_bin, read_kitti_bin
from registration.io.formats.las import read_las
from registration.io.formats.pcd import encode_pcd, read_pcd
from registration.io.formats.ply import encode_ply, read_ply
from registration.io.formats.pts import read_pts
from registration.preprocess import drop_invalid, valid_mask
from registration.types import Cloud, RegistrationError

DATA = Path(__file__).resolve().parents[1] / "registration" / "resources" / "data"
N = 40


def _opaque_rgb(n: int, rng: np.random.Generator) -> np.ndarray:
    """PCL's packed colour as float32, alpha 255: every one of these floats is a NaN."""
    rgb = rng.integers(0, 256, size=(n, 3), dtype=np.uint32)
    packed = np.uint32(0xFF000000) | (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
    return packed.astype(np.uint32).view(np.float32)


def lidar_cloud(n: int = N, normals: bool = False, seed: int = 3) -> Cloud:
    """A cloud with the attributes a spinning lidar's driver gives, in their usual types."""
    rng = np.random.default_rng(seed)
    pts = rng.normal(scale=10.0, size=(n, 3))
    nrm = rng.normal(size=(n, 3)) if normals else None
    return Cloud(pts, normals=nrm, attributes={
        "intensity": rng.random(n).astype(np.float32) * 255,
        "ring": rng.integers(0, 128, n).astype(np.uint16),
        "t": rng.random(n) * 0.1,
        "label": rng.integers(-5, 5, n).astype(np.int32),
        "rgb": _opaque_rgb(n, rng),
        "descriptor": rng.random((n, 4)).astype(np.float32),
    })


def bits(a: np.ndarray) -> np.ndarray:
    """The bytes of ``a``, row by row (binary readers hand out strided views of the file's records)."""
    return np.ascontiguousarray(a).view(np.uint8)


def assert_same_attributes(back: Cloud, ref: Cloud, *, skip: tuple[str, ...] = ()) -> None:
    assert back.attributes is not None and ref.attributes is not None
    assert set(back.attributes) == set(ref.attributes)
    for k, a in ref.attributes.items():
        if k in skip:
            continue
        b = back.attributes[k]
        assert b.dtype == a.dtype, (k, b.dtype, a.dtype)
        assert b.shape == a.shape, (k, b.shape, a.shape)
        np.testing.assert_array_equal(bits(b), bits(a), err_msg=k)  # bit-exact, NaNs too


# ----------------------------------------------------------------------------------------------
# the Cloud field


def test_attributes_are_checked_frozen_and_copied():
    pts = np.arange(12.0).reshape(4, 3)
    inten = np.array([1, 2, 3, 4], dtype=np.uint16)
    c = Cloud(pts, attributes={"intensity": inten})
    inten[0] = 99  # the cloud took a copy: the caller's array is still the caller's
    assert c.attributes is not None and c.attributes["intensity"][0] == 1
    assert c.attributes["intensity"].dtype == np.uint16
    with pytest.raises(ValueError):
        c.attributes["intensity"][0] = 5
    with pytest.raises(TypeError):
        c.attributes["new"] = inten  # type: ignore[index]
    assert Cloud(pts).attributes is None and Cloud(pts, attributes={}).attributes is None
    big_endian = np.array([1.5, 2.5, 3.5, 4.5], dtype=">f4")
    assert Cloud(pts, attributes={"a": big_endian}).attributes["a"].dtype == np.dtype("=f4")  # type: ignore[index]
    for bad, words in [({"intensity": np.ones(3)}, "does not match 4 points"),
                       ({"intensity": np.ones((4, 2, 2))}, "does not match 4 points"),
                       ({"name": np.array(["a"] * 4)}, "expected a bool, integer or float"),
                       ({"": np.ones(4)}, "non-empty strings"),
                       ({3: np.ones(4)}, "non-empty strings")]:
        with pytest.raises(RegistrationError, match=words):
            Cloud(pts, attributes=bad)  # type: ignore[arg-type]
    with pytest.raises(RegistrationError, match="mapping"):
        Cloud(pts, attributes=[("intensity", np.ones(4))])  # type: ignore[arg-type]


def test_subset_select_with_and_pickle_keep_attributes_row_aligned():
    c = lidar_cloud(normals=True)
    assert c.attributes is not None
    mask = np.arange(N) % 3 != 0
    idx = np.flatnonzero(mask)
    for sub, rows in ((c.subset(mask), idx), (c.select(mask), idx), (c.subset(idx[::-1]), idx[::-1])):
        np.testing.assert_array_equal(sub.points, c.points[rows])
        np.testing.assert_array_equal(sub.normals, c.normals[rows])
        assert sub.attributes is not None
        for k, a in c.attributes.items():
            np.testing.assert_array_equal(bits(sub.attributes[k]), bits(a[rows]))
            assert sub.attributes[k].dtype == a.dtype and not sub.attributes[k].flags.writeable
    with pytest.raises(RegistrationError, match="mask"):
        c.subset(np.ones(N - 1, dtype=bool))
    assert c.with_(normals=None).attributes is not None
    assert c.with_(attributes=None).attributes is None
    back = pickle.loads(pickle.dumps(c))
    assert_same_attributes(back, c)
    np.testing.assert_array_equal(back.points, c.points)


def test_transformed_moves_points_normals_and_covariances_and_keeps_attributes():
    rng = np.random.default_rng(1)
    T = lie.exp_se3(np.array([0.4, -1.0, 2.0, 0.3, -0.2, 0.9]))
    R, t = T[:3, :3], T[:3, 3]
    A = rng.normal(size=(N, 3, 3))
    cov = A @ A.transpose(0, 2, 1)
    c = lidar_cloud(normals=True).with_(covariances=cov)
    m = c.transformed(T)
    np.testing.assert_allclose(m.points, (R @ c.points.T).T + t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(m.normals, (R @ c.normals.T).T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(m.covariances, np.einsum("ij,njk,lk->nil", R, cov, R), rtol=0, atol=1e-11)
    assert_same_attributes(m, c)
    np.testing.assert_allclose(m.transformed(lie.inverse(T)).points, c.points, atol=1e-12)
    scan = Cloud(rng.normal(size=(5, 2)), ordered=True, beam_index=np.arange(5), angle_min=-1.0, angle_increment=0.5)
    moved = scan.transformed(lie.from_xytheta(1.0, 2.0, 0.5))
    assert moved.ordered and moved.beam_index is not None and moved.angle_min is None
    with pytest.raises(RegistrationError, match=r"\(4, 4\)"):
        c.transformed(np.eye(3))
    with pytest.raises(RegistrationError, match="finite"):
        c.transformed(np.full((4, 4), np.nan))


# ----------------------------------------------------------------------------------------------
# round trips


@pytest.mark.parametrize("float32", [False, True])
def test_pcd_binary_round_trip_keeps_names_values_and_types(float32):
    c = lidar_cloud(normals=True)
    data = encode_pcd(c, float32=float32)
    header = data[: data.index(b"DATA")].decode()
    assert "FIELDS x y z normal_x normal_y normal_z intensity ring t label rgb descriptor\n" in header
    assert "TYPE F F F F F F F U F I F F\n" in header and "COUNT 1 1 1 1 1 1 1 1 1 1 1 4\n" in header
    back = read_pcd(data, "a.pcd")
    assert_same_attributes(back, c)
    want = c.points.astype(np.float32) if float32 else c.points
    np.testing.assert_array_equal(back.points, want)


def test_pcd_ascii_round_trip_and_pcl_packed_colour():
    c = lidar_cloud()
    data = encode_pcd(c, ascii=True)
    header = data[: data.index(b"DATA")].decode()
    assert "TYPE F F F F U F I U F\n" in header  # rgb: TYPE U, as PCL writes ASCII colour
    assert b"nan" not in data  # the opaque colours are NaN as floats: written as their bits
    back = read_pcd(data, "a.pcd")
    np.testing.assert_array_equal(back.points, c.points)
    assert_same_attributes(back, c, skip=("rgb",))
    assert back.attributes is not None and c.attributes is not None
    assert back.attributes["rgb"].dtype == np.uint32
    np.testing.assert_array_equal(back.attributes["rgb"], c.attributes["rgb"].view(np.uint32))


def test_pcd_ascii_64_bit_integers_are_exact():
    big = np.array([2**63 - 1, -(2**63), 2**53 + 1, 7], dtype=np.int64)
    c = Cloud(np.ones((4, 3)), attributes={"id": big, "u": np.array([2**64 - 1] * 4, dtype=np.uint64)})
    back = read_pcd(encode_pcd(c, ascii=True), "a.pcd")
    assert_same_attributes(back, c)


def test_pcd_written_attributes_are_what_open3d_reads(tmp_path):
    c = lidar_cloud()
    assert c.attributes is not None
    for ascii in (False, True):
        path = tmp_path / f"a{int(ascii)}.pcd"
        path.write_bytes(encode_pcd(c, ascii=ascii, float32=True))
        ref = o3d.t.io.read_point_cloud(str(path))
        np.testing.assert_array_equal(ref.point.intensity.numpy()[:, 0], c.attributes["intensity"])
        np.testing.assert_array_equal(ref.point.ring.numpy()[:, 0], c.attributes["ring"])
        np.testing.assert_array_equal(ref.point.t.numpy()[:, 0], c.attributes["t"])
        # the packed colour is Open3D's colours (0xAARRGGBB -> r, g, b in [0, 1])
        bits = c.attributes["rgb"].view(np.uint32)
        rgb = np.stack([(bits >> 16) & 255, (bits >> 8) & 255, bits & 255], axis=1) / 255.0
        np.testing.assert_allclose(np.asarray(o3d.io.read_point_cloud(str(path)).colors), rgb, atol=1e-6)


def test_pcd_binary_compressed_attributes_from_open3d(tmp_path):
    rng = np.random.default_rng(5)
    n = 500
    pc = o3d.t.geometry.PointCloud(o3d.core.Tensor(rng.normal(size=(n, 3)).astype(np.float32)))
    inten = rng.random((n, 1)).astype(np.float32)
    ring = rng.integers(0, 64, (n, 1)).astype(np.uint16)
    pc.point.intensity = o3d.core.Tensor(inten)
    pc.point.ring = o3d.core.Tensor(ring)
    path = tmp_path / "c.pcd"
    assert o3d.t.io.write_point_cloud(str(path), pc, compressed=True)
    data = path.read_bytes()
    assert b"DATA binary_compressed" in data[:400]
    back = read_pcd(data, "c.pcd")
    np.testing.assert_array_equal(back.points, pc.point.positions.numpy())
    assert back.attributes is not None and set(back.attributes) == {"intensity", "ring"}
    assert back.attributes["intensity"].dtype == np.float32 and back.attributes["ring"].dtype == np.uint16
    np.testing.assert_array_equal(back.attributes["intensity"], inten[:, 0])
    np.testing.assert_array_equal(back.attributes["ring"], ring[:, 0])
    # and through our writer again: binary, the same values
    assert_same_attributes(read_pcd(encode_pcd(back), "d.pcd"), back)


def test_pcd_fields_with_counts_padding_and_partial_normals():
    n = 3
    rec = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("_", "u1", (3,)), ("hist", "<f4", (5,)),
                             ("normal_x", "<f4"), ("x2", "<i2")])
    rec["x"], rec["y"], rec["z"] = 1.0, 2.0, 3.0
    rec["hist"] = np.arange(15, dtype=np.float32).reshape(3, 5)
    rec["normal_x"] = [0.1, 0.2, 0.3]
    rec["x2"] = [-1, 0, 1]
    header = ("VERSION 0.7\nFIELDS x y z _ hist normal_x x\nSIZE 4 4 4 1 4 4 2\nTYPE F F F U F F I\n"
              f"COUNT 1 1 1 3 5 1 1\nWIDTH {n}\nHEIGHT 1\nPOINTS {n}\nDATA binary\n").encode()
    c = read_pcd(header + rec.tobytes(), "h.pcd")
    assert c.normals is None and c.attributes is not None
    assert list(c.attributes) == ["hist", "normal_x"]  # padding "_" and the repeated "x" are not attributes
    np.testing.assert_array_equal(c.attributes["hist"], rec["hist"])
    np.testing.assert_array_equal(c.attributes["normal_x"], rec["normal_x"])


@pytest.mark.parametrize("float32", [False, True])
def test_ply_round_trip(float32):
    c = lidar_cloud(normals=True)
    data = encode_ply(c, float32=float32)
    assert b"property float intensity\nproperty ushort ring\nproperty double t\nproperty int label\n" in data
    assert b"property float descriptor_0\n" in data and b"property float descriptor_3\n" in data
    back = read_ply(data, "a.ply")
    assert back.attributes is not None and c.attributes is not None
    single = {k: a for k, a in c.attributes.items() if a.ndim == 1}
    assert_same_attributes(back.with_(attributes={k: back.attributes[k] for k in single}), c.with_(attributes=single))
    np.testing.assert_array_equal(np.stack([back.attributes[f"descriptor_{j}"] for j in range(4)], axis=1),
                                  c.attributes["descriptor"])
    np.testing.assert_array_equal(back.points, c.points.astype(np.float32) if float32 else c.points)


def test_ply_colours_ascii_and_big_endian():
    rows = "1 2 3 255 0 17 0.5\n4 5 6 1 2 3 -0.25\n"
    props = "property float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\n" \
            "property uchar blue\nproperty double quality\n"
    ascii_ply = f"ply\nformat ascii 1.0\nelement vertex 2\n{props}end_header\n{rows}".encode()
    big = [("x", ">f4"), ("y", ">f4"), ("z", ">f4"), ("r", "u1"), ("g", "u1"), ("b", "u1"), ("q", ">f8")]
    rec = np.array([(1, 2, 3, 255, 0, 17, 0.5), (4, 5, 6, 1, 2, 3, -0.25)], dtype=big)
    big_ply = f"ply\nformat binary_big_endian 1.0\nelement vertex 2\n{props}end_header\n".encode() + rec.tobytes()
    for data in (ascii_ply, big_ply):
        c = read_ply(data, "c.ply")
        assert c.attributes is not None and list(c.attributes) == ["red", "green", "blue", "quality"]
        assert c.attributes["red"].dtype == np.uint8 and c.attributes["quality"].dtype == np.float64
        np.testing.assert_array_equal(c.attributes["red"], [255, 1])
        np.testing.assert_array_equal(c.attributes["blue"], [17, 3])
        np.testing.assert_array_equal(c.attributes["quality"], [0.5, -0.25])
        back = read_ply(encode_ply(c), "d.ply")
        assert_same_attributes(back, c)


def test_writers_refuse_unwritable_attribute_names():
    pts = np.ones((2, 3))
    with pytest.raises(RegistrationError, match="ASCII words"):
        encode_pcd(Cloud(pts, attributes={"two words": np.ones(2)}))
    with pytest.raises(RegistrationError, match="taken by the coordinates"):
        encode_ply(Cloud(pts, attributes={"x": np.ones(2)}))
    with pytest.raises(RegistrationError, match="written twice"):
        encode_ply(Cloud(pts, attributes={"c": np.ones((2, 2)), "c_1": np.ones(2)}))


def test_kitti_bin_intensity_round_trip():
    rng = np.random.default_rng(2)
    rec = rng.random((N, 4)).astype("<f4")
    c = read_kitti_bin(rec.tobytes(), "000000.bin")
    assert c.attributes is not None and list(c.attributes) == ["intensity"]
    assert c.attributes["intensity"].dtype == np.float32
    np.testing.assert_array_equal(c.attributes["intensity"], rec[:, 3])
    assert encode_kitti_bin(c) == rec.tobytes()
    plain = np.frombuffer(encode_kitti_bin(c.with_(attributes=None)), dtype="<f4").reshape(-1, 4)
    np.testing.assert_array_equal(plain[:, 3], 0.0)
    np.testing.assert_array_equal(plain[:, :3], rec[:, :3])
    with pytest.raises(RegistrationError, match="one intensity per point"):
        encode_kitti_bin(c.with_(attributes={"intensity": np.ones((N, 2))}))


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_attributes(suffix):
    n = 25
    rng = np.random.default_rng(4)
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = [0.001] * 3
    las = laspy.LasData(header)
    las.x, las.y, las.z = rng.normal(size=(3, n)) * 10
    las.intensity = rng.integers(0, 65536, n)
    las.classification = rng.integers(0, 32, n)
    las.return_number = rng.integers(1, 6, n)
    las.gps_time = rng.random(n) * 1e5
    las.red, las.green, las.blue = rng.integers(0, 65536, (3, n))
    buf = io.BytesIO()
    las.write(buf, do_compress=suffix == ".laz")
    c = read_las(buf.getvalue(), "a" + suffix)
    assert c.attributes is not None
    assert list(c.attributes) == ["intensity", "classification", "return_number", "gps_time", "red", "green", "blue"]
    for k in c.attributes:
        np.testing.assert_array_equal(c.attributes[k], np.asarray(las[k]), err_msg=k)
    assert c.attributes["intensity"].dtype == np.uint16 and c.attributes["gps_time"].dtype == np.float64
    # and into a PLY file: the LAS attributes survive a format change
    assert_same_attributes(read_ply(encode_ply(c), "b.ply"), c)


def test_pts_intensity_and_colour():
    two_blocks = b"2\n1 2 3 -100 255 0 7\n4 5 6 20 1 2 3\n1\n7 8 9 30 4 5 6\n"
    c = read_pts(two_blocks, "a.pts")
    assert c.attributes is not None and list(c.attributes) == ["intensity", "red", "green", "blue"]
    np.testing.assert_array_equal(c.attributes["intensity"], [-100, 20, 30])
    np.testing.assert_array_equal(c.attributes["red"], [255, 1, 4])
    assert c.attributes["red"].dtype == np.uint8
    mixed = read_pts(b"1\n1 2 3 -100 255 0 7\n1\n7 8 9 30\n", "b.pts")  # the second block has no colour
    assert mixed.attributes is not None and list(mixed.attributes) == ["intensity"]
    assert read_pts(b"1\n1 2 3\n", "c.pts").attributes is None


# ----------------------------------------------------------------------------------------------
# real files


def test_real_ply_keeps_its_intensity():
    """The lidar pair (CloudCompare PLY) carries ``scalar_intensity``: read as Open3D reads it."""
    path = DATA / "lidar-pair" / "source.ply"
    c = load_cloud(path)
    assert c.attributes is not None and list(c.attributes) == ["scalar_intensity"]
    inten = c.attributes["scalar_intensity"]
    ref = o3d.t.io.read_point_cloud(str(path)).point.scalar_intensity.numpy()[:, 0]
    assert inten.dtype == np.float32 and len(inten) == len(c) == 69792
    np.testing.assert_array_equal(inten, ref)
    assert inten.max() > inten.min()  # a real signal, not a constant column


def test_real_pcd_keeps_its_curvature():
    """No bundled PCD has intensity; bun0.pcd's extra field is PCL's ``curvature``."""
    path = DATA / "bunny-pcl" / "bun0.pcd"
    c = load_cloud(path)
    assert c.normals is not None and c.attributes is not None and list(c.attributes) == ["curvature"]
    ref = o3d.t.io.read_point_cloud(str(path)).point.curvature.numpy()[:, 0]
    np.testing.assert_array_equal(c.attributes["curvature"], ref)


# ----------------------------------------------------------------------------------------------
# aligned_cloud


def _with_invalid_rows() -> tuple[Cloud, np.ndarray]:
    c = lidar_cloud(normals=True)
    pts, nrm = c.points.copy(), c.normals.copy()
    pts[[0, 7]] = 0.0  # "no return"
    pts[3, 1] = np.nan
    pts[11] = [np.inf, 1.0, 2.0]
    nrm[20, 2] = np.nan  # registration drops a point without a normal too
    pts[30] = [0.0, 0.0, 1e-9]  # near the origin is a point; only exactly (0, 0, 0) is "no return"
    valid = np.ones(N, dtype=bool)
    valid[[0, 7, 3, 11, 20]] = False
    return c.with_(points=pts, normals=nrm), valid


def test_aligned_cloud_writes_only_valid_points_moved_with_their_attributes(tmp_path):
    src, valid = _with_invalid_rows()
    assert src.attributes is not None
    T = lie.exp_se3(np.array([1.0, 2.0, -0.5, 0.1, 0.2, -0.3]))
    out, n_invalid = aligned_cloud(T, src)
    assert n_invalid == 5 and len(out) == N - 5
    np.testing.assert_array_equal(valid, valid_mask(src))
    np.testing.assert_allclose(out.points, src.points[valid] @ T[:3, :3].T + T[:3, 3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.normals, src.normals[valid] @ T[:3, :3].T, rtol=0, atol=1e-12)
    assert out.attributes is not None
    for k, a in src.attributes.items():  # attributes follow their points through the mask
        np.testing.assert_array_equal(bits(out.attributes[k]), bits(a[valid]), err_msg=k)
    # the same points registration used (preprocess.drop_invalid), moved
    used, n_drop = drop_invalid(src, "source", 1)
    assert n_drop == n_invalid
    np.testing.assert_allclose(used.transformed(T).points, out.points, rtol=0, atol=0)
    # written and read back: no point at the sensor's moved origin, attributes row-aligned
    for name in ("aligned.ply", "aligned.pcd"):
        save_cloud(tmp_path / name, out)
        back = load_cloud(tmp_path / name)
        assert len(back) == N - 5 and np.all(np.isfinite(back.points))
        assert not np.any(np.all(back.points == T[:3, 3], axis=1))  # where (0, 0, 0) would have gone
        np.testing.assert_array_equal(back.points, out.points)
        assert back.attributes is not None
        np.testing.assert_array_equal(back.attributes["ring"], src.attributes["ring"][valid])
        np.testing.assert_array_equal(back.attributes["t"], src.attributes["t"][valid])


def test_aligned_cloud_without_invalid_points_or_attributes_and_in_2d():
    c = Cloud(np.random.default_rng(0).normal(size=(10, 2)))
    T = lie.from_xytheta(1.0, -2.0, 0.7)
    out, n_invalid = aligned_cloud(T, c)
    assert n_invalid == 0 and out.attributes is None
    np.testing.assert_allclose(out.points, lie.transform_points(T, c.points), rtol=0, atol=1e-12)
    none_valid, n = aligned_cloud(T, Cloud(np.zeros((3, 2))))
    assert n == 3 and len(none_valid) == 0
    with pytest.raises(RegistrationError, match=r"\(3, 3\)"):
        aligned_cloud(np.eye(4), c)
