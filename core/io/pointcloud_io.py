"""Point-cloud file I/O: read PLY, STL, OBJ, XYZ and MATLAB .mat files; write PLY.

Every reader returns a validated :class:`core.pointcloud.PointCloud` or raises a typed error
naming the file (see ``docs/formats/pointclouds.md`` for the rules).
"""
from __future__ import annotations

import io
import re
import struct
import warnings
from itertools import chain
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.atomic import atomic_write_bytes
from core.errors import PointCloudError, PointCloudFormatError
from core.pointcloud import PointCloud

#: Format name -> file extensions (lower case) read as that format.
POINT_CLOUD_FORMATS: dict[str, tuple[str, ...]] = {
    "ply": (".ply",),
    "stl": (".stl",),
    "obj": (".obj",),
    "xyz": (".xyz", ".xyzn", ".txt", ".csv"),
    "mat": (".mat",),
}

_EXTENSION_TO_FORMAT = {ext: fmt for fmt, exts in POINT_CLOUD_FORMATS.items() for ext in exts}

# PLY scalar type names (both the classic and the sized spellings) -> numpy type code.
_PLY_TYPES: dict[str, str] = {
    "char": "i1", "int8": "i1",
    "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4",
    "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4",
    "double": "f8", "float64": "f8",
}
# numpy type code -> classic PLY name used by the writer.
_PLY_NAMES: dict[str, str] = {
    "i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort",
    "i4": "int", "u4": "uint", "f4": "float", "f8": "double",
}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_META_PREFIX = "fpstation-attribute"
_WRITER_COMMENT = "comment written by fpstation core.io.pointcloud_io"
_TRAILING_OK = b" \t\r\n"
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]*$")
_ASCII_BLOCK = 65536  # rows formatted per block by the ascii writer
_RESERVED = {"x", "y", "z", "nx", "ny", "nz", "red", "green", "blue"}


# --------------------------------------------------------------------------- entry points


def read_point_cloud(path: str | Path, *, format: str | None = None) -> PointCloud:  # noqa: A002
    """Read a point cloud from a PLY, STL, OBJ, XYZ or MATLAB .mat file.

    Parameters
    ----------
    path : file to read.
    format : one of ``"ply"``, ``"stl"``, ``"obj"``, ``"xyz"``, ``"mat"`` (case-insensitive,
        a leading dot is allowed); by default chosen from the file extension
        (case-insensitive, see :data:`POINT_CLOUD_FORMATS`).

    Returns
    -------
    PointCloud
        points (N, 3) float64 (in the file's unit, expected to be mm), normals (N, 3) or None,
        attributes (PLY only: every other vertex property).

    Raises
    ------
    PointCloudFormatError
        Unknown extension or format, unreadable file, missing or garbled header, truncated body,
        non-numeric values, no points.
    PointCloudError
        NaN or infinite coordinates.
    """
    path = Path(path)
    fmt = _resolve_format(path, format)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise PointCloudFormatError(f"{path}: cannot read the file ({exc.strerror or exc})") from exc
    return parse_point_cloud(data, fmt, name=str(path))


def parse_point_cloud(data: bytes, format: str, *, name: str = "<bytes>") -> PointCloud:  # noqa: A002
    """Parse the bytes of a point-cloud file (as :func:`read_point_cloud` does for a path).

    Parameters
    ----------
    data : the whole file content.
    format : ``"ply"``, ``"stl"``, ``"obj"``, ``"xyz"`` or ``"mat"``.
    name : how error messages name the source (a file name, an upload id).
    """
    fmt = _normalise_format_name(format, name)
    if len(data) == 0:
        raise PointCloudFormatError(f"{name}: the file is empty (0 bytes); it contains no points")
    parser = {"ply": _parse_ply, "stl": _parse_stl, "obj": _parse_obj,
              "xyz": _parse_xyz, "mat": _parse_mat}[fmt]
    points, normals, attributes = parser(data, name)
    return _make_cloud(points, normals, attributes, name)


def write_ply(path: str | Path, cloud: PointCloud, *, binary: bool = True,
              coord_dtype: str = "float32") -> None:
    """Write ``cloud`` to a PLY file atomically (see :func:`ply_bytes` for the layout).

    Parameters
    ----------
    path : destination; written through a temporary file and renamed.
    cloud : the cloud to write.
    binary : binary little endian when True, ascii otherwise.
    coord_dtype : ``"float32"`` or ``"float64"``: the type of x, y, z and nx, ny, nz.
    """
    atomic_write_bytes(path, ply_bytes(cloud, binary=binary, coord_dtype=coord_dtype))


