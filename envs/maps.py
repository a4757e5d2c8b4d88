"""Building and loading the OctoMap trees the environments navigate.

A map is described by plain data so that Hydra configs can store it:

* a path to a ``.bt``/``.ot`` file, or the name of a file shipped in ``envs/data``
  (``"geb079.bt"``);
* ``{"type": "room", "resolution": r, "size": [sx, sy, sz], "origin": [ox, oy, oz],
  "wall_range": [[x0, y0, z0], [x1, y1, z1]] or None, "layout": "thesis"}``: the
  thesis's generated rooms (see ``make_room``). Every room task (RandomDirection*, Empty*,
  Wall*) uses ``layout="thesis"``, the default: the room the thesis's code builds, whose
  free inside reaches one voxel further on the + side of each axis (20 x 10 x 10 m at 1 m:
  free over [-10, 11) x [-5, 6) x [-5, 6), but for 28 voxels its rays miss, which stay
  unknown, while 122 voxels beyond its walls come out free). ``layout="centred"`` gives a
  box free over exactly ``origin +- size / 2`` (rounded out to whole voxels); no task uses it;
* ``{"type": "points", "resolution": r, "clouds": [...], "origins": [...],
  "max_range": -1.0}`` (``type`` may be left out): scans a user brings, each cloud an (n, 3)
  array or a point-cloud file (``.ply``, ``.pcd``, ``.las``/``.laz``, ``.xyz``/``.txt``,
  OctoMap's ``.graph``: see ``envs.pointcloud``), seen from its origin in ``origins`` (one
  per cloud; left out, or null for a cloud, takes the file's own: a PCD's VIEWPOINT, a scan
  graph's poses; else (0, 0, 0)). ``resolution`` defaults to 0.1 m;
* a point-cloud file's path alone, as ``{"clouds": [path]}``.
* ``{"type": "building", "seed": s, ...}``: a generated building, rooms joined by doorways
  and cluttered with boxes and pillars (``envs.generated.make_building`` has the keys).

An ``octomap.OcTree`` is accepted as is. Built trees are cached per description within
a process, so creating many environments on one map is cheap; the trees are never
modified by the environments. Trees built from point-cloud files are also cached on disk
by the files' content (``envs.cloud_cache``), so only the first run on a scan builds it.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from typing import Any, Union

import numpy as np
import octomap

from envs import cloud_cache
from envs.generated import BUILDING_KEYS, make_building
from envs.pointcloud import CLOUD_SUFFIXES, check_cloud_file, is_cloud_file, read_scans

DATA_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")

MapSpec = Union[str, os.PathLike, dict, octomap.OcTree]


def _vector3(value: Any, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (3,) or not np.isfinite(array).all():
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    return array


ROOM_LAYOUTS = ("thesis", "centred")
# Casting the room's rays costs about (size / resolution)**3 voxel visits: 100,000 wall
# points take OctoMap some 6 s, so this bound keeps a room build near a minute at most.
MAX_ROOM_WALL_POINTS = 500_000


def _room_axes(layout: str, resolution: float, size: np.ndarray, origin: np.ndarray) -> list[np.ndarray]:
    """Per axis, the coordinates of the room's wall grid; the walls are its first and last planes."""
    if layout == "thesis":
        # The thesis's np.mgrid[-s // 2 - r : ceil(s / 2) + 2 r : r] (its appendix A), which is
        # np.arange: the last point lies one voxel further from the origin than the first.
        return [
            o + np.arange(np.floor(-s / 2) - resolution, np.ceil(s / 2) + 2 * resolution, resolution)
            for s, o in zip(size, origin, strict=True)
        ]
    low = np.floor((origin - size / 2) / resolution).astype(np.int64) - 1
    high = np.ceil((origin + size / 2) / resolution).astype(np.int64)  # index of the outer layer
    return [(np.arange(lo, hi + 1) + 0.5) * resolution for lo, hi in zip(low, high, strict=True)]


def _room_wall_points(axes: list[np.ndarray]) -> np.ndarray:
    """Every grid point on the six faces of the grid ``axes`` spans (edges appear more than once)."""
    faces = []
    for axis in range(3):
        for end in (axes[axis][:1], axes[axis][-1:]):
            grids = [end if other == axis else axes[other] for other in range(3)]
            faces.append(np.stack(np.meshgrid(*grids, indexing="ij"), axis=-1).reshape(-1, 3))
    return np.concatenate(faces)


