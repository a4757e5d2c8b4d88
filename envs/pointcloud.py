"""Readers for the point clouds a user brings, chosen by the file's extension.

* ``.ply`` through meshio, ``.pcd`` through pypcd4 (ASCII, binary and binary_compressed),
  ``.las``/``.laz`` through laspy (LAZ decompressed by lazrs), ``.xyz``/``.txt`` (one
  ``x y z`` point a line, more columns ignored, ``#`` comments) through numpy;
* ``.graph``, OctoMap's scan graph (what its ``graph2tree`` tool turns into a tree), through
  our own reader: no library reads it (see ``_read_scan_graph`` for the layout).

Only x, y and z are kept, as float64. A file may also say where its sensor stood: a PCD's
VIEWPOINT, each scan's pose in a scan graph; that origin comes with the points.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

CLOUD_SUFFIXES = (".ply", ".pcd", ".las", ".laz", ".xyz", ".txt", ".graph")
_TEXT_SUFFIXES = (".xyz", ".txt")  # a table of points, empty when it holds none


@dataclass(frozen=True)
class Scan:
    """Points seen in one sweep of a sensor and, where the file says it, the sensor's origin."""

    points: np.ndarray  # (n, 3) float64, in the map's frame
    origin: np.ndarray | None  # (3,) float64, or None where the file does not say