def ply_bytes(cloud: PointCloud, *, binary: bool = True, coord_dtype: str = "float32") -> bytes:
    """The bytes of the PLY file :func:`write_ply` writes (deterministic: same cloud, same bytes).

    One ``vertex`` element with x, y, z; nx, ny, nz when the cloud has normals; then every
    attribute in insertion order: a scalar attribute (N,) is one property of its name, an
    (N, k) attribute is ``name_0 .. name_{k-1}``, and a ``colour`` (N, 3) uint8 attribute is
    ``red green blue`` uchar. A ``comment fpstation-attribute <name> <dtype> <width>`` line per
    attribute lets :func:`read_point_cloud` restore names, shapes and dtypes exactly
    (bool is stored as uchar, int64/uint64 as int/uint when the values fit, float16 as float).

    Parameters
    ----------
    cloud : the cloud to encode.
    binary : binary little endian when True, ascii otherwise.
    coord_dtype : ``"float32"`` or ``"float64"``.

    Raises
    ------
    PointCloudError
        An attribute that PLY cannot hold (unsupported dtype, more than two dimensions,
        values out of range for the stored type, a name that is not a PLY token or clashes).
    """
    cdt = _coord_dtype(coord_dtype)
    n = len(cloud.points)
    columns: list[tuple[str, np.ndarray]] = []  # (property name, 1-D array in stored dtype)
    comments: list[str] = []
    pts = _to_coord(cloud.points, cdt, "coordinates")
    columns += [("x", pts[:, 0]), ("y", pts[:, 1]), ("z", pts[:, 2])]
    if cloud.normals is not None:
        nrm = _to_coord(cloud.normals, cdt, "normals")
        columns += [("nx", nrm[:, 0]), ("ny", nrm[:, 1]), ("nz", nrm[:, 2])]
    for attr_name, values in cloud.attributes.items():
        new_cols, comment = _attribute_columns(attr_name, np.asarray(values), n)
        columns += new_cols
        if comment:
            comments.append(comment)
    names = [c[0] for c in columns]
    dup = sorted({x for x in names if names.count(x) > 1})
    if dup:
        raise PointCloudError(f"attributes would write the PLY properties {dup} twice; rename them")

    header = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0", _WRITER_COMMENT]
    header += [f"comment {c}" for c in comments]
    header.append(f"element vertex {n}")
    header += [f"property {_PLY_NAMES[col.dtype.str[1:]]} {name}" for name, col in columns]
    header.append("end_header")
    head = ("\n".join(header) + "\n").encode("ascii")
    if binary:
        rec = np.empty(n, dtype=[(name, "<" + col.dtype.str[1:]) for name, col in columns])
        for name, col in columns:
            rec[name] = col
        return head + rec.tobytes()
    return head + _ascii_rows([col for _, col in columns], n)


def _ascii_rows(cols: list[np.ndarray], n: int) -> bytes:
    """ASCII body: one line per point, values exact on reading back.

    float64 uses Python's shortest round-trip repr (``%r``), float32 nine significant digits
    (enough to recover every float32 exactly), integers ``%d``. Formatting runs in C over blocks
    of rows (one ``%`` over a whole block), not in a Python loop per point.
    """
    fmts = ["%r" if c.dtype == np.float64 else "%.9g" if c.dtype.kind == "f" else "%d" for c in cols]
    row = " ".join(fmts)
    out = []
    for start in range(0, n, _ASCII_BLOCK):
        stop = min(n, start + _ASCII_BLOCK)
        values = tuple(chain.from_iterable(zip(*[c[start:stop].tolist() for c in cols])))
        out.append((("\n".join([row] * (stop - start)) + "\n") % values).encode("ascii"))
    return b"".join(out)


# --------------------------------------------------------------------------- helpers (shared)


def _normalise_format_name(fmt: str, name: str) -> str:
    key = str(fmt).lower().lstrip(".")
    if key in POINT_CLOUD_FORMATS:
        return key
    if "." + key in _EXTENSION_TO_FORMAT:
        return _EXTENSION_TO_FORMAT["." + key]
    raise PointCloudFormatError(
        f"{name}: unknown point-cloud format {fmt!r}; use one of {sorted(POINT_CLOUD_FORMATS)}")


def _resolve_format(path: Path, fmt: str | None) -> str:
    if fmt is not None:
        return _normalise_format_name(fmt, str(path))
    ext = path.suffix.lower()
    if ext not in _EXTENSION_TO_FORMAT:
        known = ", ".join(sorted(_EXTENSION_TO_FORMAT))
        raise PointCloudFormatError(
            f"{path}: unknown point-cloud extension {path.suffix or '(none)'!r}; known: {known} "
            "(rename the file with the extension of its format)")
    return _EXTENSION_TO_FORMAT[ext]


def _make_cloud(points, normals, attributes, name: str) -> PointCloud:
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        raise PointCloudFormatError(f"{name}: the file contains no points")
    finite = np.all(np.isfinite(pts), axis=1)
    if not finite.all():
        bad = int(np.count_nonzero(~finite))
        first = int(np.flatnonzero(~finite)[0])
        raise PointCloudError(
            f"{name}: {bad} of {len(pts)} points have NaN or infinite coordinates "
            f"(first at index {first}); clean the scan before importing it")
    return PointCloud(pts, normals, attributes or {})