@functools.lru_cache(maxsize=32)
def _cached_room(
    resolution: float, size: tuple, origin: tuple, wall_range: tuple | None, layout: str
) -> octomap.OcTree:
    tree = octomap.OcTree(resolution)
    size_a, origin_a = np.array(size), np.array(origin)
    # Every ray starts at the origin and ends on one wall point: the voxels it crosses
    # become free and known, the end voxels occupied, everything beyond stays unknown. Like
    # the thesis, a room that gets a wall inserts lazily and updates inner nodes once below.
    points = _room_wall_points(_room_axes(layout, resolution, size_a, origin_a))
    tree.insertPointCloud(points, origin_a, lazy_eval=wall_range is not None)
    if wall_range is not None:
        low, high = np.array(wall_range)
        axes = [np.arange(lo, hi, resolution) for lo, hi in zip(low, high, strict=True)]
        points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        for point in points:
            tree.updateNode(point, True, True)  # lazy: inner nodes are updated once below
        tree.updateInnerOccupancy()
    return tree


def make_room(
    resolution: float,
    size: Sequence[float],
    origin: Sequence[float] = (0, 0, 0),
    wall_range: Sequence[Sequence[float]] | None = None,
    layout: str = "thesis",
) -> octomap.OcTree:
    """The thesis's generated room: an empty box of ``size`` around ``origin``, walled, unknown outside.

    One point cloud is inserted from ``origin`` with a point on every voxel of the six
    walls. ``layout="thesis"`` places those points as the thesis's code does (at r = 1 m
    the free inside spans ``floor(-s/2) .. ceil(s/2) + 1`` around the origin per axis, one
    voxel more on the + side); ``"centred"`` puts the walls just outside ``origin +- size / 2``.
    ``wall_range`` ((2, 3) min/max corners) adds an occupied block: ``updateNode`` on the
    grid ``arange(min, max, resolution)`` of each axis, as the thesis's wall tasks do.
    """
    resolution = float(resolution)
    if not np.isfinite(resolution) or resolution <= 0:
        raise ValueError(f"resolution must be a positive number, got {resolution!r}")
    size_a = _vector3(size, "size")
    if (size_a <= 0).any():
        raise ValueError(f"size must be positive in every axis, got {size!r}")
    origin_a = _vector3(origin, "origin")
    if layout not in ROOM_LAYOUTS:
        raise ValueError(f"layout must be one of {ROOM_LAYOUTS}, got {layout!r}")
    axes = _room_axes(layout, resolution, size_a, origin_a)
    reach = max(np.abs(a).max() for a in axes) + resolution
    if reach >= 32768 * resolution:  # OctoMap's 16-bit keys span +-2**15 voxels around 0
        raise ValueError(
            f"a room of size {size_a.tolist()} at origin {origin_a.tolist()} reaches {reach:g} m, beyond "
            f"the +-{32768 * resolution:g} m a tree of resolution {resolution:g} holds: use a coarser "
            "resolution, or an origin nearer 0"
        )
    walls = 2 * sum(len(axes[a]) * len(axes[b]) for a, b in ((0, 1), (1, 2), (0, 2)))
    if walls > MAX_ROOM_WALL_POINTS:
        raise ValueError(
            f"a room of size {size_a.tolist()} at resolution {resolution:g} casts {walls:,} rays (at "
            f"most {MAX_ROOM_WALL_POINTS:,}, about a minute of OctoMap): use a coarser resolution or a "
            "smaller size"
        )
    wall = None
    if wall_range is not None:
        wall_a = np.asarray(wall_range, dtype=np.float64)
        if wall_a.shape != (2, 3) or not (wall_a[1] - wall_a[0] >= resolution).all():
            raise ValueError(f"wall_range must be (2, 3) min/max corners at least one voxel apart, got {wall_range!r}")
        wall = tuple(map(tuple, wall_a.tolist()))
    return _cached_room(resolution, tuple(size_a.tolist()), tuple(origin_a.tolist()), wall, layout)


@functools.lru_cache(maxsize=8)
def _cached_file(path: str, mtime: float) -> octomap.OcTree:
    with open(path, "rb") as f:
        head = f.read(64)
    if path.endswith(".bt") and not head.startswith(b"# Octomap OcTree binary file"):
        raise ValueError(f"map {path!r} is not an OctoMap binary (.bt) file")
    if path.endswith(".ot") and not head.startswith(b"# Octomap OcTree file"):
        raise ValueError(f"map {path!r} is not an OctoMap (.ot) file")
    tree = octomap.OcTree.read(path.encode()) if path.endswith(".ot") else octomap.OcTree(path.encode())
    if tree is None or tree.getRoot() is None or tree.getNumLeafNodes() == 0:
        raise ValueError(f"map {path!r} is corrupt or empty")
    return tree


