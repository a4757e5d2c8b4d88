"""The simulated lidar sweep: its points, its files read back as a scan, and its command."""

from __future__ import annotations

import numpy as np
import octomap
import pytest

import envs
from envs.lidar import free_origins, main, scan, sphere_directions, sweep
from envs.maps import resolve_map
from envs.world import OctreeWorld

BUILDING = {"type": "building", "seed": 2000, "rooms": [2, 1]}


def _occupied(tree, points, depth) -> np.ndarray:
    """Straight from OctoMap: is the node at each point occupied."""
    out = np.zeros(len(points), dtype=bool)
    for i, point in enumerate(points):
        node = tree.search(point, depth)
        try:
            out[i] = tree.isNodeOccupied(node)
        except octomap.NullPointerException:
            pass
    return out


def test_directions_cover_the_sphere_evenly():
    directions = sphere_directions(2000)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0)
    np.testing.assert_allclose(directions.mean(axis=0), 0.0, atol=1e-3)
    octants = np.unique(np.sign(directions) @ [1, 2, 4], return_counts=True)[1]
    assert len(octants) == 8 and octants.min() > 0.9 * octants.max()


def test_a_scan_returns_points_in_the_walls_it_sees():
    tree = resolve_map(BUILDING)
    world = OctreeWorld(tree, None, 0, "compiled")
    origin = free_origins(world, 1, seed=0)[0]
    points = scan(world, origin, rays=500)
    assert 0.9 * 500 < len(points) <= 500  # an indoor sensor: nearly every ray hits a wall
    assert _occupied(tree, points, world.depth).all()
    # Each point is the first occupied voxel along its ray: the way there is free.
    t = world.ray_fractions(origin[None], points[:3] - origin)[0]
    assert (t > 0.9).all()
    with pytest.raises(ValueError, match="not in free, known space"):
        scan(world, np.array([100.0, 0, 0]))


def test_the_scans_rebuild_the_building_as_a_users_scan(tmp_path):
    """Written and read back as point-cloud files, the sweep gives a tree whose occupied
    voxels are the building's, and whose free voxels are free in the building but for the
    few that OctoMap clears where rays graze a floor or wall (a real scan's artefact too)."""
    building = resolve_map(BUILDING)
    world = OctreeWorld(building, None, 0, "compiled")
    files = sweep(building, free_origins(world, 3, seed=1), tmp_path, rays=3000)
    rebuilt = resolve_map({"clouds": [str(f) for f in files], "resolution": building.getResolution()})
    occupied = np.array([it.getCoordinate() for it in rebuilt.begin_leafs() if rebuilt.isNodeOccupied(it)])
    free = np.array([it.getCoordinate() for it in rebuilt.begin_leafs() if not rebuilt.isNodeOccupied(it)])
    assert len(occupied) > 500 and len(free) > 500
    assert _occupied(building, occupied, world.depth).all()
    assert _occupied(building, free, world.depth).mean() < 0.03
    env = envs.OctreeEnv(map={"clouds": [str(f) for f in files], "resolution": 0.25}, start_range="auto",
                         goal_range="auto", min_distance=2.0)  # fmt: skip
    env.reset(seed=0)
    assert env.is_free(np.stack([env.position, env.goal])).all()


def test_the_command_writes_scans_and_says_how_to_train_on_them(tmp_path, capsys):
    assert main([str(BUILDING).replace("'", '"'), "--origins", "2", "--rays", "200", "--out", str(tmp_path)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan_0.pcd", "scan_1.pcd"]
    assert "task=map 'task.kwargs.map={clouds:[" in capsys.readouterr().out
    assert main(['{"type": "building"}', "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("envs.lidar: error: map: a building needs a seed") and len(err.strip().splitlines()) == 1