def _coord_dtype(coord_dtype) -> np.dtype:
    try:
        dt = np.dtype(coord_dtype)
    except TypeError as exc:
        raise PointCloudError(f"coord_dtype must be 'float32' or 'float64', got {coord_dtype!r}") from exc
    if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise PointCloudError(f"coord_dtype must be 'float32' or 'float64', got {coord_dtype!r}")
    return dt


def _to_coord(values: np.ndarray, dt: np.dtype, what: str) -> np.ndarray:
    with np.errstate(over="ignore"):
        out = np.asarray(values, dtype=np.float64).astype(dt)
    if not np.all(np.isfinite(out)):
        raise PointCloudError(f"{what} do not fit in {dt} (non-finite after conversion); "
                              "use coord_dtype='float64'")
    return out


def _storage_dtype(arr: np.ndarray, label: str) -> np.dtype:
    """The PLY-storable dtype for an attribute array (raises when there is none)."""
    dt = arr.dtype
    if dt.kind in "iuf" and dt.str[1:] in _PLY_NAMES:
        return dt.newbyteorder("=") if dt.byteorder not in "=|" else dt
    if dt.kind == "b":
        return np.dtype(np.uint8)
    if dt == np.float16:
        return np.dtype(np.float32)
    if dt.kind in "iu" and dt.itemsize == 8:
        target = np.dtype(np.int32 if dt.kind == "i" else np.uint32)
        info = np.iinfo(target)
        if arr.size and (arr.min() < info.min or arr.max() > info.max):
            raise PointCloudError(
                f"{label} is {dt} with values outside {target} range [{info.min}, {info.max}]; "
                "PLY stores at most 32-bit integers: store it as float64 instead")
        return target
    raise PointCloudError(
        f"{label} has dtype {dt}, which PLY cannot store; convert it to an integer or float type")


def _attribute_columns(attr_name: str, arr: np.ndarray, n: int):
    label = f"attribute {attr_name!r}"
    if not _NAME_RE.match(attr_name):
        raise PointCloudError(
            f"{label}: PLY property names must be a letter or '_' followed by letters, digits, "
            "'_', '.', '-'; rename it")
    if arr.ndim == 0 or arr.shape[0] != n or arr.ndim > 2:
        raise PointCloudError(f"{label} has shape {arr.shape}; PLY stores (N,) or (N, k) per point")
    if attr_name == "colour" and arr.ndim == 2 and arr.shape[1] == 3 and arr.dtype == np.uint8:
        return [("red", arr[:, 0]), ("green", arr[:, 1]), ("blue", arr[:, 2])], ""
    if attr_name in _RESERVED:
        raise PointCloudError(f"{label} clashes with a PLY property this writer reserves; rename it")
    store = _storage_dtype(arr, label)
    stored = arr.astype(store)
    if arr.ndim == 1:
        cols = [(attr_name, stored)]
        width = 0
    else:
        width = arr.shape[1]
        cols = [(f"{attr_name}_{i}", stored[:, i]) for i in range(width)]
    return cols, f"{_META_PREFIX} {attr_name} {arr.dtype.name} {width}"


# --------------------------------------------------------------------------- PLY


@dataclass
class _Prop:
    name: str
    dtype: str                     # numpy code of the value type, e.g. "f4"
    count_dtype: str | None = None  # numpy code of the list length, None for a scalar

    @property
    def is_list(self) -> bool:
        return self.count_dtype is not None


@dataclass
class _Element:
    name: str
    count: int
    props: list[_Prop] = field(default_factory=list)