def load_tree(path: str | os.PathLike) -> octomap.OcTree:
    """Load a ``.bt`` or ``.ot`` file (a bare name is looked up in the shipped ``envs/data``)."""
    path = os.fspath(path)
    if not os.path.exists(path) and os.path.exists(os.path.join(DATA_DIR, path)):
        path = os.path.join(DATA_DIR, path)
    if not path.endswith((".bt", ".ot")):
        raise ValueError(f"map file {path!r} must end in .bt or .ot")
    if not os.path.isfile(path):
        raise ValueError(f"map file {path!r} does not exist")
    path = os.path.abspath(path)
    try:
        return _cached_file(path, os.path.getmtime(path))
    except (RuntimeError, octomap.NullPointerException) as error:
        raise ValueError(f"map {path!r} is corrupt ({error})") from None


DEFAULT_CLOUD_RESOLUTION = 0.1
Cloud = Union[np.ndarray, str, os.PathLike]


def _cloud_list(clouds: Cloud | Sequence[Cloud]) -> list[np.ndarray | str]:
    """The clouds as a list (one path or array alone is one cloud), paths as strings."""
    if isinstance(clouds, (str, os.PathLike)) or (isinstance(clouds, np.ndarray) and clouds.ndim == 2):
        clouds = [clouds]
    if not isinstance(clouds, (list, tuple)) or len(clouds) == 0:
        raise ValueError(f"map.clouds must be a point-cloud file, an (n, 3) array or a list of them, got {clouds!r}")
    return [os.fspath(c) if isinstance(c, (str, os.PathLike)) else c for c in clouds]


def _points_args(
    clouds: Cloud | Sequence[Cloud], origins: Sequence | None, resolution: float, max_range: float
) -> tuple[list[np.ndarray | str], list[list[float] | None], float, float]:
    """The arguments of a point-cloud map checked (files exist, one origin per cloud) and
    made canonical, before any file is read."""
    resolution = float(resolution)
    if not np.isfinite(resolution) or resolution <= 0:
        raise ValueError(f"map.resolution must be a positive number of metres, got {resolution!r}")
    max_range = float(max_range)
    if not np.isfinite(max_range):
        raise ValueError(f"map.max_range must be a number of metres (-1 for no limit), got {max_range!r}")
    clouds = _cloud_list(clouds)
    for cloud in clouds:
        if isinstance(cloud, str):
            try:
                check_cloud_file(cloud)
            except ValueError as error:
                raise ValueError(f"map.clouds: {error}") from None
    if origins is None:
        origins = [None] * len(clouds)
    if isinstance(origins, (str, bytes)) or not isinstance(origins, (list, tuple)) or len(origins) != len(clouds):
        raise ValueError(
            f"map.origins must give one sensor origin per cloud ({len(clouds)} clouds, got {origins!r}); "
            "null takes the file's own origin, or (0, 0, 0)"
        )
    canonical = [None if o is None else _vector3(o, "map.origins").tolist() for o in origins]
    for cloud, origin in zip(clouds, canonical, strict=True):
        if origin is not None and isinstance(cloud, str) and cloud.lower().endswith(".graph"):
            raise ValueError(
                f"map.origins: {cloud!r} is a scan graph whose scans carry their own origins; give null for it"
            )
    return clouds, canonical, resolution, max_range


def _cloud_scans(
    index: int, cloud: np.ndarray | str, origin: list[float] | None, resolution: float
) -> list[tuple[np.ndarray, np.ndarray]]:
    """(points, sensor origin) per scan of the ``index``-th cloud, checked fit for a tree of ``resolution``."""
    name = repr(cloud) if isinstance(cloud, str) else f"#{index + 1} (an array)"
    if isinstance(cloud, str):
        try:
            scans = [(s.points, s.origin) for s in read_scans(cloud)]
        except ValueError as error:
            raise ValueError(f"map.clouds: {error}") from None
    else:
        points = np.asarray(cloud, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"map.clouds must be (n, 3) arrays of points, got shape {points.shape}")
        scans = [(points, None)]
    if sum(len(points) for points, _ in scans) == 0:
        raise ValueError(f"map.clouds: the point cloud {name} is empty")
    result = []
    for points, own in scans:
        if not np.isfinite(points).all():
            raise ValueError(f"map.clouds: the point cloud {name} holds non-finite coordinates (NaN or inf)")
        start = np.asarray(origin if origin is not None else own if own is not None else np.zeros(3), dtype=np.float64)
        reach = max(np.abs(points).max(initial=0.0), np.abs(start).max())
        if reach >= 32768 * resolution:  # OctoMap's 16-bit keys span +-2**15 voxels around 0
            raise ValueError(
                f"map.clouds: the point cloud {name} (or its origin) reaches {reach:g} m from 0, beyond the "
                f"+-{32768 * resolution:g} m a tree of map.resolution {resolution:g} holds: shift it "
                "towards 0 or use a coarser resolution"
            )
        result.append((np.ascontiguousarray(points), start))
    return result


