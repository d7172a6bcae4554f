"""Tests of core.io.pointcloud_io: PLY/STL/OBJ/XYZ/MAT reading, PLY writing, malformed input.

Files are built in tmp_path; round trips are hypothesis property tests.
"""
from __future__ import annotations

import struct

import numpy as np
import pytest
import scipy.io
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from core.errors import PointCloudError, PointCloudFormatError
from core.io.pointcloud_io import parse_point_cloud, ply_bytes, read_point_cloud, write_ply
from core.pointcloud import PointCloud

# --------------------------------------------------------------------------- strategies

_ATTR_DTYPES = [np.uint8, np.int8, np.int16, np.uint16, np.int32, np.uint32,
                np.float32, np.float64, np.int64, np.bool_]
_ATTR_NAMES = ["depth", "source", "quality", "uv", "label.k", "_t", "intensity-2"]


@st.composite
def clouds(draw):
    n = draw(st.integers(1, 25))
    coord = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, width=64)
    points = draw(hnp.arrays(np.float64, (n, 3), elements=coord))
    normals = draw(st.none() | hnp.arrays(np.float64, (n, 3), elements=coord))
    attrs = {}
    for name in draw(st.lists(st.sampled_from(_ATTR_NAMES), unique=True, max_size=4)):
        dt = np.dtype(draw(st.sampled_from(_ATTR_DTYPES)))
        width = draw(st.sampled_from([0, 1, 2, 3]))
        shape = (n,) if width == 0 else (n, width)
        if dt.kind == "f":
            elements = st.floats(width=dt.itemsize * 8, allow_nan=True, allow_infinity=True)
        elif dt.kind == "b":
            elements = st.booleans()
        elif dt.itemsize == 8:
            elements = st.integers(-2**31, 2**31 - 1)
        else:
            info = np.iinfo(dt)
            elements = st.integers(int(info.min), int(info.max))
        attrs[name] = draw(hnp.arrays(dt, shape, elements=elements))
    if draw(st.booleans()):
        attrs["colour"] = draw(hnp.arrays(np.uint8, (n, 3)))
    return PointCloud(points, normals, attrs)


def _assert_same_cloud(got: PointCloud, cloud: PointCloud, coord_dtype: str) -> None:
    expect = cloud.points.astype(coord_dtype).astype(np.float64)
    np.testing.assert_array_equal(got.points, expect)
    if cloud.normals is None:
        assert got.normals is None
    else:
        np.testing.assert_array_equal(got.normals, cloud.normals.astype(coord_dtype).astype(np.float64))
    assert list(got.attributes) == list(cloud.attributes)
    for name, values in cloud.attributes.items():
        assert got.attributes[name].dtype == values.dtype, name
        assert got.attributes[name].shape == values.shape, name
        np.testing.assert_array_equal(got.attributes[name], values, err_msg=name)


# --------------------------------------------------------------------------- PLY round trips


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cloud=clouds(), binary=st.booleans(), coord_dtype=st.sampled_from(["float32", "float64"]))
def test_ply_round_trip_keeps_values_names_and_dtypes(tmp_path, cloud, binary, coord_dtype):
    path = tmp_path / "c.ply"
    write_ply(path, cloud, binary=binary, coord_dtype=coord_dtype)
    assert path.read_bytes() == ply_bytes(cloud, binary=binary, coord_dtype=coord_dtype)
    _assert_same_cloud(read_point_cloud(path), cloud, coord_dtype)


@settings(max_examples=30, deadline=None)
@given(cloud=clouds(), binary=st.booleans())
def test_ply_bytes_are_deterministic(cloud, binary):
    copy = PointCloud(cloud.points.copy(), None if cloud.normals is None else cloud.normals.copy(),
                      {k: v.copy() for k, v in cloud.attributes.items()})
    assert ply_bytes(cloud, binary=binary) == ply_bytes(copy, binary=binary)


def test_binary_ply_layout_is_little_endian_float32_with_uchar_colour():
    cloud = PointCloud(np.array([[1.0, 2.0, 3.0]]), np.array([[0.0, 0.0, 1.0]]),
                       {"colour": np.array([[10, 20, 30]], np.uint8)})
    data = ply_bytes(cloud)
    head, body = data.split(b"end_header\n")
    assert b"format binary_little_endian 1.0" in head
    assert b"property float x" in head and b"property uchar red" in head
    assert body == struct.pack("<6f3B", 1, 2, 3, 0, 0, 1, 10, 20, 30)


