"""Generated rooms, map files and maps built from point clouds (numpy, PLY, PCD)."""

import itertools

import gymnasium as gym
import numpy as np
import octomap
import pytest
from conftest import write_bt

import envs
from envs.world import OctreeWorld

ROOM = {"type": "room", "resolution": 1.0, "size": [20.0, 10.0, 10.0], "origin": [0.0, 0.0, 0.0]}


def _state(tree, point):
    node = tree.search(np.asarray(point, dtype=float))
    try:
        return "occupied" if tree.isNodeOccupied(node) else "free"
    except octomap.NullPointerException:
        return "unknown"


def _grid(low, high):
    """Voxel centres (1 m voxels) of the box low..high."""
    axes = [np.arange(lo + 0.5, hi) for lo, hi in zip(low, high, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def test_room_is_the_thesis_room_one_voxel_longer_on_the_plus_side():
    tree = envs.resolve_map(ROOM)
    states = [_state(tree, p) for p in _grid([-10, -5, -5], [11, 6, 6])]
    # The thesis's rays miss a few voxels near the walls: those stay unknown, none is occupied.
    assert states.count("free") > 0.98 * len(states) and "occupied" not in states
    assert _state(tree, [10.5, 0.5, 0.5]) == "free" and _state(tree, [0.5, 5.5, 0.5]) == "free"
    assert _state(tree, [11.5, 0.5, 0.5]) == "occupied" and _state(tree, [-10.5, 0.5, 0.5]) == "occupied"
    assert _state(tree, [0.5, -5.5, 0.5]) == "occupied" and _state(tree, [0.5, 0.5, 6.5]) == "occupied"
    assert _state(tree, [12.5, 0.5, 0.5]) == "unknown"
    assert envs.resolve_map(ROOM) is tree  # cached per parameters


def test_centred_room_is_free_exactly_inside_its_size():
    tree = envs.resolve_map({**ROOM, "layout": "centred"})
    assert {_state(tree, p) for p in _grid([-10, -5, -5], [10, 5, 5])} == {"free"}
    assert _state(tree, [10.5, 0.5, 0.5]) == "occupied" and _state(tree, [0.5, -5.5, 0.5]) == "occupied"
    assert _state(tree, [11.5, 0.5, 0.5]) == "unknown"


def _thesis_room(resolution, size, origin, wall_range=None):
    """The room as the thesis's appendix A builds it, written out here independently of envs."""
    r, origin = resolution, np.asarray(origin, dtype=float)
    x, y, z = [np.mgrid[-s // 2 - r : np.ceil(s / 2) + r * 2 : r] for s in np.asarray(size, dtype=float)]
    faces = [((x.min(), x.max()), y, z), (x, (y.min(), y.max()), z), (x, y, (z.min(), z.max()))]
    bounds = np.array([p for axes in faces for p in itertools.product(*axes)], dtype=float)
    tree = octomap.OcTree(r)
    tree.insertPointCloud(origin + bounds, origin, lazy_eval=wall_range is not None)
    if wall_range is not None:
        ranges = [np.arange(lo, hi, r) for lo, hi in np.asarray(wall_range, dtype=float).T]
        for point in itertools.product(*ranges):
            tree.updateNode(np.array(point), True, lazy_eval=True)
        tree.updateInnerOccupancy()
    return tree


def _thesis_observation(tree, position, visual_range, voxel=1.0):
    """26 samples per layer i: search(position + direction * offset_i, depth 16 - i), occupancy or 1 for no node."""
    directions = list(itertools.product((0, -1, 1), repeat=3))[1:]
    values = []
    for layer in range(visual_range):
        offset = voxel * (1.0 if layer == 0 else 2**layer + 0.5)
        for direction in directions:
            node = tree.search(position + np.array(direction) * offset, 16 - layer)
            try:
                values.append(node.getOccupancy())
            except octomap.NullPointerException:
                values.append(1.0)
    return np.array(values, dtype=np.float32)


@pytest.mark.parametrize("task_id", ["octree/WallNear-v0", "octree/WallFar-v0", "octree/EmptyRandomized-v0"])
def test_room_task_observations_match_the_thesis_room(task_id):
    """Random episodes: every observation equals one read from a room built the thesis's way."""
    env = gym.make(task_id)
    spec = gym.spec(task_id).kwargs
    room = spec["map"]
    thesis = _thesis_room(room["resolution"], room["size"], room["origin"], room.get("wall_range"))
    centred = envs.resolve_map({**room, "layout": "centred"})
    rng = np.random.default_rng(0)
    steps = differs = 0
    for episode in range(4):
        obs, _ = env.reset(seed=episode)
        for _ in range(40):
            position = env.unwrapped.position
            want = _thesis_observation(thesis, position, spec["visual_range"])
            np.testing.assert_array_equal(obs["observation"], want)
            differs += not np.array_equal(want, _thesis_observation(centred, position, spec["visual_range"]))
            steps += 1
            obs, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 3))
            if terminated or truncated:
                break
    assert steps >= 40 and differs > 0  # the symmetric box would not pass: near walls it reads differently


def test_wall_task_adds_occupied_block():
    tree = envs.resolve_map({**ROOM, "wall_range": [[-1.0, -4.0, -4.0], [1.0, 4.0, 4.0]]})
    assert _state(tree, [0.5, 3.5, -3.5]) == "occupied" and _state(tree, [-0.5, 0.5, 0.5]) == "occupied"
    assert _state(tree, [0.5, 4.5, 0.5]) == "free" and _state(tree, [1.5, 0.5, 0.5]) == "free"


def test_ot_and_bt_files_load(tmp_path):
    tree = envs.resolve_map(ROOM)
    assert tree.write(str(tmp_path / "room.ot").encode())
    write_bt(tree, tmp_path / "room.bt")
    for name in ("room.ot", "room.bt"):
        loaded = envs.load_tree(tmp_path / name)
        assert loaded.getNumLeafNodes() > 0 and _state(loaded, [0.5, 0.5, 0.5]) == "free"
    with pytest.raises(ValueError, match="map"):
        envs.load_tree(tmp_path / "missing.bt")


def _scan():
    """A sensor at the origin looking at a plane at x = 3.05 (a wall), on 0.1 m voxel centres."""
    y, z = np.meshgrid(np.arange(-0.95, 1, 0.1), np.arange(-0.95, 1, 0.1))
    return np.stack([np.full(y.size, 3.05), y.ravel(), z.ravel()], -1)


def _write_ply(path, points, binary):
    header = (
        f"ply\nformat {'binary_little_endian' if binary else 'ascii'} 1.0\ncomment test\nelement vertex {len(points)}\n"
        "property float x\nproperty float y\nproperty float z\nproperty uchar red\nend_header\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode())
        if binary:
            table = np.zeros(len(points), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1")])
            table["x"], table["y"], table["z"] = points.T
            f.write(table.tobytes())
        else:
            f.write("".join(f"{x} {y} {z} 7\n" for x, y, z in points).encode())


def _write_pcd(path, points, binary):
    header = (
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        f"WIDTH {len(points)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\n"
        f"DATA {'binary' if binary else 'ascii'}\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode())
        data = np.concatenate([points, np.ones((len(points), 1))], 1).astype("<f4")
        f.write(data.tobytes() if binary else "".join(" ".join(map(str, row)) + "\n" for row in data).encode())


@pytest.mark.parametrize("suffix, writer", [(".ply", _write_ply), (".pcd", _write_pcd)])
@pytest.mark.parametrize("binary", [False, True])
def test_point_cloud_files_round_trip(tmp_path, suffix, writer, binary):
    points = _scan()
    path = tmp_path / f"scan{suffix}"
    writer(path, points, binary)
    np.testing.assert_allclose(envs.read_point_cloud(path), points, rtol=0, atol=1e-6)
    from_file = envs.resolve_map({"type": "points", "resolution": 0.1, "clouds": [str(path)], "origins": [[0, 0, 0]]})
    from_array = envs.tree_from_point_clouds([points.astype(np.float32)], [[0, 0, 0]], 0.1)
    assert from_file.getNumLeafNodes() == from_array.getNumLeafNodes()
    assert _state(from_file, points[45]) == "occupied" and _state(from_file, [1.55, 0.05, 0.05]) == "free"
    assert _state(from_file, [4.05, 0.05, 0.05]) == "unknown"


def test_env_on_point_cloud_map():
    points = _scan()
    env = envs.OctreeEnv(
        map={"type": "points", "resolution": 0.1, "clouds": [points], "origins": [[0, 0, 0]]},
        start_range=[0.55, 0.05, 0.05],
        goal_range=[2.05, 0.05, 0.05],
        visual_range=1,
    )
    env.reset(seed=0)
    assert env.collides(env.position, [3.55, 0.05, 0.05])  # through the scanned wall
    assert not env.collides(env.position, env.goal)


def test_point_cloud_errors(tmp_path):
    with pytest.raises(ValueError, match="empty"):
        envs.tree_from_point_clouds([np.zeros((0, 3))], [[0, 0, 0]], 0.1)
    with pytest.raises(ValueError, match="origins"):
        envs.tree_from_point_clouds([_scan()], [], 0.1)
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nend_header\n1\n")
    with pytest.raises(ValueError, match="point cloud file"):
        envs.read_point_cloud(bad)
    with pytest.raises(ValueError, match="point cloud file"):
        envs.read_point_cloud(tmp_path / "missing.pcd")


def test_depth_changes_voxel_size():
    tree = envs.resolve_map("geb079.bt")
    assert OctreeWorld(tree, 14, 1, "compiled").voxel_size == pytest.approx(0.32)
    assert OctreeWorld(tree, None, 1, "compiled").voxel_size == pytest.approx(0.08)


BUILDING = {"type": "building", "rooms": [3, 2], "room_size": [3.0, 5.0], "boxes": [1, 2], "pillars": [1, 1]}


def _floor_cells(tree):
    """Every voxel of the building's grid: (centres (n, 3), state strings) from OctoMap itself."""
    low, high = np.array(tree.getMetricMin()), np.array(tree.getMetricMax())
    r = tree.getResolution()
    axes = [np.arange(lo + r / 2, hi, r) for lo, hi in zip(low, high, strict=True)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return centres, np.array([_state(tree, c) for c in centres])


def test_a_building_is_its_seed_walled_known_and_one_connected_space():
    from envs.freespace import FreeSpace
    from envs.generated import _cached_building as cached_building

    trees = [envs.resolve_map({**BUILDING, "seed": seed}) for seed in (0, 0, 1)]
    assert trees[0] is trees[1]  # cached per description within a process
    cached_building.cache_clear()
    assert envs.resolve_map({**BUILDING, "seed": 0}).write() == trees[0].write()  # the seed alone decides the tree
    assert trees[2].write() != trees[0].write()
    for tree in (trees[0], trees[2]):
        centres, states = _floor_cells(tree)
        low, high = np.array(tree.getMetricMin()), np.array(tree.getMetricMax())
        on_hull = (np.abs(centres - low) < 0.2).any(axis=1) | (np.abs(centres - high) < 0.2).any(axis=1)
        assert (states[on_hull] == "occupied").all()  # outer walls, floor and ceiling
        assert "unknown" not in set(states)  # inside the hull everything is known
        inner = states[~on_hull]
        assert 0.5 < (inner == "free").mean() < 0.97  # inner walls and clutter, mostly free
        assert _state(tree, high + 1.0) == "unknown"  # outside: no nodes
        # Doorways join every room, and no clutter cuts one off: one component.
        assert FreeSpace(tree, tree.getTreeDepth()).labels.max() == 0


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"type": "building"}, "needs a seed"),
        ({"type": "building", "seed": 1, "floors": 2}, "needs a seed and takes"),
        ({"type": "building", "seed": -1}, "seed must be"),
        ({"type": "building", "seed": 1, "rooms": [0, 2]}, "rooms must be"),
        ({"type": "building", "seed": 1, "room_size": [6.0, 3.0]}, "room_size must be"),
        ({"type": "building", "seed": 1, "extra_doors": 2}, "extra_doors"),
        ({"type": "building", "seed": 1, "rooms": [40, 40], "resolution": 0.05}, "voxels"),
    ],
)
def test_building_errors_are_one_line(spec, message):
    with pytest.raises(ValueError, match=message) as info:
        envs.resolve_map(spec)
    assert "\n" not in str(info.value)


def test_the_building_task_flies_a_held_out_building():
    """task=building's env on one generator seed, and the same env on another: both real
    goal envs with connected starts and goals, raycast observations of one shape."""
    from octosweep.config import compose
    from octosweep.environment import env_kwargs

    shapes = []
    for seed in (0, 1000):
        cfg = compose("task=building", f"task.kwargs.map.seed={seed}", "observation_type=raycast")
        env = gym.make(cfg.task.id, max_episode_steps=cfg.task.max_episode_steps, **env_kwargs(cfg))
        obs, _ = env.reset(seed=3)
        base = env.unwrapped
        assert np.linalg.norm(base.goal - base.position) >= 3.0 and base.world.is_free([base.goal]).all()
        obs, *_ = env.step(env.action_space.sample())
        shapes.append(obs["observation"].shape)
    assert shapes == [(26,), (26,)]


def test_episodes_on_several_buildings_start_in_each_and_end_in_their_own():
    """A list of seeds: the buildings side by side, unknown between them; with components="all"
    the starts fall in every building and each goal in its start's."""
    from envs.sampling import free_components

    spec = {"type": "building", "seed": [3, 4], "rooms": [2, 1], "room_size": [3.0, 4.0]}
    env = envs.OctreeEnv(map=spec, start_range="auto", goal_range="auto", min_distance=2.0, components="all")
    centres, labels = free_components(env.world)
    assert labels.max() == 2  # two buildings, each one free component
    component = {tuple(c): label for c, label in zip(centres.round(6), labels, strict=True)}
    pairs = []
    for seed in range(40):
        env.reset(seed=seed)
        pairs.append((component[tuple(env.position.round(6))], component[tuple(env.goal.round(6))]))
    assert all(start == goal for start, goal in pairs) and {start for start, _ in pairs} == {1, 2}
    largest = envs.OctreeEnv(map=spec, start_range="auto", goal_range="auto", min_distance=2.0)
    starts = set()
    for seed in range(20):
        largest.reset(seed=seed)
        starts.add(component[tuple(largest.position.round(6))])
    assert len(starts) == 1  # the default: the largest building only
