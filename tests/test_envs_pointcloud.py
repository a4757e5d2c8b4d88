"""Point-cloud files (PLY, PCD, LAS/LAZ, xyz text, OctoMap scan graphs), the on-disk tree
cache, the one-line errors, and training on a scan from the command line."""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path

import gymnasium as gym
import laspy
import meshio
import numpy as np
import octomap
import pytest
from conftest import TINY, run_command, run_job
from pypcd4 import Encoding, PointCloud

import envs
import envs.maps
from envs import cloud_cache


def _wall():
    """A plane at x = 3.05 seen from the origin, on 0.1 m voxel centres."""
    y, z = np.meshgrid(np.arange(-0.95, 1, 0.1), np.arange(-0.95, 1, 0.1))
    return np.stack([np.full(y.size, 3.05), y.ravel(), z.ravel()], -1)


def _room(size=(4.0, 3.0, 2.4), step=0.1):
    """The six walls of a closed box around the origin, a point every ``step``."""
    axes = [np.arange(0, s + step / 2, step) - s / 2 for s in size]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return grid[(np.abs(np.abs(grid) - np.array(size) / 2) < 1e-9).any(1)]


def _write_ply(path, points, text):
    # A colour beside x, y, z, as scanners write it: the reader must keep only the points.
    meshio.write_points_cells(
        str(path),
        points.astype(np.float32),
        [],
        binary=not text,
        point_data={"red": np.full(len(points), 7, dtype=np.uint8)},
    )


def _write_pcd(path, points, encoding):
    PointCloud.from_xyz_points(points.astype(np.float32)).save(path, encoding=encoding)


def _write_las(path, points):
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales, header.offsets = [0.001] * 3, [0.0] * 3
    las = laspy.LasData(header)
    las.x, las.y, las.z = points.T
    las.write(str(path))  # .laz compressed by lazrs


def _write_graph(path, scans, edges=True):
    """An OctoMap scan graph written field by field as octomap/src/ScanGraph.cpp does:
    scans are (local points, translation, quaternion w x y z)."""
    out = [struct.pack("<I", len(scans))]
    for node, (points, translation, rotation) in enumerate(scans):
        out.append(struct.pack("<I", len(points)))
        out += [struct.pack("<i3d", 3, *p) for p in points]
        out += [struct.pack("<i3d", 3, *translation), struct.pack("<i4d", 4, *rotation), struct.pack("<I", node)]
    if edges:
        out.append(struct.pack("<I", 1))
        out.append(
            struct.pack("<II", 0, 1)
            + struct.pack("<i3d", 3, 1, 0, 0)
            + struct.pack("<i4d", 4, 1, 0, 0, 0)
            + struct.pack("<d", 1.0)
        )
    Path(path).write_bytes(b"".join(out))