def test_write_ply_rejects_attributes_ply_cannot_hold():
    n = 3
    pts = np.zeros((n, 3))
    for attrs in ({"c": np.zeros(n, complex)}, {"bad name": np.zeros(n)},
                  {"big": np.array([0, 0, 2**40])}, {"cube": np.zeros((n, 2, 2))},
                  {"x": np.zeros(n)}):
        with pytest.raises(PointCloudError):
            ply_bytes(PointCloud(pts, None, attrs))
    with pytest.raises(PointCloudError, match="float64"):
        ply_bytes(PointCloud(np.array([[1e300, 0, 0]])), coord_dtype="float32")
    with pytest.raises(PointCloudError, match="coord_dtype"):
        ply_bytes(PointCloud(pts), coord_dtype="int32")


def test_write_ply_is_atomic_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "sub" / "c.ply"
    write_ply(path, PointCloud(np.ones((2, 3))))
    assert [p.name for p in path.parent.iterdir()] == ["c.ply"]


# --------------------------------------------------------------------------- foreign PLY files

_FOREIGN_HEADER = """ply
format {fmt} 1.0
comment made by another scanner
obj_info sensor 42
element vertex 3
property short x
property float y
property double z
property float nx
property float ny
property float nz
property uchar red
property uchar green
property uchar blue
property ushort intensity
element face 2
property list uchar int vertex_indices
property uchar flags
element edge 1
property int vertex1
property int vertex2
end_header
"""
_VERTS = [(1, 2.5, 3.25, 0, 0, 1, 255, 0, 10, 1000),
          (-4, 5.5, 6.0, 0, 1, 0, 1, 2, 3, 0),
          (7, -8.0, 9.5, 1, 0, 0, 9, 9, 9, 65535)]
_FACES = [(3, [0, 1, 2], 7), (4, [0, 1, 2, 0], 8)]  # mixed sizes: the record walk
_EDGE = (0, 2)


def _foreign_binary(endian: str, faces=_FACES) -> bytes:
    fmt = "binary_little_endian" if endian == "<" else "binary_big_endian"
    body = b"".join(struct.pack(endian + "hfd3f3BH", *v) for v in _VERTS)
    for count, idx, flag in faces:
        body += struct.pack(endian + "B", count) + struct.pack(endian + f"{count}i", *idx)
        body += struct.pack(endian + "B", flag)
    body += struct.pack(endian + "2i", *_EDGE)
    return _FOREIGN_HEADER.format(fmt=fmt).encode() + body


def _foreign_ascii(faces=_FACES) -> bytes:
    lines = [" ".join(str(x) for x in v) for v in _VERTS]
    lines += [f"{c} {' '.join(map(str, idx))} {flag}" for c, idx, flag in faces]
    lines.append(f"{_EDGE[0]} {_EDGE[1]}")
    return (_FOREIGN_HEADER.format(fmt="ascii") + "\n".join(lines) + "\n").encode()


def _check_foreign(cloud: PointCloud):
    v = np.array(_VERTS, dtype=np.float64)
    np.testing.assert_array_equal(cloud.points, v[:, :3])
    np.testing.assert_array_equal(cloud.normals, v[:, 3:6])
    assert set(cloud.attributes) == {"colour", "intensity"}
    assert cloud.attributes["colour"].dtype == np.uint8
    np.testing.assert_array_equal(cloud.attributes["colour"], v[:, 6:9])
    assert cloud.attributes["intensity"].dtype == np.uint16
    np.testing.assert_array_equal(cloud.attributes["intensity"], [1000, 0, 65535])


@pytest.mark.parametrize("endian", ["<", ">"])
@pytest.mark.parametrize("faces", [_FACES, [(3, [0, 1, 2], 7), (3, [2, 1, 0], 8)]],
                         ids=["mixed-faces", "triangles"])
def test_binary_ply_with_faces_lists_and_other_elements(tmp_path, endian, faces):
    path = tmp_path / "scan.PLY"  # extension is case-insensitive
    path.write_bytes(_foreign_binary(endian, faces))
    _check_foreign(read_point_cloud(path))


