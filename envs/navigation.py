"""The point-navigation task on a batch of agents: moves, goal frames, rewards, success.

``OctreeEnv`` runs it on a batch of one and ``OctreeVectorEnv`` on N, so both give the
same numbers by construction.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import octomap

from envs.maps import MapSpec, resolve_map
from envs.sampling import FreeSpaceSampler, RangeSampler
from envs.world import OctreeWorld

REWARD_TYPES = ("sparse", "dense")
OBSERVATION_TYPES = ("continuous", "discrete")
GOAL_FRAMES = ("thesis", "relative", "absolute")


def _choice(value: Any, name: str, options: tuple[str, ...]) -> str:
    if value not in options:
        raise ValueError(f"{name} must be one of {options}, got {value!r}")
    return value


class NavigationTask:
    """Everything about the task that does not depend on how many agents run it."""

    def __init__(
        self,
        map: MapSpec,
        start_range: Any,
        goal_range: Any,
        distance_threshold: float = 0.5,
        visual_range: int = 1,
        depth: int | None = None,
        max_step_size: float | None = None,
        reward_type: str = "sparse",
        observation_type: str = "continuous",
        goal_frame: str = "absolute",
        end_on_collision: bool = False,
        backend: str = "compiled",
        min_distance: float = 0.0,
    ) -> None:
        self.reward_type = _choice(reward_type, "reward_type", REWARD_TYPES)
        self.observation_type = _choice(observation_type, "observation_type", OBSERVATION_TYPES)
        self.goal_frame = _choice(goal_frame, "goal_frame", GOAL_FRAMES)
        if not np.isfinite(distance_threshold) or distance_threshold < 0:
            raise ValueError(f"distance_threshold must be a number >= 0, got {distance_threshold!r}")
        self.distance_threshold = float(distance_threshold)
        self.end_on_collision = bool(end_on_collision)
        self.tree: octomap.OcTree = resolve_map(map)
        self.world = OctreeWorld(self.tree, depth, visual_range, backend)
        if max_step_size is None:
            max_step_size = self.world.voxel_size * ((2 << self.world.visual_range) - 0.5)
        if not np.isfinite(max_step_size) or max_step_size <= 0:
            raise ValueError(f"max_step_size must be a positive number, got {max_step_size!r}")
        self.max_step_size = float(max_step_size)
        auto = [r is not None and isinstance(r, str) and r == "auto" for r in (start_range, goal_range)]
        if any(auto) and not all(auto):
            raise ValueError("start_range and goal_range must both be 'auto' or both be explicit")
        self.sampler = (FreeSpaceSampler(self.world, min_distance) if all(auto)
                        else RangeSampler(self.world, start_range, goal_range))
        self.observation_space, self.action_space = self._spaces()

    def _spaces(self) -> tuple[gym.spaces.Dict, gym.spaces.Box]:
        low, high = self.world.bounds / self.max_step_size
        extent = high - low
        if self.goal_frame == "absolute":
            achieved = desired = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        else:
            achieved = gym.spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
            desired = gym.spaces.Box(-extent.astype(np.float32), extent.astype(np.float32), dtype=np.float32)
        observation = gym.spaces.Box(0.0, 1.0, (self.world.observation_size,), dtype=np.float32)
        spaces = gym.spaces.Dict(observation=observation, achieved_goal=achieved, desired_goal=desired)
        return spaces, gym.spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)

    # --- batched pieces ------------------------------------------------------------------

    def check_actions(self, actions: Any, n: int) -> np.ndarray:
        """Actions as (n, 3) float64 clipped to the action box (a user's wrong shape is an error)."""
        array = np.asarray(actions, dtype=np.float64)
        if array.size != n * 3:
            raise ValueError(f"action must have shape {(n, 3) if n > 1 else (3,)}, got {array.shape}")
        array = array.reshape(n, 3)
        if not np.isfinite(array).all():
            raise ValueError("action must be finite")
        return np.clip(array, -1.0, 1.0)

    def achieved_goal(self, positions: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """The goal-space point reached: the step taken (0 after a collision), or the position."""
        return positions / self.max_step_size if self.goal_frame == "absolute" else steps

    def desired_goal(self, positions: np.ndarray, goals: np.ndarray, frozen: np.ndarray) -> np.ndarray:
        if self.goal_frame == "absolute":
            return goals / self.max_step_size
        if self.goal_frame == "thesis":
            return frozen  # read once per episode by the thesis's agent
        return (goals - positions) / self.max_step_size

    def observe(self, positions: np.ndarray, goals: np.ndarray, steps: np.ndarray, frozen: np.ndarray) -> dict[str, np.ndarray]:
        """The batched Dict observation."""
        return {
            "observation": self.world.observe(positions, self.observation_type),
            "achieved_goal": self.achieved_goal(positions, steps).astype(np.float32),
            "desired_goal": self.desired_goal(positions, goals, frozen).astype(np.float32),
        }

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any = None) -> np.ndarray:
        """Reward for reaching ``achieved_goal`` when ``desired_goal`` was wanted; works on batches."""
        achieved = np.asarray(achieved_goal, dtype=np.float64)
        desired = np.asarray(desired_goal, dtype=np.float64)
        distance = np.linalg.norm(achieved - desired, axis=-1) * self.max_step_size
        if self.reward_type == "dense":
            return -distance
        reached = distance <= self.distance_threshold
        if self.goal_frame != "absolute":
            reached &= (achieved != 0).any(axis=-1)  # standing still never counts as a step taken
        return reached.astype(np.float64) - 1.0

    def move(self, positions: np.ndarray, goals: np.ndarray, frozen: np.ndarray, actions: np.ndarray):
        """One step for every agent.

        Returns new positions, steps taken (actions, 0 where collided), rewards,
        terminated flags and the info arrays (is_success, collision, distance).
        """
        desired_before = self.desired_goal(positions, goals, frozen)
        targets = positions + actions * self.max_step_size
        collision = self.world.collides(positions, targets)
        positions = np.where(collision[:, None], positions, targets)
        steps = np.where(collision[:, None], 0.0, actions)
        distance = np.linalg.norm(positions - goals, axis=-1)
        success = distance <= self.distance_threshold
        # The reward is for the goal the agent saw when it acted (its observation's desired goal).
        achieved = self.achieved_goal(positions, steps).astype(np.float32)
        rewards = self.compute_reward(achieved, desired_before.astype(np.float32))
        terminated = success | (collision & self.end_on_collision)
        info = {"is_success": success, "collision": collision, "distance": distance}
        return positions, steps, rewards, terminated, info

    def reset_one(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A new episode's start, goal and frozen desired goal for one agent."""
        start, goal = self.sampler.sample(rng)
        return start, goal, (goal - start) / self.max_step_size