WRITERS = {
    "ascii.ply": lambda p, pts: _write_ply(p, pts, text=True),
    "binary.ply": lambda p, pts: _write_ply(p, pts, text=False),
    "ascii.pcd": lambda p, pts: _write_pcd(p, pts, Encoding.ASCII),
    "binary.pcd": lambda p, pts: _write_pcd(p, pts, Encoding.BINARY),
    "compressed.pcd": lambda p, pts: _write_pcd(p, pts, Encoding.BINARY_COMPRESSED),
    "scan.las": _write_las,
    "scan.laz": _write_las,
    "scan.xyz": lambda p, pts: np.savetxt(p, np.c_[pts, np.ones(len(pts))], header="x y z intensity"),
    "scan.txt": lambda p, pts: np.savetxt(p, pts, delimiter=","),
    "scan.graph": lambda p, pts: _write_graph(p, [(pts, (0, 0, 0), (1, 0, 0, 0))]),
}


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh cache directory, an empty in-process cache, and a count of the trees built."""
    directory = tmp_path / "cache"
    monkeypatch.setenv(cloud_cache.CACHE_ENV, str(directory))
    monkeypatch.setattr(envs.maps, "_points_cache", {})
    builds = []
    build = envs.maps.tree_from_point_clouds
    monkeypatch.setattr(envs.maps, "tree_from_point_clouds", lambda *a: builds.append(a) or build(*a))
    return directory, builds


@pytest.mark.parametrize("name", sorted(WRITERS))
def test_each_format_reads_back_the_same_points(tmp_path, cache, name):
    points = _wall()
    path = tmp_path / name
    WRITERS[name](path, points)
    np.testing.assert_allclose(envs.read_point_cloud(path), points, rtol=0, atol=1e-6)
    tree = envs.resolve_map(str(path))
    assert tree.getNumLeafNodes() == envs.tree_from_point_clouds([points], [[0, 0, 0]], 0.1).getNumLeafNodes()


def test_scan_graph_poses_take_scans_into_the_map_frame(tmp_path):
    quarter_turn = (np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4))  # 90 degrees about z
    path = tmp_path / "two.graph"
    _write_graph(
        path, [([(1.0, 0, 0)], (0, 0, 0), (1, 0, 0, 0)), ([(1.0, 0, 0), (2.0, 0, 0)], (1, 0, 0), quarter_turn)]
    )
    first, second = envs.pointcloud.read_scans(path)
    np.testing.assert_allclose(first.points, [[1, 0, 0]])
    np.testing.assert_allclose(second.points, [[1, 1, 0], [1, 2, 0]], atol=1e-12)
    np.testing.assert_allclose(second.origin, [1, 0, 0])
    _write_graph(path, [([(1.0, 0, 0)], (0, 0, 0), (1, 0, 0, 0))], edges=False)  # no edge count: still a graph
    assert len(envs.pointcloud.read_scans(path)) == 1


def test_pcd_viewpoint_is_the_sensor_origin(tmp_path, cache):
    path = tmp_path / "seen_from_x1.pcd"
    cloud = PointCloud.from_xyz_points(_wall().astype(np.float32))
    cloud.metadata = cloud.metadata.model_copy(update={"viewpoint": (1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)})
    cloud.save(path, encoding=Encoding.ASCII)
    tree = envs.resolve_map(str(path))
    assert tree.isNodeOccupied(tree.search(np.array([1.55, 0.05, 0.05]))) is False  # a ray from x = 1 crossed it
    with pytest.raises(octomap.NullPointerException):
        tree.isNodeOccupied(tree.search(np.array([0.55, 0.05, 0.05])))  # behind the sensor: unknown


def test_second_build_is_a_cache_hit(tmp_path, cache):
    directory, builds = cache
    path = tmp_path / "scan.ply"
    _write_ply(path, _wall(), text=False)
    spec = {"clouds": [str(path)], "origins": [[0, 0, 0]], "resolution": 0.1}
    first = envs.resolve_map(spec)
    (cached,) = directory.glob("*.ot")
    mtime = cached.stat().st_mtime_ns
    envs.maps._points_cache.clear()  # as a new process would start
    again = envs.resolve_map(spec)
    assert len(builds) == 1 and cached.stat().st_mtime_ns == mtime
    assert again.write() == first.write()
    copy = tmp_path / "moved.ply"  # the key is the content, not the name
    copy.write_bytes(path.read_bytes())
    envs.resolve_map({**spec, "clouds": [str(copy)]})
    assert len(builds) == 1


def test_cache_key_follows_the_content(tmp_path, cache):
    directory, builds = cache
    path = tmp_path / "scan.xyz"
    np.savetxt(path, _wall())
    args = ([str(path)], [[0.0, 0.0, 0.0]], 0.1, -1.0)
    key = cloud_cache.content_key(*args)
    envs.resolve_map(str(path))
    np.savetxt(path, _wall() + [0.5, 0, 0])  # the wall moved
    assert cloud_cache.content_key(*args) != key
    assert cloud_cache.content_key([str(path)], [[0.0, 0.0, 0.0]], 0.2, -1.0) != cloud_cache.content_key(*args)
    assert cloud_cache.content_key([str(path)], [[1.0, 0.0, 0.0]], 0.1, -1.0) != cloud_cache.content_key(*args)
    moved = envs.resolve_map(str(path))  # in the same process too: the file's stamp changed
    assert len(builds) == 2 and len(list(directory.glob("*.ot"))) == 2
    assert moved.isNodeOccupied(moved.search(np.array([3.55, 0.05, 0.05])))


@pytest.mark.parametrize(
    "damage",
    [
        lambda data: data[: len(data) // 2],
        lambda data: b"not a tree",
        lambda data: data.replace(b"res 0.1", b"res 0.2"),
    ],
)
def test_a_damaged_cache_file_is_built_again(tmp_path, cache, damage):
    directory, builds = cache
    path = tmp_path / "scan.ply"
    _write_ply(path, _wall(), text=True)
    first = envs.resolve_map(str(path)).write()
    (cached,) = directory.glob("*.ot")
    cached.write_bytes(damage(cached.read_bytes()))
    envs.maps._points_cache.clear()
    assert envs.resolve_map(str(path)).write() == first and len(builds) == 2
    envs.maps._points_cache.clear()
    assert envs.resolve_map(str(path)).write() == first and len(builds) == 2  # the rebuilt file is whole again


def test_an_unwritable_cache_only_warns(tmp_path, cache, monkeypatch, caplog):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.setenv(cloud_cache.CACHE_ENV, str(blocker / "trees"))
    path = tmp_path / "scan.xyz"
    np.savetxt(path, _wall())
    assert envs.resolve_map(str(path)).getNumLeafNodes() > 0
    assert "cannot cache" in caplog.text


def _errors(tmp_path):
    """(map description, what the error names) for each mistake a user can make."""
    (tmp_path / "empty.xyz").write_text("# no points\n")
    (tmp_path / "broken.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nend_header\n1\n")
    (tmp_path / "zero.ply").write_bytes(b"")
    (tmp_path / "other.ply").write_bytes(b"solid cube\n")  # an STL renamed: meshio would exit the process
    (tmp_path / "header_cut.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vert")  # meshio would loop forever
    (tmp_path / "nan.xyz").write_text("1 2 3\nnan 0 0\n")
    (tmp_path / "short.graph").write_bytes(struct.pack("<II", 1, 5))
    np.savetxt(tmp_path / "ok.xyz", _wall())
    _write_graph(tmp_path / "ok.graph", [(_wall(), (0, 0, 0), (1, 0, 0, 0))])
    ok = str(tmp_path / "ok.xyz")
    return [
        ({"clouds": [ok], "resolution": 0}, r"^map\.resolution must be a positive number"),
        ({"clouds": [ok], "resolution": -0.1}, r"^map\.resolution must be a positive number"),
        ({"clouds": [ok, ok], "origins": [[0, 0, 0]]}, r"^map\.origins must give one sensor origin per cloud"),
        ({"clouds": [ok], "origins": [[0, 0]]}, r"^map\.origins must be 3 finite numbers"),
        ({"clouds": [str(tmp_path / "ok.graph")], "origins": [[0, 0, 0]]}, r"^map\.origins: .* scan graph"),
        ({"clouds": [str(tmp_path / "scan.e57")]}, r"^map\.clouds: .* must end in one of \.ply, \.pcd"),
        ({"clouds": [str(tmp_path / "missing.pcd")]}, r"^map\.clouds: .* does not exist"),
        ({"clouds": [str(tmp_path / "empty.xyz")]}, r"^map\.clouds: .* is empty"),
        ({"clouds": [str(tmp_path / "broken.ply")]}, r"^map\.clouds: .* is corrupt or not a \.ply file"),
        ({"clouds": [str(tmp_path / "zero.ply")]}, r"^map\.clouds: .* is corrupt or not a \.ply file \(it is empty"),
        ({"clouds": [str(tmp_path / "other.ply")]}, r"^map\.clouds: .* is corrupt or not a \.ply file \(it does not"),
        ({"clouds": [str(tmp_path / "header_cut.ply")]}, r"^map\.clouds: .* is truncated or not a \.ply file"),
        ({"clouds": [str(tmp_path / "short.graph")]}, r"^map\.clouds: .* truncated"),
        ({"clouds": [str(tmp_path / "nan.xyz")]}, r"^map\.clouds: .* non-finite"),
        ({"clouds": [_wall() + 1e6]}, r"^map\.clouds: .* beyond the \+-3276\.8 m"),
        ({"clouds": []}, r"^map\.clouds must be a point-cloud file"),
        ({"clouds": [ok], "resolutoin": 0.1}, r"^map: unknown point-cloud keys \['resolutoin'\]"),
        (str(tmp_path / "scan.e57"), r"must end in \.bt or \.ot \(a tree\) or in one of \.ply"),
    ]


def test_mistakes_get_one_line_errors_naming_the_parameter(tmp_path, cache):
    for spec, match in _errors(tmp_path):
        with pytest.raises(ValueError, match=match) as error:
            envs.resolve_map(spec)
        assert "\n" not in str(error.value), spec


def test_an_episode_on_a_scanned_room(tmp_path, cache):
    path = tmp_path / "room.ply"
    _write_ply(path, _room(), text=False)
    env = gym.make(
        "octree/Map-v0", map={"clouds": [str(path)], "origins": [[0, 0, 0]], "resolution": 0.1}, max_episode_steps=5
    )
    env.reset(seed=0)
    low, high = -np.array([2.0, 1.5, 1.2]), np.array([2.0, 1.5, 1.2])
    assert ((env.unwrapped.goal > low) & (env.unwrapped.goal < high)).all()  # drawn inside the scanned room
    for _ in range(5):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
    assert truncated or terminated
    assert len(list(cache[0].glob("*.ot"))) == 1


def test_train_on_a_ply_from_the_command_line(tmp_path, cache):
    path = tmp_path / "room.ply"
    _write_ply(path, _room(), text=False)
    run_dir = tmp_path / "run"
    run_job(
        run_dir,
        *[o for o in TINY if not o.startswith("task=")],
        "task=map",
        f"task.kwargs.map={path}",
        "task.max_episode_steps=20",
        "epochs=1",
    )
    assert json.loads((run_dir / "result.json").read_text())["status"] == "complete"
    assert len(list(cache[0].glob("*.ot"))) == 1 and len(cache[1]) == 1


@pytest.mark.parametrize("suffix", envs.pointcloud.CLOUD_SUFFIXES)
def test_an_empty_file_of_each_format_is_one_line_naming_it(tmp_path, cache, suffix):
    path = tmp_path / f"zero{suffix}"
    path.write_bytes(b"")
    # A text table with no rows is a cloud with no points; every other format needs a header.
    said = "is empty" if suffix in (".xyz", ".txt") else f"is corrupt or not a {suffix} file (it is empty: 0 bytes)"
    with pytest.raises(ValueError, match=rf"^map\.clouds: .*{re.escape(repr(str(path)))} {re.escape(said)}$") as error:
        envs.resolve_map(str(path))
    assert "\n" not in str(error.value)


def test_an_empty_ply_on_the_command_line_is_one_line(tmp_path, cache, capsys):
    path = tmp_path / "scan.ply"
    path.write_bytes(b"")
    code, err = run_command(
        capsys, *TINY, "task=map", f"task.kwargs.map={path}", "epochs=1", f"hydra.run.dir={tmp_path / 'run'}"
    )
    assert code == 2, err
    assert err.strip().splitlines() == [
        f"octosweep: error: map.clouds: point cloud file '{path}' is corrupt or not a .ply file (it is empty: 0 bytes)"
    ]