@pytest.mark.parametrize("faces", [_FACES, [(3, [0, 1, 2], 7), (3, [2, 1, 0], 8)]],
                         ids=["mixed-faces", "triangles"])
def test_ascii_ply_with_faces_lists_and_other_elements(tmp_path, faces):
    path = tmp_path / "scan.ply"
    path.write_bytes(_foreign_ascii(faces).replace(b"\n", b"\r\n"))
    _check_foreign(read_point_cloud(path))


def test_binary_ply_with_list_property_on_vertices_reads_scalars():
    header = ("ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
              "property list uchar float tex\nproperty float y\nproperty float z\nend_header\n")
    body = b""
    for i, k in enumerate([1, 0, 3]):
        body += struct.pack("<fB", i, k) + struct.pack(f"<{k}f", *range(k)) + struct.pack("<2f", 10 + i, 20 + i)
    cloud = parse_point_cloud(header.encode() + body, "ply")
    np.testing.assert_array_equal(cloud.points, [[0, 10, 20], [1, 11, 21], [2, 12, 22]])
    assert cloud.attributes == {}


def test_open3d_reads_what_we_write_and_we_read_what_open3d_writes(tmp_path):
    from core.open3d_loader import o3d

    rng = np.random.default_rng(3)
    cloud = PointCloud(rng.normal(size=(50, 3)) * 10, rng.normal(size=(50, 3)),
                       {"colour": rng.integers(0, 256, (50, 3)).astype(np.uint8)})
    ours = tmp_path / "ours.ply"
    write_ply(ours, cloud, coord_dtype="float64")
    pcd = o3d.io.read_point_cloud(str(ours))
    np.testing.assert_allclose(np.asarray(pcd.points), cloud.points)
    np.testing.assert_allclose(np.asarray(pcd.colors) * 255, cloud.attributes["colour"], atol=0.5)
    theirs = tmp_path / "theirs.ply"
    for ascii_mode in (False, True):
        assert o3d.io.write_point_cloud(str(theirs), pcd, write_ascii=ascii_mode)
        back = read_point_cloud(theirs)
        tol = 1e-4 if ascii_mode else 1e-9  # Open3D's ascii writer keeps 6 significant digits
        np.testing.assert_allclose(back.points, cloud.points, rtol=tol)
        np.testing.assert_allclose(back.normals, cloud.normals, rtol=tol, atol=tol)
        np.testing.assert_array_equal(back.attributes["colour"], cloud.attributes["colour"])


# --------------------------------------------------------------------------- malformed PLY


def _simple_binary(n: int = 4) -> bytes:
    return ply_bytes(PointCloud(np.arange(3 * n, dtype=float).reshape(n, 3)))


def test_binary_ply_truncated_by_one_byte(tmp_path):
    path = tmp_path / "t.ply"
    path.write_bytes(_simple_binary()[:-1])
    with pytest.raises(PointCloudFormatError, match=r"t\.ply.*truncated.*3 whole records"):
        read_point_cloud(path)


def test_binary_ply_truncated_by_a_whole_vertex(tmp_path):
    path = tmp_path / "t.ply"
    path.write_bytes(_simple_binary()[:-12])
    with pytest.raises(PointCloudFormatError, match=r"truncated.*declares 4 records.*3 whole records"):
        read_point_cloud(path)


def test_ascii_ply_truncated_by_a_whole_vertex(tmp_path):
    data = ply_bytes(PointCloud(np.ones((4, 3))), binary=False)
    path = tmp_path / "t.ply"
    path.write_bytes(data[: data.rstrip().rfind(b"\n") + 1])
    with pytest.raises(PointCloudFormatError, match=r"truncated.*only 3 whole records"):
        read_point_cloud(path)


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_binary_ply_cut_anywhere_is_a_format_error(data):
    full = ply_bytes(PointCloud(np.arange(15.0).reshape(5, 3), np.ones((5, 3)),
                                {"q": np.arange(5, dtype=np.uint16)}))
    cut = data.draw(st.integers(0, len(full) - 1))
    with pytest.raises(PointCloudFormatError):
        parse_point_cloud(full[:cut], "ply", name="cut.ply")