def _ply_header(data: bytes, name: str):
    """Parse the header; returns (endian or None for ascii, elements, comments, body offset)."""
    if not (data.startswith(b"ply\n") or data.startswith(b"ply\r\n")):
        raise PointCloudFormatError(
            f"{name}: not a PLY file (it does not start with a 'ply' line); check the file or "
            "its extension")
    m = re.search(rb"(?:^|\n)end_header[ \t]*\r?\n", data)
    if m is None:
        if re.search(rb"(?:^|\n)end_header[ \t]*\r?$", data):
            raise PointCloudFormatError(f"{name}: the PLY header ends the file; the body is missing")
        raise PointCloudFormatError(
            f"{name}: the PLY header has no 'end_header' line (garbled or truncated header)")
    try:
        header = data[: m.start()].decode("ascii")
    except UnicodeDecodeError as exc:
        raise PointCloudFormatError(
            f"{name}: the PLY header holds non-ASCII bytes at offset {exc.start} (garbled header)") from exc
    endian = "missing"
    elements: list[_Element] = []
    comments: list[str] = []
    for lineno, raw in enumerate(header.split("\n")[1:], start=2):
        line = raw.strip()
        if not line:
            continue
        words = line.split()
        key = words[0]
        where = f"{name}: PLY header line {lineno} ({line!r})"
        if key in ("comment", "obj_info"):
            comments.append(line[len(key):].strip())
        elif key == "format":
            if len(words) != 3 or words[1] not in _PLY_FORMATS:
                raise PointCloudFormatError(
                    f"{where}: format must be ascii, binary_little_endian or binary_big_endian")
            if endian != "missing":
                raise PointCloudFormatError(f"{where}: a second format line")
            endian = _PLY_FORMATS[words[1]]
        elif key == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise PointCloudFormatError(f"{where}: expected 'element <name> <count>'")
            elements.append(_Element(words[1], int(words[2])))
        elif key == "property":
            if not elements:
                raise PointCloudFormatError(f"{where}: a property before any element")
            if len(words) == 3 and words[1] in _PLY_TYPES:
                prop = _Prop(words[2], _PLY_TYPES[words[1]])
            elif (len(words) == 5 and words[1] == "list" and words[2] in _PLY_TYPES
                  and words[3] in _PLY_TYPES and _PLY_TYPES[words[2]][0] in "iu"):
                prop = _Prop(words[4], _PLY_TYPES[words[3]], _PLY_TYPES[words[2]])
            else:
                raise PointCloudFormatError(
                    f"{where}: expected 'property <type> <name>' or "
                    "'property list <int type> <type> <name>' with a known type")
            if any(p.name == prop.name for p in elements[-1].props):
                raise PointCloudFormatError(f"{where}: property {prop.name!r} declared twice")
            elements[-1].props.append(prop)
        else:
            raise PointCloudFormatError(f"{where}: unknown header keyword {key!r} (garbled header)")
    if endian == "missing":
        raise PointCloudFormatError(f"{name}: the PLY header has no 'format' line")
    return endian, elements, comments, m.end()


def _parse_ply(data: bytes, name: str):
    endian, elements, comments, offset = _ply_header(data, name)
    vertex = next((e for e in elements if e.name == "vertex"), None)
    if vertex is None:
        raise PointCloudFormatError(f"{name}: the PLY header declares no 'vertex' element")
    have = {p.name for p in vertex.props if not p.is_list}
    missing = [c for c in ("x", "y", "z") if c not in have]
    if missing:
        raise PointCloudFormatError(f"{name}: the vertex element has no {', '.join(missing)} property")
    if vertex.count == 0:
        raise PointCloudFormatError(f"{name}: the file contains no points (element vertex 0)")
    if endian is None:
        fields = _ply_ascii_body(data, offset, elements, vertex, name)
    else:
        fields = _ply_binary_body(data, offset, elements, vertex, endian, name)
    return _vertex_fields_to_cloud(fields, comments)


def _ply_binary_body(data: bytes, offset: int, elements, vertex, endian: str, name: str):
    fields: dict[str, np.ndarray] = {}
    for el in elements:
        if not any(p.is_list for p in el.props):
            dt = np.dtype([(p.name, endian + p.dtype) for p in el.props])
            need = el.count * dt.itemsize
            if offset + need > len(data):
                _binary_truncated(name, el, dt.itemsize, len(data) - offset)
            if el is vertex:
                arr = np.frombuffer(data, dtype=dt, count=el.count, offset=offset)
                fields = {p.name: arr[p.name].astype(p.dtype) for p in el.props}
            offset += need
        else:
            offset = _binary_list_element(data, offset, el, endian, name, fields if el is vertex else None)
    rest = data[offset:]
    if rest.strip(_TRAILING_OK):
        raise PointCloudFormatError(
            f"{name}: {len(rest)} bytes follow the last element the header declares; the header's "
            "element counts do not match the body")
    return fields


def _binary_truncated(name: str, el: _Element, record: int, remaining: int):
    whole = max(remaining, 0) // record if record else 0
    raise PointCloudFormatError(
        f"{name}: the PLY body is truncated: element {el.name!r} declares {el.count} records of "
        f"{record} bytes ({el.count * record} bytes) but only {max(remaining, 0)} bytes remain "
        f"({whole} whole records)")


