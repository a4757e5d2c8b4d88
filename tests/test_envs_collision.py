"""Collisions are checked along the whole segment, and agents never end in non-free space."""

import gymnasium as gym
import numpy as np
import pytest

import envs
from envs.world import OctreeWorld

WALL_ROOM = {
    "type": "room",
    "resolution": 1.0,
    "size": [20.0, 10.0, 10.0],
    "origin": [0.0, 0.0, 0.0],
    "wall_range": [[-1.0, -4.0, -4.0], [1.0, 4.0, 4.0]],
}


def test_segment_through_wall_collides_although_both_ends_are_free():
    world = OctreeWorld(envs.resolve_map(WALL_ROOM), None, 1, "compiled")
    start, end = np.array([[-1.5, 0.5, 0.5]]), np.array([[1.5, 0.5, 0.5]])
    assert world.is_free(np.concatenate([start, end])).all()
    assert world.collides(start, end)[0]
    # Around the wall's edge (y > 4) the same move is free.
    assert not world.collides(start + [0, 4, 0], end + [0, 4, 0])[0]


def test_leaving_the_map_collides():
    world = OctreeWorld(envs.resolve_map(WALL_ROOM), None, 1, "compiled")
    assert world.collides(np.array([[-7.5, 0, 0]]), np.array([[-7.5, 0, 40.0]]))[0]


@pytest.mark.parametrize("backend", ["compiled", "octomap"])
def test_segment_test_agrees_with_dense_sampling(backend):
    """A segment that passes through a non-free voxel (found by sampling it finely) collides."""
    world = OctreeWorld(envs.resolve_map("geb079.bt"), 14, 1, backend)
    rng = np.random.default_rng(3)
    cells = world.cell_centres(np.array([-2.0, -1.0, 0.2]), np.array([6.0, 1.0, 2.0]))
    starts = cells[world.is_free(cells)][rng.integers(0, 200, 150)] + rng.uniform(-0.15, 0.15, (150, 3))
    starts = starts[world.is_free(starts)]
    ends = starts + rng.uniform(-1.5, 1.5, starts.shape)
    collides = world.collides(starts, ends)
    t = np.linspace(0, 1, 400)
    for start, end, hit in zip(starts, ends, collides, strict=True):
        free = world.is_free(start + t[:, None] * (end - start))
        if not free.all():
            assert hit
    assert collides.any() and not collides.all()


def test_random_steps_never_end_in_non_free_space():
    """>= 100,000 seeded random steps over every task, batched on the compiled backend."""
    total = 0
    for task_id in envs.TASK_IDS:
        vec = gym.make_vec(task_id, num_envs=256, vectorization_mode="vector_entry_point")
        world = vec.unwrapped.task.world
        rng = np.random.default_rng(abs(hash(task_id)) % 2**32)
        vec.reset(seed=7)
        for _ in range(40):
            actions = rng.uniform(-1, 1, (256, 3))
            before = vec.unwrapped.positions.copy()
            _, _, _, _, infos = vec.step(actions)
            after = vec.unwrapped.positions
            assert world.is_free(after).all(), task_id
            assert world.inside(after).all(), task_id
            # Collided agents stay put; moved agents moved by exactly the scaled action.
            stepped = infos.get("_collision", np.zeros(256, bool))
            hit = stepped & infos.get("collision", np.zeros(256, bool))
            assert np.array_equal(after[hit], before[hit])
            ok = stepped & ~hit & ~(infos.get("is_success", np.zeros(256, bool)))
            np.testing.assert_allclose(after[ok] - before[ok], actions[ok] * vec.unwrapped.max_step_size)
            total += int(stepped.sum())
        vec.close()
    assert total >= 100_000