@pytest.mark.parametrize("binary", [True, False])
def test_header_claiming_more_vertices_than_the_body_holds(binary):
    data = ply_bytes(PointCloud(np.ones((4, 3))), binary=binary).replace(b"vertex 4", b"vertex 5")
    with pytest.raises(PointCloudFormatError, match="truncated"):
        parse_point_cloud(data, "ply", name="lie.ply")


@pytest.mark.parametrize("binary", [True, False])
def test_header_claiming_fewer_vertices_than_the_body_holds(binary):
    data = ply_bytes(PointCloud(np.ones((4, 3))), binary=binary).replace(b"vertex 4", b"vertex 3")
    with pytest.raises(PointCloudFormatError, match=r"lie\.ply.*do not match the body"):
        parse_point_cloud(data, "ply", name="lie.ply")


@pytest.mark.parametrize("binary", [True, False])
def test_nan_coordinates_are_counted_and_named(tmp_path, binary):
    pts = np.ones((5, 3))
    good = ply_bytes(PointCloud(pts), binary=binary)
    if binary:
        head, body = good.split(b"end_header\n")
        arr = np.frombuffer(body, "<f4").copy().reshape(5, 3)
        arr[1, 0] = np.nan
        arr[3, 2] = np.inf
        data = head + b"end_header\n" + arr.tobytes()
    else:
        head, body = good.split(b"end_header\n")
        lines = body.split(b"\n")
        lines[1] = b"nan 1 1"
        data = head + b"end_header\n" + b"\n".join(lines)
    path = tmp_path / "nan.ply"
    path.write_bytes(data)
    with pytest.raises(PointCloudError, match=rf"nan\.ply.*{2 if binary else 1} of 5 points have NaN"):
        read_point_cloud(path)


@pytest.mark.parametrize("binary", [True, False])
def test_zero_points_is_an_error(tmp_path, binary):
    path = tmp_path / "empty.ply"
    path.write_bytes(ply_bytes(PointCloud(np.zeros((0, 3))), binary=binary))
    with pytest.raises(PointCloudFormatError, match=r"empty\.ply.*contains no points"):
        read_point_cloud(path)


def test_garbage_with_ply_name(tmp_path):
    path = tmp_path / "garbage.ply"
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 500).astype(np.uint8).tobytes())
    with pytest.raises(PointCloudFormatError, match=r"garbage\.ply.*not a PLY file"):
        read_point_cloud(path)


@pytest.mark.parametrize("ext", [".ply", ".stl", ".obj", ".xyz", ".mat"])
def test_empty_file(tmp_path, ext):
    path = tmp_path / f"empty{ext}"
    path.write_bytes(b"")
    with pytest.raises(PointCloudFormatError, match=rf"empty\{ext}.*empty"):
        read_point_cloud(path)


def test_unknown_extension_and_format(tmp_path):
    path = tmp_path / "cloud.pcd"
    path.write_bytes(b"x")
    with pytest.raises(PointCloudFormatError, match=r"cloud\.pcd.*unknown point-cloud extension"):
        read_point_cloud(path)
    with pytest.raises(PointCloudFormatError, match="unknown point-cloud format"):
        read_point_cloud(path, format="pcd")
    with pytest.raises(PointCloudFormatError, match="cannot read"):
        read_point_cloud(tmp_path / "missing.ply")


@pytest.mark.parametrize("header, problem", [
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
     "property float z\n", "no 'end_header'"),
    ("ply\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
     "no 'format' line"),
    ("ply\nformat binary_middle_endian 1.0\nend_header\n", "format must be"),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float128 x\nend_header\n", "known type"),
    ("ply\nformat ascii 1.0\nelement vertex one\nend_header\n", "element <name> <count>"),
    ("ply\nformat ascii 1.0\nproperty float x\nend_header\n", "before any element"),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float x\nend_header\n",
     "declared twice"),
    ("ply\nformat ascii 1.0\nwhatever\nend_header\n", "unknown header keyword"),
    ("ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n3 0 1 2\n",
     "no 'vertex' element"),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n",
     "no z property"),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
     "property float z\nend_header", "body is missing"),
])
def test_garbled_headers(header, problem):
    with pytest.raises(PointCloudFormatError, match=problem):
        parse_point_cloud(header.encode(), "ply", name="h.ply")