def _binary_list_element(data: bytes, offset: int, el: _Element, endian: str, name: str,
                         out: dict | None) -> int:
    """Skip (or, when ``out`` is a dict, read the scalar properties of) an element with lists.

    Fast path: every record has the list lengths of the first record, read with one structured
    dtype. Otherwise the records are walked one by one (mixed polygon sizes).
    """
    if el.count == 0:
        return offset
    lengths = []
    pos = offset
    for p in el.props:
        if p.is_list:
            cdt = np.dtype(endian + p.count_dtype)
            if pos + cdt.itemsize > len(data):
                _binary_truncated(name, el, cdt.itemsize, len(data) - offset)
            c = int(np.frombuffer(data, cdt, 1, pos)[0])
            lengths.append(c)
            pos += cdt.itemsize + c * np.dtype(p.dtype).itemsize
        else:
            pos += np.dtype(p.dtype).itemsize
    spec = []
    li = iter(lengths)
    for i, p in enumerate(el.props):
        if p.is_list:
            spec.append((f"__count{i}", endian + p.count_dtype))
            spec.append((f"__list{i}", endian + p.dtype, (next(li),)))
        else:
            spec.append((p.name, endian + p.dtype))
    dt = np.dtype(spec)
    if offset + el.count * dt.itemsize <= len(data):
        arr = np.frombuffer(data, dtype=dt, count=el.count, offset=offset)
        list_index = [i for i, p in enumerate(el.props) if p.is_list]
        regular = all(np.all(arr[f"__count{i}"] == c) for i, c in zip(list_index, lengths))
        if regular:
            if out is not None:
                out.update({p.name: arr[p.name].astype(p.dtype) for p in el.props if not p.is_list})
            return offset + el.count * dt.itemsize
    # Irregular lists: walk the records (only the offsets; the values are gathered afterwards).
    smallest = sum(np.dtype(p.count_dtype if p.is_list else p.dtype).itemsize for p in el.props)
    if el.count * smallest > len(data) - offset:
        _binary_truncated(name, el, smallest, len(data) - offset)
    scalar = [p for p in el.props if not p.is_list]
    offsets = np.empty((el.count, len(scalar)), dtype=np.int64) if out is not None else None
    steps = []
    for p in el.props:
        if p.is_list:
            cdt = np.dtype(endian + p.count_dtype)
            steps.append((True, cdt.itemsize, struct.Struct(endian + cdt.char), np.dtype(p.dtype).itemsize))
        else:
            steps.append((False, np.dtype(p.dtype).itemsize, None, 0))
    size = len(data)
    pos = offset
    for r in range(el.count):
        k = 0
        for is_list, width, unpack, item in steps:
            if is_list:
                if pos + width > size:
                    raise PointCloudFormatError(
                        f"{name}: the PLY body is truncated inside element {el.name!r} record {r} "
                        f"of {el.count}")
                pos += width + unpack.unpack_from(data, pos)[0] * item
            else:
                if offsets is not None:
                    offsets[r, k] = pos
                k += 1
                pos += width
        if pos > size:
            raise PointCloudFormatError(
                f"{name}: the PLY body is truncated inside element {el.name!r} record {r} of {el.count}")
    if out is not None:
        buf = np.frombuffer(data, dtype=np.uint8)
        for k, p in enumerate(scalar):
            dt1 = np.dtype(endian + p.dtype)
            idx = offsets[:, k, None] + np.arange(dt1.itemsize)
            out[p.name] = np.ascontiguousarray(buf[idx]).view(dt1).reshape(-1).astype(p.dtype)
    return pos


def _ply_ascii_body(data: bytes, offset: int, elements, vertex, name: str):
    try:
        text = data[offset:].decode("ascii")
    except UnicodeDecodeError as exc:
        raise PointCloudFormatError(
            f"{name}: the ascii PLY body holds a non-ASCII byte at offset {offset + exc.start}") from exc
    if text.strip():
        try:
            values = np.fromstring(text, dtype=np.float64, sep=" ")
        except ValueError:
            raise PointCloudFormatError(f"{name}: {_first_non_numeric(text)}") from None
    else:
        values = np.empty(0)
    fields: dict[str, np.ndarray] = {}
    pos = 0
    for el in elements:
        if el.count == 0:
            continue
        nprops = len(el.props)
        if not any(p.is_list for p in el.props):
            need = el.count * nprops
            if pos + need > len(values):
                _ascii_truncated(name, el, nprops, len(values) - pos)
            block = values[pos: pos + need].reshape(el.count, nprops)
            pos += need
            cols = {p.name: block[:, j] for j, p in enumerate(el.props)}
        else:
            cols, pos = _ascii_list_element(values, pos, el, name)
        if el is vertex:
            fields = {p.name: _ascii_cast(cols[p.name], p, name) for p in el.props if not p.is_list}
    if pos != len(values):
        raise PointCloudFormatError(
            f"{name}: {len(values) - pos} values follow the last element the header declares; the "
            "header's element counts do not match the body")
    return fields


def _ascii_truncated(name: str, el: _Element, per_record: int, remaining: int):
    whole = max(remaining, 0) // per_record if per_record else 0
    raise PointCloudFormatError(
        f"{name}: the PLY body is truncated: element {el.name!r} declares {el.count} records but "
        f"the body holds only {whole} whole records")


