"""The single-agent goal environment: ``NavigationTask`` on a batch of one."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from envs.maps import MapSpec
from envs.navigation import NavigationTask


class OctreeEnv(gym.Env):
    """Point navigation in an OctoMap octree (thesis chapter 3), a gymnasium goal env.

    Observation: Dict(observation = 26 * visual_range occupancy samples, achieved_goal,
    desired_goal) in the frame ``goal_frame``; action: Box(-1, 1, (3,)) times
    ``max_step_size`` per axis. See ``../shared/SPEC.md`` sections 2 to 4.
    """

    metadata = {"render_modes": []}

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
        self.task = NavigationTask(map, start_range, goal_range, distance_threshold, visual_range, depth,
                                   max_step_size, reward_type, observation_type, goal_frame,
                                   end_on_collision, backend, min_distance)
        self.observation_space = self.task.observation_space
        self.action_space = self.task.action_space
        self.world = self.task.world
        self.tree, self.depth, self.voxel_size = self.world.tree, self.world.depth, self.world.voxel_size
        self.bounds = self.world.bounds
        self.max_step_size = self.task.max_step_size
        self.position = np.zeros(3)
        self.goal = np.zeros(3)
        self._frozen = np.zeros((1, 3))
        self._step = np.zeros((1, 3))

    def _obs(self) -> dict[str, np.ndarray]:
        batch = self.task.observe(self.position[None], self.goal[None], self._step, self._frozen)
        return {key: value[0] for key, value in batch.items()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        start, goal, frozen = self.task.reset_one(self.np_random)
        self.position, self.goal, self._frozen = start, goal, frozen[None]
        self._step = np.zeros((1, 3))
        return self._obs(), {}

    def step(self, action: Any):
        actions = self.task.check_actions(action, 1)
        positions, self._step, rewards, terminated, info = self.task.move(
            self.position[None], self.goal[None], self._frozen, actions)
        self.position = positions[0]
        info = {"is_success": bool(info["is_success"][0]), "collision": bool(info["collision"][0]),
                "distance": float(info["distance"][0])}
        return self._obs(), float(rewards[0]), bool(terminated[0]), False, info

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """Batched reward (HER relabelling calls this with arrays of goals)."""
        return self.task.compute_reward(achieved_goal, desired_goal, info)

    def collides(self, start: np.ndarray, end: np.ndarray) -> bool:
        """The env's own segment test: True if the move start -> end would collide."""
        return bool(self.world.collides(np.asarray(start, dtype=np.float64)[None], np.asarray(end, dtype=np.float64)[None])[0])

    def is_free(self, points: np.ndarray) -> np.ndarray:
        """Free and known at the query depth, per point."""
        return self.world.is_free(points)