def is_cloud_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` names a point-cloud file (by its extension) rather than a tree."""
    return os.fspath(path).lower().endswith(CLOUD_SUFFIXES)


def check_cloud_file(path: str | os.PathLike) -> str:
    """``path`` as a string, once it is known to be an existing file of a format read here."""
    path = os.fspath(path)
    if not is_cloud_file(path):
        raise ValueError(f"point cloud file {path!r} must end in one of {', '.join(CLOUD_SUFFIXES)}")
    if not os.path.isfile(path):
        raise ValueError(f"point cloud file {path!r} does not exist")
    return path


def read_scans(path: str | os.PathLike) -> list[Scan]:
    """The scans of a point-cloud file: one, or one per node of a ``.graph``."""
    path = check_cloud_file(path)
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in _TEXT_SUFFIXES and os.path.getsize(path) == 0:
        # Every binary or headed format needs a header: an empty file is a broken download or
        # copy, not a cloud with no points (an empty text file is that: the caller says so).
        raise ValueError(f"point cloud file {path!r} is corrupt or not a {suffix} file (it is empty: 0 bytes)")
    try:
        return _READERS[suffix](path)
    except _CloudError as error:
        raise ValueError(f"point cloud file {path!r} {error}") from None
    except ImportError as error:  # a project dependency missing from this environment
        raise ValueError(f"reading {suffix} files needs {error.name} (pip install -e . installs it)") from None
    except MemoryError:
        raise
    except Exception as error:  # the libraries raise many types (struct.error, EOFError, their own): all mean corrupt
        reason = (str(error).strip().splitlines() or [type(error).__name__])[0]
        raise ValueError(f"point cloud file {path!r} is corrupt or not a {suffix} file ({reason})") from None


def read_point_cloud(path: str | os.PathLike) -> np.ndarray:
    """The (n, 3) float64 points of a point-cloud file (a scan graph's scans all together)."""
    scans = read_scans(path)
    return np.concatenate([s.points for s in scans]) if scans else np.zeros((0, 3))


class _CloudError(Exception):
    """A file that parses but cannot be a point cloud for us (the message completes a sentence)."""


def _require_xyz(names: tuple[str, ...]) -> None:
    """Fail unless a table's fields include x, y and z."""
    missing = [axis for axis in "xyz" if axis not in names]
    if missing:
        raise _CloudError(f"has no {', '.join(missing)} field (fields: {', '.join(names)})")


def _require_ply_header(path: str) -> None:
    """Fail unless the file holds a whole PLY header: meshio reads a header cut short (a
    truncated file) in an endless loop, waiting for a line that never comes."""
    marker, tail = b"end_header", b""
    with open(path, "rb") as f:
        if f.read(3) != b"ply":
            raise _CloudError("is corrupt or not a .ply file (it does not start with 'ply')")
        while chunk := f.read(65536):
            if marker in tail + chunk:
                return
            tail = chunk[-len(marker) :]
    raise _CloudError("is truncated or not a .ply file (its header has no end_header line)")


# Each library is imported when a file of its kind is read, so that ``import envs`` stays
# quick for the many runs that read none (pypcd4 alone brings pydantic).
def _read_ply(path: str) -> list[Scan]:
    import meshio.ply

    _require_ply_header(path)
    # The format's own reader: meshio.read prints a ReadError and calls sys.exit(1) instead
    # of raising it (meshio 5.3), so a file whose header is not a PLY's would end the process.
    points = np.asarray(meshio.ply.read(path).points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise _CloudError(f"has no x, y, z vertices (points of shape {points.shape})")
    return [Scan(points, None)]


def _read_pcd(path: str) -> list[Scan]:
    from pypcd4 import PointCloud

    cloud = PointCloud.from_path(path)
    _require_xyz(tuple(cloud.fields))
    points = np.asarray(cloud.numpy(("x", "y", "z")), dtype=np.float64)
    # VIEWPOINT is the sensor's pose in the points' own frame (PCL's sensor_origin_): its
    # translation is where the rays start.
    return [Scan(points, np.asarray(cloud.metadata.viewpoint[:3], dtype=np.float64))]


def _read_las(path: str) -> list[Scan]:
    import laspy

    return [Scan(np.asarray(laspy.read(path).xyz, dtype=np.float64), None)]


def _read_text(path: str) -> list[Scan]:
    with open(path, "rb") as f:
        head = f.read(4096)
    # Comma-separated exports are as common as space-separated ones.
    delimiter = "," if b"," in head else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # an empty file: reported by the caller, in its words
        points = np.loadtxt(path, dtype=np.float64, comments="#", delimiter=delimiter, usecols=(0, 1, 2), ndmin=2)
    return [Scan(points, None)]


# OctoMap's scan graph (octomap/src/ScanGraph.cpp, Pointcloud.cpp, math/Pose6D.cpp): native
# byte order, little-endian on every machine OctoMap is used on. Every vector is written
# with its length first (an int32 3 or 4), then its values as float64.
_VECTOR3 = np.dtype([("length", "<i4"), ("value", "<f8", (3,))])
_QUATERNION = np.dtype([("length", "<i4"), ("value", "<f8", (4,))])  # w, x, y, z
_POSE = np.dtype([("translation", _VECTOR3), ("rotation", _QUATERNION)])
_EDGE_BYTES = 4 + 4 + _POSE.itemsize + 8  # two node ids, the constraint's pose, a float64 weight


def _rotation_matrix(quaternion: np.ndarray) -> np.ndarray:
    """The rotation of a quaternion (w, x, y, z), normalised first."""
    norm = np.linalg.norm(quaternion)
    if not np.isfinite(norm) or norm == 0:
        raise _CloudError(f"holds a scan pose with no rotation (quaternion {quaternion.tolist()})")
    w, x, y, z = quaternion / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _read_scan_graph(path: str) -> list[Scan]:
    """An OctoMap ``.graph``: uint32 node count, then per node (a scan) its points (uint32
    count, then that many vectors), the sensor's pose (translation vector, rotation
    quaternion) and a uint32 id; then a uint32 edge count and the edges, which a map does
    not need. Points are in the sensor's frame: the pose takes them into the map's."""
    with open(path, "rb") as f:
        data = f.read()

    def take(dtype: np.dtype, count: int, offset: int) -> np.ndarray:
        if offset + count * dtype.itemsize > len(data):
            raise _CloudError("is truncated or not an OctoMap scan graph")
        return np.frombuffer(data, dtype=dtype, count=count, offset=offset)

    (nodes,), offset = take(np.dtype("<u4"), 1, 0), 4
    scans = []
    for _ in range(int(nodes)):
        (count,), offset = take(np.dtype("<u4"), 1, offset), offset + 4
        points = take(_VECTOR3, int(count), offset)
        offset += int(count) * _VECTOR3.itemsize
        (pose,), offset = take(_POSE, 1, offset), offset + _POSE.itemsize + 4  # the uint32 id is skipped
        lengths = np.concatenate([points["length"], [pose["translation"]["length"]]])
        if (lengths != 3).any() or pose["rotation"]["length"] != 4:
            raise _CloudError("is not an OctoMap scan graph (its vectors' lengths are not 3 and 4)")
        translation = pose["translation"]["value"].astype(np.float64)
        world = points["value"] @ _rotation_matrix(pose["rotation"]["value"]).T + translation
        scans.append(Scan(world, translation))
    # What follows the nodes is the edges (ScanGraph::readBinary reads none at end of file);
    # a length that does not fit them means this is not a scan graph.
    if offset != len(data):
        (edges,) = take(np.dtype("<u4"), 1, offset)
        if offset + 4 + int(edges) * _EDGE_BYTES != len(data):
            raise _CloudError("is not an OctoMap scan graph (its size does not match its node and edge counts)")
    return scans


_READERS: dict[str, Callable[[str], list[Scan]]] = {
    ".ply": _read_ply,
    ".pcd": _read_pcd,
    ".las": _read_las,
    ".laz": _read_las,
    ".xyz": _read_text,
    ".txt": _read_text,
    ".graph": _read_scan_graph,
}