def _ascii_list_element(values: np.ndarray, pos: int, el: _Element, name: str):
    """Columns of the scalar properties of an ascii element with list properties, and the end."""
    # Fast path: the list lengths of the first record hold for every record.
    widths = []
    p0 = pos
    for p in el.props:
        if p0 >= len(values):
            _ascii_truncated(name, el, 1, 0)
        if p.is_list:
            c = values[p0]
            if c < 0 or c != int(c):
                raise PointCloudFormatError(
                    f"{name}: list length {c} of property {p.name!r} is not a non-negative integer")
            widths.append(1 + int(c))
            p0 += 1 + int(c)
        else:
            widths.append(1)
            p0 += 1
    rec = sum(widths)
    starts = np.concatenate([[0], np.cumsum(widths)[:-1]]).astype(int)
    if pos + el.count * rec <= len(values):
        block = values[pos: pos + el.count * rec].reshape(el.count, rec)
        if all(np.all(block[:, s] == w - 1) for s, w, p in zip(starts, widths, el.props) if p.is_list):
            cols = {p.name: block[:, s] for s, p in zip(starts, el.props) if not p.is_list}
            return cols, pos + el.count * rec
    # Mixed list lengths: walk the records.
    if el.count * len(el.props) > len(values) - pos:
        _ascii_truncated(name, el, len(el.props), len(values) - pos)
    scalar = [p for p in el.props if not p.is_list]
    idx = np.empty((el.count, len(scalar)), dtype=np.int64)
    n = len(values)
    for r in range(el.count):
        k = 0
        for p in el.props:
            if pos >= n:
                raise PointCloudFormatError(
                    f"{name}: the PLY body is truncated inside element {el.name!r} record {r} of {el.count}")
            if p.is_list:
                c = values[pos]
                if c < 0 or c != int(c):
                    raise PointCloudFormatError(
                        f"{name}: list length {c} of property {p.name!r} in element {el.name!r} "
                        f"record {r} is not a non-negative integer")
                pos += 1 + int(c)
            else:
                idx[r, k] = pos
                k += 1
                pos += 1
        if pos > n:
            raise PointCloudFormatError(
                f"{name}: the PLY body is truncated inside element {el.name!r} record {r} of {el.count}")
    return {p.name: values[idx[:, k]] for k, p in enumerate(scalar)}, pos


def _ascii_cast(col: np.ndarray, p: _Prop, name: str) -> np.ndarray:
    dt = np.dtype(p.dtype)
    if dt.kind == "f":
        with np.errstate(over="ignore"):
            return col.astype(dt)
    info = np.iinfo(dt)
    finite = np.isfinite(col)
    bad = ~finite | (col != np.round(col)) | (col < info.min) | (col > info.max)
    if bad.any():
        v = float(col[np.flatnonzero(bad)[0]])
        raise PointCloudFormatError(
            f"{name}: property {p.name!r} is declared {_PLY_NAMES[p.dtype]} but holds {v:g} "
            f"({int(bad.sum())} such values)")
    return col.astype(dt)


def _first_non_numeric(text: str) -> str:
    for lineno, line in enumerate(text.split("\n"), start=1):
        for tok in line.split():
            try:
                float(tok)
            except ValueError:
                return (f"non-numeric value {tok[:40]!r} on body line {lineno} of the PLY file "
                        "(garbled body or wrong format line)")
    return "the PLY body could not be parsed as numbers"


def _vertex_fields_to_cloud(fields: dict[str, np.ndarray], comments: list[str]):
    """Split the vertex columns into points, normals and attributes (kept in header order).

    ``red green blue`` (all uchar) become one ``colour`` (N, 3) uint8 attribute; properties
    described by a ``comment fpstation-attribute <name> <dtype> <width>`` line are regrouped
    into that attribute with that dtype; every other property is an attribute of its own.
    """
    points = np.column_stack([fields.pop(c).astype(np.float64) for c in ("x", "y", "z")])
    normals = None
    if all(c in fields for c in ("nx", "ny", "nz")):
        normals = np.column_stack([fields.pop(c).astype(np.float64) for c in ("nx", "ny", "nz")])
    groups: dict[str, tuple[str, np.dtype, list[str], int]] = {}  # first property -> group
    claimed: set[str] = set()
    if all(c in fields and fields[c].dtype == np.uint8 for c in ("red", "green", "blue")):
        first = min(("red", "green", "blue"), key=list(fields).index)
        groups[first] = ("colour", np.dtype(np.uint8), ["red", "green", "blue"], 3)
        claimed |= {"red", "green", "blue"}
    for line in comments:
        words = line.split()
        if len(words) != 4 or words[0] != _META_PREFIX or not words[3].isdigit():
            continue
        attr, dtname, width = words[1], words[2], int(words[3])
        props = [attr] if width == 0 else [f"{attr}_{i}" for i in range(width)]
        if not all(p in fields for p in props) or claimed & set(props):
            continue
        try:
            dt = np.dtype(dtname)
        except TypeError:
            continue
        groups[min(props, key=list(fields).index)] = (attr, dt, props, width)
        claimed |= set(props)
    attributes: dict[str, np.ndarray] = {}
    for prop, values in fields.items():
        if prop in groups:
            attr, dt, props, width = groups[prop]
            cols = [fields[p] for p in props]
            attributes[attr] = (cols[0] if width == 0 else np.column_stack(cols)).astype(dt)
        elif prop not in claimed:
            attributes[prop] = values
    return points, normals, attributes


