"""The vector env gives the same results as N single envs with the same seeds."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import envs  # noqa: F401  (registers the ids)
from envs.vector_env import OctreeVectorEnv


def _compare_infos(a, b):
    for key in ("is_success", "collision", "distance"):
        assert (key in a) == (key in b), key
        if key in a:
            np.testing.assert_array_equal(a[f"_{key}"], b[f"_{key}"])
            np.testing.assert_array_equal(a[key][a[f"_{key}"]], b[key][b[f"_{key}"]])


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize(
    "task_id, kwargs",
    [
        ("octree/RandomDirectionSparseContinuous-v0", {}),
        ("octree/WallNear-v0", {}),
        ("octree/OfficeRandomized-v0", {}),
        ("octree/WallNear-v0", {"frame_stack": 3, "observation_type": "raycast"}),
        ("octree/OfficeRandomized-v0", {"step_levels": 2, "frame_stack": 2, "goal_frame": "start"}),
    ],
)
def test_vector_equals_single_envs(task_id, kwargs, mode):
    n, steps = 5, 60
    vec = gym.make_vec(
        task_id,
        num_envs=n,
        vectorization_mode="vector_entry_point",
        autoreset_mode=mode,
        max_episode_steps=25,
        **kwargs,
    )
    assert isinstance(vec.unwrapped, OctreeVectorEnv)
    ref = SyncVectorEnv(
        [lambda: gym.make(task_id, max_episode_steps=25, **kwargs) for _ in range(n)], autoreset_mode=mode
    )
    obs_v, _ = vec.reset(seed=11)
    obs_r, _ = ref.reset(seed=11)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(steps):
        for key in obs_r:
            np.testing.assert_array_equal(obs_v[key], obs_r[key])
        actions = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
        obs_v, rew_v, term_v, trunc_v, info_v = vec.step(actions)
        obs_r, rew_r, term_r, trunc_r, info_r = ref.step(actions)
        np.testing.assert_array_equal(rew_v, rew_r)
        np.testing.assert_array_equal(term_v, term_r)
        np.testing.assert_array_equal(trunc_v, trunc_r)
        _compare_infos(info_v, info_r)
        if mode == AutoresetMode.SAME_STEP and "final_obs" in info_r:
            np.testing.assert_array_equal(info_v["_final_obs"], info_r["_final_obs"])
            for i in np.flatnonzero(info_r["_final_obs"]):
                for key in info_r["final_obs"][i]:
                    np.testing.assert_array_equal(info_v["final_obs"][i][key], info_r["final_obs"][i][key])
            _compare_infos(info_v["final_info"], info_r["final_info"])
        ends += int((term_r | trunc_r).sum())
    assert ends > 0  # autoreset really happened


def test_vector_attributes_and_reward():
    vec = gym.make_vec("octree/EmptyRandomized-v0", num_envs=8, vectorization_mode="vector_entry_point")
    assert vec.unwrapped.max_step_size == 3.5
    obs, _ = vec.reset(seed=0)
    assert obs["observation"].shape == (8, 26)
    rewards = vec.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], {})
    assert rewards.shape == (8,)
    with pytest.raises(ValueError, match="action"):
        vec.step(np.zeros((7, 3)))
    with pytest.raises(ValueError, match="num_envs"):
        OctreeVectorEnv(num_envs=0, **gym.spec("octree/EmptyRandomized-v0").kwargs)
    with pytest.raises(ValueError, match="autoreset_mode"):
        OctreeVectorEnv(num_envs=2, autoreset_mode="sometimes", **gym.spec("octree/EmptyRandomized-v0").kwargs)


@pytest.mark.parametrize("backend", ["compiled", "octomap"])
def test_a_frame_stack_is_the_last_frames_of_the_plain_env(backend):
    """frame_stack=k: the observation is the plain env's last k observations, oldest first,
    an episode's first one repeated; the goals are the plain env's."""
    k = 3
    plain, stacked = (
        gym.make("octree/WallNear-v0", backend=backend, frame_stack=f, max_episode_steps=6) for f in (1, k)
    )
    assert stacked.observation_space["observation"].shape == (26 * k,)
    rng = np.random.default_rng(1)
    for episode in range(3):
        a, _ = plain.reset(seed=episode)
        b, _ = stacked.reset(seed=episode)
        frames, done = [a["observation"]] * k, False
        while True:
            np.testing.assert_array_equal(b["observation"], np.concatenate(frames[-k:]))
            np.testing.assert_array_equal(b["desired_goal"], a["desired_goal"])
            if done:
                break
            action = rng.uniform(-1, 1, 3).astype(np.float32)
            a, _, terminated, truncated, _ = plain.step(action)
            b, *_ = stacked.step(action)
            frames.append(a["observation"])
            done = terminated or truncated
        assert len(frames) > k  # the stack really rolled