def test_non_numeric_and_non_integral_ascii_values():
    head = ("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
            "property float z\nproperty uchar k\nend_header\n")
    with pytest.raises(PointCloudFormatError, match=r"non-numeric value 'abc' on body line 2"):
        parse_point_cloud((head + "1 2 3 4\n1 abc 3 4\n").encode(), "ply")
    with pytest.raises(PointCloudFormatError, match="declared uchar but holds 2.5"):
        parse_point_cloud((head + "1 2 3 4\n1 2 3 2.5\n").encode(), "ply")
    with pytest.raises(PointCloudFormatError, match="declared uchar but holds 300"):
        parse_point_cloud((head + "1 2 3 300\n1 2 3 4\n").encode(), "ply")


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_arbitrary_bytes_after_a_ply_header_start_fail_cleanly(blob):
    for prefix in (b"ply\n", b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n"
                   b"property float y\nproperty float z\nend_header\n"):
        try:
            cloud = parse_point_cloud(prefix + blob, "ply")
        except PointCloudError:
            continue
        assert len(cloud) > 0 and np.all(np.isfinite(cloud.points))


# --------------------------------------------------------------------------- STL

_TRIS = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]],
                  [[1, 0, 0], [1, 1, 0], [0, 1, 0]],
                  [[0, 0, 0], [0, 1, 0], [0, 0, 1]]], dtype=np.float32)
_TRI_NORMALS = np.array([[0, 0, 1], [0, 0, 1], [-1, 0, 0]], dtype=np.float32)


def _binary_stl(tris=_TRIS, normals=_TRI_NORMALS) -> bytes:
    dt = np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec = np.zeros(len(tris), dt)
    rec["n"], rec["v"] = normals, tris
    return b"solid but actually binary".ljust(80, b" ") + struct.pack("<I", len(tris)) + rec.tobytes()


def _ascii_stl(tris=_TRIS, normals=_TRI_NORMALS) -> bytes:
    out = ["solid part"]
    for t, n in zip(tris, normals):
        out += [f"  facet normal {n[0]:e} {n[1]:e} {n[2]:e}", "    outer loop"]
        out += [f"      vertex {p[0]:e} {p[1]:e} {p[2]:e}" for p in t]
        out += ["    endloop", "  endfacet"]
    return ("\n".join(out + ["endsolid part"]) + "\n").encode()


_UNIQUE = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1]], dtype=np.float64)


@pytest.mark.parametrize("maker", [_binary_stl, _ascii_stl], ids=["binary", "ascii"])
def test_stl_vertices_deduplicated_in_first_seen_order_with_normals(tmp_path, maker):
    path = tmp_path / "part.stl"
    path.write_bytes(maker())
    cloud = read_point_cloud(path)
    np.testing.assert_array_equal(cloud.points, _UNIQUE)
    s, r = 1 / np.sqrt(2), 1 / np.sqrt(5)  # normalised sums of the facet normals around each vertex
    np.testing.assert_allclose(cloud.normals,
                               [[-s, 0, s], [0, 0, 1], [-r, 0, 2 * r], [0, 0, 1], [-1, 0, 0]])


def test_stl_without_facet_normals_has_no_normals():
    cloud = parse_point_cloud(_binary_stl(normals=np.zeros((3, 3), np.float32)), "stl")
    assert cloud.normals is None and len(cloud) == 5


def test_stl_negative_zero_deduplicates_with_zero():
    tris = _TRIS.copy()
    tris[1, 0, 1] = -0.0  # (1, -0, 0) is the same vertex as (1, 0, 0)
    assert len(parse_point_cloud(_binary_stl(tris), "stl")) == 5


def test_stl_truncated_and_malformed():
    with pytest.raises(PointCloudFormatError, match="binary STL is truncated.*2 whole triangles"):
        parse_point_cloud(_binary_stl()[:-1], "stl", name="p.stl")
    with pytest.raises(PointCloudFormatError, match="ascii STL is truncated"):
        parse_point_cloud(_ascii_stl()[:-30], "stl")
    with pytest.raises(PointCloudFormatError, match="contains no points"):
        parse_point_cloud(_binary_stl(_TRIS[:0], _TRI_NORMALS[:0]), "stl")
    with pytest.raises(PointCloudFormatError, match="too short"):
        parse_point_cloud(b"hello", "stl")
    with pytest.raises(PointCloudFormatError, match="non-numeric vertex"):
        parse_point_cloud(_ascii_stl().replace(b"vertex 1.0", b"vertex x1.0", 1), "stl")