def tree_from_point_clouds(
    clouds: Cloud | Sequence[Cloud],
    origins: Sequence | None = None,
    resolution: float = DEFAULT_CLOUD_RESOLUTION,
    max_range: float = -1.0,
) -> octomap.OcTree:
    """Build a tree from scans: each cloud (an (n, 3) array or a point-cloud file) cast from
    its sensor origin (``origins``: one per cloud, or None for the file's own, else 0).

    Builds every time; ``resolve_map`` caches the trees it builds, in memory and on disk."""
    clouds, origins, resolution, max_range = _points_args(clouds, origins, resolution, max_range)
    tree = octomap.OcTree(resolution)
    for index, (cloud, origin) in enumerate(zip(clouds, origins, strict=True)):
        for points, start in _cloud_scans(index, cloud, origin, resolution):
            if len(points):
                tree.insertPointCloud(points, start, max_range)
    return tree


def _freeze(value: Any) -> Any:
    """A hashable, canonical form of plain data (lists of numbers become tuples)."""
    if isinstance(value, np.ndarray):
        return ("ndarray", value.shape, value.dtype.str, value.tobytes())
    if isinstance(value, dict):
        return tuple(sorted((k, _freeze(v)) for k, v in value.items()))
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v) for v in value)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value


_points_cache: dict = {}
POINT_KEYS = ("type", "clouds", "origins", "resolution", "max_range")


def _file_stamps(clouds: list[np.ndarray | str]) -> tuple:
    """Size and modification time of each cloud file: an edited file is not served from memory."""
    stamps = []
    for cloud in clouds:
        if isinstance(cloud, str):
            stat = os.stat(cloud)
            stamps.append((os.path.abspath(cloud), stat.st_size, stat.st_mtime_ns))
    return tuple(stamps)


def _cached_points(spec: dict) -> octomap.OcTree:
    """Point-cloud trees cached by the content of their description: in memory per process
    (arrays included), and on disk by the files' bytes where a cloud is a file."""
    unknown = set(spec) - set(POINT_KEYS)
    if unknown:
        raise ValueError(f"map: unknown point-cloud keys {sorted(unknown)} (known: {', '.join(POINT_KEYS[1:])})")
    if "clouds" not in spec:
        raise ValueError(f"map.clouds: give the point clouds (files ending in {', '.join(CLOUD_SUFFIXES)}, or arrays)")
    args = _points_args(
        spec["clouds"],
        spec.get("origins"),
        spec.get("resolution", DEFAULT_CLOUD_RESOLUTION),
        spec.get("max_range", -1.0),
    )
    stamps = _file_stamps(args[0])
    key = (_freeze(args), stamps)
    if key not in _points_cache:
        if len(_points_cache) >= 16:
            _points_cache.pop(next(iter(_points_cache)))  # oldest first
        if stamps:
            _points_cache[key] = cloud_cache.cached_tree(
                cloud_cache.content_key(*args), lambda: tree_from_point_clouds(*args)
            )
        else:  # arrays only: already in memory, and nothing a later process could share
            _points_cache[key] = tree_from_point_clouds(*args)
    return _points_cache[key]


def resolve_map(spec: MapSpec) -> octomap.OcTree:
    """Turn a map description (see the module docstring) into an ``octomap.OcTree``."""
    if isinstance(spec, octomap.OcTree):
        return spec
    if isinstance(spec, (str, os.PathLike)):
        if is_cloud_file(spec):
            return _cached_points({"clouds": [spec]})
        if not os.fspath(spec).endswith((".bt", ".ot")):
            raise ValueError(
                f"map {os.fspath(spec)!r} must end in .bt or .ot (a tree) or in one of "
                f"{', '.join(CLOUD_SUFFIXES)} (a point cloud)"
            )
        return load_tree(spec)
    if not isinstance(spec, dict):
        raise ValueError(f"map must be a path, a dict or an octomap.OcTree, got {type(spec).__name__}")
    # A dict with clouds is a point-cloud map without saying so (task.kwargs.map.clouds=...).
    kind = spec.get("type", "points" if "clouds" in spec else None)
    if kind == "room":
        unknown = set(spec) - {"type", "resolution", "size", "origin", "wall_range", "layout"}
        if unknown:
            raise ValueError(f"map: unknown room keys {sorted(unknown)}")
        return make_room(
            spec.get("resolution", 1.0),
            spec["size"],
            spec.get("origin", (0, 0, 0)),
            spec.get("wall_range"),
            spec.get("layout", "thesis"),
        )
    if kind == "points":
        return _cached_points(spec)
    if kind == "building":
        unknown = set(spec) - {"type", *BUILDING_KEYS}
        if unknown or "seed" not in spec:
            raise ValueError(f"map: a building needs a seed and takes {list(BUILDING_KEYS)}, got {sorted(spec)}")
        return make_building(**{key: value for key, value in spec.items() if key != "type"})
    raise ValueError(
        f"map: unknown map type {kind!r} (use 'room', 'building' or 'points', give clouds, or give a file path)"
    )