# --------------------------------------------------------------------------- STL


def _parse_stl(data: bytes, name: str):
    if len(data) >= 84:
        (count,) = struct.unpack_from("<I", data, 80)
        if 84 + 50 * count == len(data):
            return _stl_binary(data, count, name)
    # Some binary STL headers also start with "solid": ascii needs facet/endsolid text early on.
    if data.lstrip()[:5].lower() == b"solid" and re.search(rb"(?i)\b(facet|endsolid)\b", data[:4096]):
        return _stl_ascii(data, name)
    if len(data) < 84:
        raise PointCloudFormatError(
            f"{name}: {len(data)} bytes is too short for a binary STL (84-byte header) and the "
            "file does not start with 'solid' (ascii STL)")
    (count,) = struct.unpack_from("<I", data, 80)
    need = 84 + 50 * count
    if need > len(data):
        raise PointCloudFormatError(
            f"{name}: the binary STL is truncated: it declares {count} triangles ({need} bytes) but "
            f"has {len(data)} bytes ({(len(data) - 84) // 50} whole triangles)")
    raise PointCloudFormatError(
        f"{name}: the binary STL declares {count} triangles ({need} bytes) but has {len(data)} "
        "bytes; the triangle count does not match the file")


def _stl_binary(data: bytes, count: int, name: str):
    if count == 0:
        raise PointCloudFormatError(f"{name}: the file contains no points (STL with 0 triangles)")
    dt = np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec = np.frombuffer(data, dtype=dt, count=count, offset=84)
    return _stl_result(rec["v"].astype(np.float64), rec["n"].astype(np.float64), name)


_FLOAT3 = rb"[ \t]+(\S+)[ \t]+(\S+)[ \t]+(\S+)"


def _stl_ascii(data: bytes, name: str):
    body = data.lower()
    verts = re.findall(rb"\bvertex" + _FLOAT3, body)
    n_vertex_words = len(re.findall(rb"\bvertex\b", body))
    norms = re.findall(rb"\bfacet[ \t]+normal" + _FLOAT3, body)
    n_facet_words = len(re.findall(rb"\bfacet\b", body))
    if n_vertex_words == 0:
        raise PointCloudFormatError(f"{name}: the file contains no points (ascii STL with no vertex)")
    if len(verts) != n_vertex_words:
        raise PointCloudFormatError(
            f"{name}: {n_vertex_words - len(verts)} 'vertex' lines of the ascii STL lack 3 coordinates")
    if not re.search(rb"\bendsolid\b", body):
        raise PointCloudFormatError(f"{name}: the ascii STL is truncated (no 'endsolid' line)")
    if len(verts) % 3 or len(verts) // 3 != n_facet_words:
        raise PointCloudFormatError(
            f"{name}: the ascii STL has {len(verts)} vertices for {n_facet_words} facets; each facet "
            "needs exactly 3 (garbled file)")
    v = _numbers(verts, name, "vertex").reshape(-1, 3, 3)
    if len(norms) == n_facet_words:
        nrm = _numbers(norms, name, "facet normal")
    else:
        nrm = np.zeros((len(v), 3))
    return _stl_result(v, nrm, name)


def _numbers(groups: list, name: str, what: str) -> np.ndarray:
    try:
        return np.array(groups, dtype="S").astype(np.float64)
    except ValueError:
        bad = next(t for g in groups for t in g if not _is_number(t))
        raise PointCloudFormatError(f"{name}: non-numeric {what} value {bad[:40]!r}") from None


def _is_number(tok: bytes) -> bool:
    try:
        float(tok)
        return True
    except ValueError:
        return False


def _stl_result(v: np.ndarray, facet_normals: np.ndarray, name: str):
    """De-duplicate the triangle vertices (T, 3, 3) exactly, keeping first-occurrence order.

    Per-vertex normals: the normalised sum of the facet normals around each vertex (a facet with
    a zero normal uses its right-hand-rule geometric normal); None if no facet has a normal.
    """
    flat = v.reshape(-1, 3) + 0.0  # + 0.0 turns -0.0 into 0.0 so both de-duplicate together
    if not np.all(np.isfinite(flat)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(flat), axis=1)))
        raise PointCloudError(f"{name}: {bad} of {len(flat)} STL vertices have NaN or infinite coordinates")
    _, first, inverse = np.unique(flat, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    points = flat[first[order]]
    vertex_index = rank[inverse.reshape(-1)]
    fn = np.where(np.isfinite(facet_normals), facet_normals, 0.0)
    has = np.linalg.norm(fn, axis=1) > 0
    if not has.any():
        return points, None, {}
    geo = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    fn = np.where(has[:, None], fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300), geo)
    acc = np.zeros_like(points)
    np.add.at(acc, vertex_index, np.repeat(fn, 3, axis=0))
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    normals = np.divide(acc, norm, out=np.zeros_like(acc), where=norm > 0)
    return points, normals, {}