# --------------------------------------------------------------------------- OBJ, XYZ, MAT


def test_obj_vertices_normals_and_faces_ignored(tmp_path):
    text = ("# exported\nmtllib a.mtl\no finger\nv 1 2 3\nv 4 5 6 1.0\nv 7 8 9\n"
            "vn 0 0 1\nvn 0 1 0\nvn 1 0 0\nvt 0.5 0.5\nf 1//1 2//2 3//3\n")
    path = tmp_path / "f.obj"
    path.write_text(text)
    cloud = read_point_cloud(path)
    np.testing.assert_array_equal(cloud.points, [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    np.testing.assert_array_equal(cloud.normals, [[0, 0, 1], [0, 1, 0], [1, 0, 0]])
    fewer = text.replace("vn 1 0 0\n", "")
    assert parse_point_cloud(fewer.encode(), "obj").normals is None
    with pytest.raises(PointCloudFormatError, match="1 of 3 'v' lines"):
        parse_point_cloud(text.replace("v 7 8 9", "v 7 8").encode(), "obj")
    with pytest.raises(PointCloudFormatError, match="contains no points"):
        parse_point_cloud(b"# nothing\nf 1 2 3\n", "obj")


def test_xyz_whitespace_comma_comments_and_normals(tmp_path):
    path = tmp_path / "p.xyz"
    path.write_text("# x y z\n1 2 3\n4\t5   6 # trailing comment\n\n")
    np.testing.assert_array_equal(read_point_cloud(path).points, [[1, 2, 3], [4, 5, 6]])
    path.write_text("1, 2, 3, 0, 0, 1\n4,5,6,0,1,0\n")
    cloud = read_point_cloud(path)
    np.testing.assert_array_equal(cloud.normals, [[0, 0, 1], [0, 1, 0]])
    for bad, problem in [("1 2 3 4\n", "4 columns"), ("1 2 x\n", "cannot read"),
                         ("1 2 3\n1 2\n", "cannot read"), ("# only\n", "contains no points")]:
        with pytest.raises(PointCloudFormatError, match=problem):
            parse_point_cloud(bad.encode(), "xyz")


@settings(max_examples=40, deadline=None)
@given(pts=hnp.arrays(np.float64, st.tuples(st.integers(1, 20), st.just(3)),
                      elements=st.floats(-1e9, 1e9, allow_nan=False)),
       sep=st.sampled_from([" ", "\t", ", ", ","]))
def test_xyz_round_trip_property(pts, sep):
    text = "\n".join(sep.join(repr(float(v)) for v in row) for row in pts)
    np.testing.assert_array_equal(parse_point_cloud(text.encode(), "xyz").points, pts)


def test_mat_points_normals_and_transpose_rule(tmp_path):
    pts = np.arange(12, dtype=float).reshape(4, 3)
    path = tmp_path / "c.mat"
    scipy.io.savemat(path, {"points": pts, "normals": np.ones((4, 3))})
    cloud = read_point_cloud(path)
    np.testing.assert_array_equal(cloud.points, pts)
    np.testing.assert_array_equal(cloud.normals, np.ones((4, 3)))
    scipy.io.savemat(path, {"points": pts.T.astype(np.float32)})
    np.testing.assert_array_equal(read_point_cloud(path).points, pts)
    scipy.io.savemat(path, {"xyz": pts})
    with pytest.raises(PointCloudFormatError, match=r"no 'points' variable \(it has: xyz\)"):
        read_point_cloud(path)
    scipy.io.savemat(path, {"points": np.ones((4, 4))})
    with pytest.raises(PointCloudFormatError, match=r"expected \(N, 3\) or \(3, N\)"):
        read_point_cloud(path)
    scipy.io.savemat(path, {"points": np.zeros((0, 3))})
    with pytest.raises(PointCloudFormatError, match="contains no points"):
        read_point_cloud(path)


def test_mat_v73_says_to_resave_with_v7(tmp_path):
    header = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 2024 HDF5 schema 1.00 ."
    data = header.ljust(116, b" ") + b"\x00" * 8 + b"\x00\x02IM"
    path = tmp_path / "new.mat"
    path.write_bytes(data + b"\x89HDF\r\n\x1a\n" + b"\x00" * 400)
    with pytest.raises(PointCloudFormatError, match=r"new\.mat.*v7\.3.*'-v7'"):
        read_point_cloud(path)
    path.write_bytes(b"\x00\x02IM" * 50)
    with pytest.raises(PointCloudFormatError, match="MATLAB"):
        read_point_cloud(path)


# --------------------------------------------------------------------------- parser property test

_TYPES = {"char": "b", "uchar": "B", "short": "h", "ushort": "H", "int": "i", "uint": "I",
          "float": "f", "double": "d", "int8": "b", "uint16": "H", "float32": "f", "float64": "d"}


def _values(draw, code: str, n: int) -> list:
    if code in "fd":
        return draw(st.lists(st.floats(allow_nan=False, allow_infinity=False,
                                       width=32 if code == "f" else 64),
                             min_size=n, max_size=n))
    info = np.iinfo(np.dtype(code))
    return draw(st.lists(st.integers(int(info.min), int(info.max)), min_size=n, max_size=n))


@st.composite
def foreign_plys(draw):
    """A PLY written independently of the reader (struct / str), with what it must read back."""
    n = draw(st.integers(1, 8))
    extra = draw(st.lists(st.sampled_from(["a", "b", "c", "nx", "ny", "nz"]), unique=True, max_size=4))
    names = draw(st.permutations(["x", "y", "z"] + extra))
    types = {nm: draw(st.sampled_from(sorted(_TYPES))) for nm in names}
    columns = {nm: _values(draw, _TYPES[types[nm]], n) for nm in names}
    n_faces = draw(st.integers(0, 4))
    faces = [draw(st.lists(st.integers(0, n - 1), max_size=5)) for _ in range(n_faces)]
    count_type = draw(st.sampled_from(["uchar", "ushort", "uint", "char"]))
    encoding = draw(st.sampled_from(["ascii", "binary_little_endian", "binary_big_endian"]))
    header = ["ply", f"format {encoding} 1.0", f"element vertex {n}"]
    header += [f"property {types[nm]} {nm}" for nm in names]
    header += [f"element face {n_faces}", f"property list {count_type} int vertex_indices", "end_header"]
    head = ("\n".join(header) + "\n").encode()
    if encoding == "ascii":
        sep = draw(st.sampled_from([" ", "  ", "\t"]))
        rows = [sep.join(repr(columns[nm][i]) for nm in names) for i in range(n)]
        rows += [sep.join(map(str, [len(f)] + f)) for f in faces]
        body = ("\n".join(rows) + "\n").encode()
    else:
        e = "<" if encoding == "binary_little_endian" else ">"
        body = b"".join(struct.pack(e + "".join(_TYPES[types[nm]] for nm in names),
                                    *[columns[nm][i] for nm in names]) for i in range(n))
        body += b"".join(struct.pack(f"{e}{_TYPES[count_type]}{len(f)}i", len(f), *f) for f in faces)
    return head + body, names, types, columns


@settings(max_examples=150, deadline=None)
@given(foreign_plys())
def test_foreign_ply_property_types_orders_and_encodings(case):
    data, names, types, columns = case
    cloud = parse_point_cloud(data, "ply")

    def expect(nm):  # the value the file holds, in the declared type
        return np.array(columns[nm]).astype(np.dtype(_TYPES[types[nm]]))

    np.testing.assert_array_equal(cloud.points, np.column_stack([expect(c) for c in "xyz"]))
    has_normals = all(c in names for c in ("nx", "ny", "nz"))
    assert (cloud.normals is not None) == has_normals
    if has_normals:
        np.testing.assert_array_equal(cloud.normals, np.column_stack([expect(c) for c in ("nx", "ny", "nz")]))
    rest = [nm for nm in names if nm not in "xyz" and not (has_normals and nm in ("nx", "ny", "nz"))]
    assert list(cloud.attributes) == rest
    for nm in rest:
        assert cloud.attributes[nm].dtype == np.dtype(_TYPES[types[nm]])
        np.testing.assert_array_equal(cloud.attributes[nm], expect(nm))
