"""The Office tasks: start and goal free, known and joined by a collision-free path."""

from collections import deque

import gymnasium as gym
import numpy as np
from conftest import write_bt

import envs
from envs.sampling import free_components
from envs.tasks import OFFICE_GOAL, OFFICE_START


def _bfs_path(world, start, goal):
    """Breadth-first search over face-adjacent free voxels; the path as voxel centres."""
    centres, labels = free_components(world)
    free = {tuple(np.round(c / world.voxel_size - 0.5).astype(int)) for c in centres[labels > 0]}
    first = tuple(np.round(np.asarray(start) / world.voxel_size - 0.5).astype(int))
    last = tuple(np.round(np.asarray(goal) / world.voxel_size - 0.5).astype(int))
    parent, queue = {first: None}, deque([first])
    while queue:
        cell = queue.popleft()
        if cell == last:
            path = []
            while cell is not None:
                path.append((np.array(cell) + 0.5) * world.voxel_size)
                cell = parent[cell]
            return path[::-1]
        for axis in range(3):
            for step in (-1, 1):
                nxt = list(cell)
                nxt[axis] += step
                nxt = tuple(nxt)
                if nxt in free and nxt not in parent:
                    parent[nxt] = cell
                    queue.append(nxt)
    return None


def test_office_start_and_goal_are_joined_by_a_free_path():
    env = gym.make("octree/Office-v0").unwrapped
    env.reset(seed=0)
    np.testing.assert_allclose(env.position, OFFICE_START)
    np.testing.assert_allclose(env.goal, OFFICE_GOAL)
    assert abs(env.position[1]) < 1.2 and env.goal[1] > 1.2  # corridor -> a room off it
    path = _bfs_path(env.world, env.position, env.goal)
    assert path is not None
    for a, b in zip(path[:-1], path[1:], strict=True):  # each hop checked by the env's own segment test
        assert not env.collides(a, b)


def test_office_randomized_pairs_are_far_apart_and_connected():
    env = gym.make("octree/OfficeRandomized-v0").unwrapped
    centres, labels = free_components(env.world)
    lookup = {tuple(np.round(c, 6)): label for c, label in zip(centres, labels, strict=True)}
    for seed in range(20):
        env.reset(seed=seed)
        assert np.linalg.norm(env.position - env.goal) >= 5.0
        assert env.is_free(np.stack([env.position, env.goal])).all()
        assert lookup[tuple(np.round(env.position, 6))] == lookup[tuple(np.round(env.goal, 6))] > 0


def test_map_v0_takes_any_map_file(tmp_path):
    room = envs.resolve_map({"type": "room", "resolution": 0.5, "size": [6.0, 4.0, 3.0], "origin": [0.0, 0.0, 0.0]})
    path = tmp_path / "room.bt"
    write_bt(room, path)
    env = gym.make("octree/Map-v0", map=str(path)).unwrapped
    env.reset(seed=0)
    assert env.is_free(np.stack([env.position, env.goal])).all()
    fixed = gym.make(
        "octree/Map-v0", map=str(path), start_range=[-2.0, 0, 0], goal_range=[[1, -1, -1], [2, 1, 1]]
    ).unwrapped
    fixed.reset(seed=0)
    assert fixed.position[0] == -2.0 and 1 <= fixed.goal[0] <= 2