# --------------------------------------------------------------------------- OBJ


def _parse_obj(data: bytes, name: str):
    v_lines = len(re.findall(rb"(?m)^[ \t]*v[ \t]", data))
    vn_lines = len(re.findall(rb"(?m)^[ \t]*vn[ \t]", data))
    verts = re.findall(rb"(?m)^[ \t]*v" + _FLOAT3, data)
    if v_lines == 0:
        raise PointCloudFormatError(f"{name}: the file contains no points (no 'v' lines in the OBJ)")
    if len(verts) != v_lines:
        raise PointCloudFormatError(
            f"{name}: {v_lines - len(verts)} of {v_lines} 'v' lines of the OBJ lack 3 coordinates")
    points = _numbers(verts, name, "vertex")
    normals = None
    if vn_lines == v_lines:
        vn = re.findall(rb"(?m)^[ \t]*vn" + _FLOAT3, data)
        if len(vn) != vn_lines:
            raise PointCloudFormatError(
                f"{name}: {vn_lines - len(vn)} of {vn_lines} 'vn' lines of the OBJ lack 3 components")
        normals = _numbers(vn, name, "normal")
    return points, normals, {}


# --------------------------------------------------------------------------- XYZ


def _parse_xyz(data: bytes, name: str):
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise PointCloudFormatError(
            f"{name}: not a text XYZ file (undecodable byte at offset {exc.start})") from exc
    content = re.sub(r"#[^\n]*", "", text)
    if not content.strip():
        raise PointCloudFormatError(f"{name}: the file contains no points (only comments or blank lines)")
    delimiter = "," if "," in content else None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            table = np.loadtxt(io.StringIO(content), dtype=np.float64, delimiter=delimiter, ndmin=2)
    except ValueError as exc:
        raise PointCloudFormatError(
            f"{name}: cannot read the XYZ columns ({exc}); expected 'x y z' or 'x y z nx ny nz' per "
            "line, whitespace or comma separated") from None
    if table.shape[1] not in (3, 6):
        raise PointCloudFormatError(
            f"{name}: XYZ lines have {table.shape[1]} columns; expected 3 (x y z) or 6 (x y z nx ny nz)")
    return table[:, :3], (table[:, 3:6] if table.shape[1] == 6 else None), {}


# --------------------------------------------------------------------------- MAT


def _parse_mat(data: bytes, name: str):
    import scipy.io

    if len(data) >= 128 and data[:10] == b"MATLAB 7.3":
        _mat73(name)
    try:
        content = scipy.io.loadmat(io.BytesIO(data))
    except NotImplementedError:
        _mat73(name)
    except Exception as exc:  # scipy raises ValueError, TypeError, struct.error... on garbage
        raise PointCloudFormatError(f"{name}: not a readable MATLAB .mat file ({exc})") from None
    if "points" not in content:
        found = sorted(k for k in content if not k.startswith("__"))
        raise PointCloudFormatError(
            f"{name}: the .mat file has no 'points' variable (it has: {', '.join(found) or 'none'}); "
            "save the (N, 3) coordinates as 'points'")
    points = _mat_array(content["points"], "points", name)
    normals = None
    if "normals" in content:
        normals = _mat_array(content["normals"], "normals", name)
        if normals.shape != points.shape:
            raise PointCloudFormatError(
                f"{name}: 'normals' has shape {normals.shape} but 'points' has {points.shape}")
    return points, normals, {}


def _mat73(name: str):
    raise PointCloudFormatError(
        f"{name}: this is a MATLAB v7.3 (HDF5) .mat file, which cannot be read here; re-save it "
        "in MATLAB with save(filename, 'points', 'normals', '-v7')")


def _mat_array(value, var: str, name: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "iufb":
        raise PointCloudFormatError(
            f"{name}: variable {var!r} is of type {arr.dtype} (not a real numeric matrix)")
    if arr.ndim != 2 or 3 not in arr.shape:
        raise PointCloudFormatError(
            f"{name}: variable {var!r} has shape {arr.shape}; expected (N, 3) or (3, N)")
    if arr.shape[1] != 3:  # (3, N) with N != 3: one point per column
        arr = arr.T
    return arr.astype(np.float64)
