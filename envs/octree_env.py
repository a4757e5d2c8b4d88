"""The single-agent goal environment: ``NavigationTask`` on a batch of one."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from envs.maps import MapSpec
from envs.navigation import NavigationTask
from envs.step import GOAL, POS, SCALE


class OctreeEnv(gym.Env):
    """Point navigation in an OctoMap octree (thesis chapter 3), a gymnasium goal env.

    Observation: Dict(observation = 26 * visual_range occupancy samples, achieved_goal,
    desired_goal) in the frame ``goal_frame``; action: Box(-1, 1, (3,)) times
    ``max_step_size`` per axis. See ``docs/environments.md``: Observation, Actions, Goal frames,
    Rewards, Success and episode end (``terminate_on_success``), Collisions.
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
        terminate_on_success: bool = True,
        collision: str = "stay",
        ray_range: float = 4.0,
        components: str = "largest",
        frame_stack: int = 1,
        goal_scale: float = 1.0,
        step_levels: int = 0,
    ) -> None:
        self.task = NavigationTask(
            map,
            start_range,
            goal_range,
            distance_threshold,
            visual_range,
            depth,
            max_step_size,
            reward_type,
            observation_type,
            goal_frame,
            end_on_collision,
            backend,
            min_distance,
            terminate_on_success,
            collision,
            ray_range,
            components,
            frame_stack,
            goal_scale,
            step_levels,
        )
        self.observation_space = self.task.observation_space
        self.action_space = self.task.action_space
        self.world = self.task.world
        self.tree, self.depth, self.voxel_size = self.world.tree, self.world.depth, self.world.voxel_size
        self.bounds = self.world.bounds
        self.max_step_size = self.task.max_step_size
        self.distance_threshold = self.task.distance_threshold
        self._state = self.task.new_state(1)
        self._agent = np.zeros(1, dtype=np.int64)  # the batch's only index
        self._active = np.ones(1, dtype=bool)
        self._values, self._flags = self.task.new_results(1)

    @property
    def position(self) -> np.ndarray:
        """The agent's position, float64 (3,) (a copy: the state changes in place)."""
        return self._state[POS, 0].copy()

    @property
    def goal(self) -> np.ndarray:
        """The episode's goal, float64 (3,) (a copy)."""
        return self._state[GOAL, 0].copy()

    @property
    def step_size(self) -> float:
        """The largest move along each axis from here, metres: ``max_step_size``, times the
        scale where the agent is with scale-invariant stepping (``step_levels``)."""
        return float(self.max_step_size * self._state[SCALE, 0, 0])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.task.reset_agent(self._state, 0, self.np_random)
        observation, achieved, desired = self.task.observe(self._state, self._agent, squeeze=True)
        return {"observation": observation, "achieved_goal": achieved, "desired_goal": desired}, {}

    def step(self, action: Any):
        # The hot path of single-env training: one kernel call and a few conversions.
        observation, achieved, desired = self.task.step(
            self._state, action, self._active, self._values, self._flags, squeeze=True
        )
        reward, distance = self._values[:, 0].tolist()  # rows REWARD, DISTANCE
        terminated, success, collision = self._flags[:, 0].tolist()  # rows TERMINATED, SUCCESS, COLLISION
        obs = {"observation": observation, "achieved_goal": achieved, "desired_goal": desired}
        return obs, reward, terminated, False, {"is_success": success, "collision": collision, "distance": distance}

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """Batched reward (HER relabelling calls this with arrays of goals)."""
        return self.task.compute_reward(achieved_goal, desired_goal, info)

    def collides(self, start: np.ndarray, end: np.ndarray) -> bool:
        """The env's own segment test: True if the move start -> end would collide."""
        return bool(
            self.world.collides(np.asarray(start, dtype=np.float64)[None], np.asarray(end, dtype=np.float64)[None])[0]
        )

    def is_free(self, points: np.ndarray) -> np.ndarray:
        """Free and known at the query depth, per point."""
        return self.world.is_free(points)
