"""From a run's config to the batched environments the trainer steps.

The trainer and stable-baselines3's ``HerReplayBuffer`` speak SB3's ``VecEnv`` dialect (lists
of info dicts, ``terminal_observation``, ``TimeLimit.truncated``); the ``envs`` package
speaks gymnasium's ``VectorEnv``. :class:`SB3VectorEnv` translates, so the one batched
implementation in ``envs`` serves both.
"""

from __future__ import annotations

from typing import Any, Sequence, cast

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from omegaconf import DictConfig, OmegaConf
from stable_baselines3.common.vec_env import VecEnv

import envs  # noqa: F401  (registers the octree/ ids)
from envs.vector_env import OctreeVectorEnv
from octosweep.config import EpisodeEnd, plain

# The run config's top-level keys that are env arguments (docs/environments.md).
ENV_KEYS = ("reward_type", "observation_type", "ray_range", "frame_stack", "goal_frame", "collision", "step_levels",
            "backend")  # fmt: skip


def env_kwargs(cfg: DictConfig) -> dict[str, Any]:
    """The keyword arguments the run's task id is made with."""
    kwargs = cast(dict[str, Any], OmegaConf.to_container(cfg.task.kwargs, resolve=True))
    for key in ENV_KEYS:
        kwargs[key] = plain(cfg[key])
    # Under fixed_horizon (baselines' HER, which stepped every episode T steps whatever the env
    # said) success does not end an episode: the time limit ends each at T, as a truncation.
    kwargs["terminate_on_success"] = plain(cfg.protocol.episode_end) == EpisodeEnd.terminate.value
    return kwargs


def make_vector_env(cfg: DictConfig, num_envs: int) -> SB3VectorEnv:
    """``num_envs`` episodes of the run's task stepped together, in SB3's VecEnv dialect."""
    vector = gym.make_vec(
        cfg.task.id,
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        max_episode_steps=cfg.task.max_episode_steps,
        autoreset_mode=AutoresetMode.SAME_STEP,
        **env_kwargs(cfg),
    )
    return SB3VectorEnv(vector)


class SB3VectorEnv(VecEnv):
    """A gymnasium ``VectorEnv`` with SAME_STEP autoreset, seen as an SB3 ``VecEnv``."""

    def __init__(self, vector: gym.vector.VectorEnv) -> None:
        self.vector = vector
        self.octree = cast(OctreeVectorEnv, vector.unwrapped)  # the batched task below the wrappers
        super().__init__(vector.num_envs, vector.single_observation_space, vector.single_action_space)
        self._actions: np.ndarray | None = None

    @property
    def max_step_size(self) -> float:
        return float(self.octree.max_step_size)

    def reset(self) -> dict[str, np.ndarray]:
        seed = self._seeds if any(s is not None for s in self._seeds) else None
        obs, _ = self.vector.reset(seed=seed)  # type: ignore[arg-type]  # vector envs take a seed per env
        self._reset_seeds()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        assert self._actions is not None, "step_async must come first"
        obs, rewards, terminated, truncated, infos = self.vector.step(self._actions)
        dones = terminated | truncated
        # Only an episode's end carries information SB3 reads (this runs on every step).
        per_env: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in dones.nonzero()[0]:  # np.flatnonzero's wrappers cost more, on every step
            per_env[i] = {
                "is_success": bool(infos["final_info"]["is_success"][i]),
                "terminal_observation": infos["final_obs"][i],  # gymnasium: an object array of dicts
                "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
            }
        return obs, rewards.astype(np.float32), dones, per_env

    def close(self) -> None:
        self.vector.close()

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        return self.octree.compute_reward(achieved_goal, desired_goal, info)

    # HerReplayBuffer computes relabelled rewards through env_method("compute_reward").
    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        value = getattr(self.octree, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError(f"{type(self).__name__} does not set attributes on its batched env")

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        self._seeds = [None if seed is None else seed + i for i in range(self.num_envs)]
        return self._seeds
