"""Readers for the point-cloud files a user brings: PLY and PCD with x, y, z fields.

Both formats come in ASCII and binary flavours; only the x/y/z columns are kept (as
float64), whatever other properties the file carries.
"""

from __future__ import annotations

import os

import numpy as np

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4",
              ("I", 8): "i8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def read_point_cloud(path: str | os.PathLike) -> np.ndarray:
    """Read the (n, 3) float64 xyz points of a ``.ply`` or ``.pcd`` file."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"point cloud file {path!r} does not exist")
    suffix = os.path.splitext(path)[1].lower()
    with open(path, "rb") as f:
        data = f.read()
    try:
        if suffix == ".ply":
            points = _parse_ply(data)
        elif suffix == ".pcd":
            points = _parse_pcd(data)
        else:
            raise ValueError(f"point cloud file {path!r} must end in .ply or .pcd")
    except (KeyError, IndexError, UnicodeDecodeError) as error:
        raise ValueError(f"point cloud file {path!r} is corrupt ({error!r})") from None
    except ValueError as error:
        if str(error).startswith("point cloud file"):
            raise
        raise ValueError(f"point cloud file {path!r} is corrupt ({error})") from None
    return points


def _split_header(data: bytes, end_marker: bytes) -> tuple[list[str], bytes]:
    """Header lines (decoded) up to and including ``end_marker``, and the bytes after it."""
    lines, offset = [], 0
    while True:
        stop = data.index(b"\n", offset)
        line = data[offset:stop].decode("ascii").strip()
        offset = stop + 1
        lines.append(line)
        if line.split(" ")[0] == end_marker.decode():
            return lines, data[offset:]


def _xyz(table: np.ndarray, names: list[str]) -> np.ndarray:
    """Stack the x, y, z columns of a structured (or 2D text) table into (n, 3) float64."""
    for axis in "xyz":
        if axis not in names:
            raise ValueError(f"no {axis!r} field")
    if table.dtype.names is None:
        return np.ascontiguousarray(table[:, [names.index(a) for a in "xyz"]], dtype=np.float64)
    return np.stack([table[a].astype(np.float64) for a in "xyz"], axis=-1)


def _parse_ply(data: bytes) -> np.ndarray:
    lines, body = _split_header(data, b"end_header")
    if lines[0] != "ply":
        raise ValueError("missing 'ply' magic")
    fmt, count, names, types, in_vertex = None, 0, [], [], False
    for line in lines[1:]:
        words = line.split()
        if not words:
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            in_vertex = words[1] == "vertex"
            if in_vertex:
                count = int(words[2])
            elif not names:
                # An element before the vertices would shift the vertex block.
                raise ValueError("elements before 'vertex' are not supported")
        elif words[0] == "property" and in_vertex:
            if words[1] == "list":
                raise ValueError("list properties on vertices are not supported")
            types.append(_PLY_TYPES[words[1]])
            names.append(words[2])
    if fmt == "ascii":
        rows = body.decode("ascii").split("\n")[:count]
        table = np.array([row.split()[: len(names)] for row in rows], dtype=np.float64)
        if table.shape != (count, len(names)):
            raise ValueError("truncated vertex list")
    elif fmt in ("binary_little_endian", "binary_big_endian"):
        order = "<" if fmt == "binary_little_endian" else ">"
        dtype = np.dtype([(n, order + t) for n, t in zip(names, types)])
        if len(body) < count * dtype.itemsize:
            raise ValueError("truncated vertex list")
        table = np.frombuffer(body, dtype=dtype, count=count)
    else:
        raise ValueError(f"unknown PLY format {fmt!r}")
    return _xyz(table, names)


def _parse_pcd(data: bytes) -> np.ndarray:
    lines, body = _split_header(data, b"DATA")
    header = {}
    for line in lines:
        words = line.split()
        if words and not words[0].startswith("#"):
            header[words[0].upper()] = words[1:]
    names = header["FIELDS"]
    sizes = [int(s) for s in header["SIZE"]]
    kinds = header["TYPE"]
    counts = [int(c) for c in header.get("COUNT", ["1"] * len(names))]
    points = int(header["POINTS"][0])
    mode = header["DATA"][0].lower()
    if mode == "ascii":
        columns = [f"{n}_{i}" if c > 1 else n for n, c in zip(names, counts) for i in range(c)]
        rows = [row.split() for row in body.decode("ascii").split("\n") if row.strip()][:points]
        table = np.array(rows, dtype=np.float64)
        if table.shape != (points, len(columns)):
            raise ValueError("truncated point list")
        return _xyz(table, columns)
    if mode == "binary":
        dtype = np.dtype([(n, "<" + _PCD_TYPES[(k, s)], (c,)) if c > 1 else (n, "<" + _PCD_TYPES[(k, s)])
                          for n, s, k, c in zip(names, sizes, kinds, counts)])
        if len(body) < points * dtype.itemsize:
            raise ValueError("truncated point list")
        return _xyz(np.frombuffer(body, dtype=dtype, count=points), names)
    raise ValueError(f"unsupported PCD DATA mode {mode!r} (ascii and binary are)")
