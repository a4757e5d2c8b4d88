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
from envs.memory import FrameStack
from envs.options import CollisionMode, GoalFrame, ObservationType, RewardType, choice, names
from envs.query import CompiledBackend
from envs.sampling import FreeSpaceSampler, RangeSampler, pulled_goal
from envs.step import (
    POS,
    SCALE,
    STAY,
    blocked_moves,
    clip_targets,
    compiled_observe,
    compiled_step,
    finish_moves,
    pack_constants,
    rewards,
    start_episode,
    write_goals,
)
from envs.world import DIRECTIONS, OctreeWorld

# The rays of observation_type raycast: the 26 directions of the voxel observation, as unit vectors.
RAY_DIRECTIONS = DIRECTIONS / np.linalg.norm(DIRECTIONS, axis=1, keepdims=True)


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
        terminate_on_success: bool = True,
        collision: str = "stay",
        ray_range: float = 4.0,
        components: str = "largest",
        frame_stack: int = 1,
        goal_scale: float = 1.0,
        step_levels: int = 0,
    ) -> None:
        self.reward_type = choice(reward_type, "reward_type", RewardType)
        self.observation_type = choice(observation_type, "observation_type", ObservationType)
        self.goal_frame = choice(goal_frame, "goal_frame", GoalFrame)
        if not np.isfinite(distance_threshold) or distance_threshold < 0:
            raise ValueError(f"distance_threshold must be a number >= 0, got {distance_threshold!r}")
        self.distance_threshold = float(distance_threshold)
        self.end_on_collision = bool(end_on_collision)
        self.collision = choice(collision, "collision", CollisionMode)
        self._collision_code = names(CollisionMode).index(self.collision)
        # False: success no longer ends an episode, only the time limit does (baselines' fixed
        # horizon, docs/environments.md, Success and episode end). A bool, not anything truthy:
        # a YAML "false" that arrived as a string would otherwise mean True.
        if not isinstance(terminate_on_success, (bool, np.bool_)):
            raise ValueError(f"terminate_on_success must be true or false, got {terminate_on_success!r}")
        self.terminate_on_success = bool(terminate_on_success)
        self.tree: octomap.OcTree = resolve_map(map)
        self.world = OctreeWorld(self.tree, depth, visual_range, backend, step_levels)
        if max_step_size is None:
            max_step_size = self.world.voxel_size * ((2 << self.world.visual_range) - 0.5)
        if not np.isfinite(max_step_size) or max_step_size <= 0:
            raise ValueError(f"max_step_size must be a positive number, got {max_step_size!r}")
        self.max_step_size = float(max_step_size)
        number = isinstance(ray_range, (int, float, np.number)) and not isinstance(ray_range, bool)
        if not number or not np.isfinite(ray_range) or ray_range <= 0:
            raise ValueError(f"ray_range must be a positive number (steps), got {ray_range!r}")
        self.ray_range = float(ray_range)
        # What the observation reads: the rays' vectors (raycast) or the voxel offsets.
        if self.observation_type == "raycast":
            self.probes = np.ascontiguousarray(RAY_DIRECTIONS * (self.ray_range * self.max_step_size))
            self.probe_layer = np.zeros(len(self.probes), dtype=np.int64)
        else:
            self.probes, self.probe_layer = self.world.offsets, self.world.offset_layer
        if isinstance(frame_stack, bool) or not isinstance(frame_stack, (int, np.integer)) or frame_stack < 1:
            raise ValueError(f"frame_stack must be a whole number >= 1 (frames observed), got {frame_stack!r}")
        self.frame_stack = int(frame_stack)
        # One frame: what the agent sees now (and with scale-invariant stepping, 1 / its scale);
        # its observation is the last frame_stack of them.
        self.frame_size = len(self.probes) + (self.world.step_levels > 0)
        self.observation_size = self.frame_size * self.frame_stack
        self._memory = FrameStack(self.frame_stack, self.frame_size) if self.frame_stack > 1 else None
        self._frame = np.empty((0, self.frame_size), dtype=np.float32)
        auto = [r is not None and isinstance(r, str) and r == "auto" for r in (start_range, goal_range)]
        if any(auto) and not all(auto):
            raise ValueError("start_range and goal_range must both be 'auto' or both be explicit")
        self.sampler = (
            FreeSpaceSampler(self.world, min_distance, components)
            if all(auto)
            else RangeSampler(self.world, start_range, goal_range)
        )
        self.goal_scale = goal_scale
        self.observation_space, self.action_space = self._spaces()
        self._kernel_constants()

    @property
    def goal_scale(self) -> float:
        """How far toward its drawn goal an episode's goal lies, in (0, 1]: 1 is the task's
        goal, less pulls it toward the start (:func:`envs.sampling.pulled_goal`). A goal
        curriculum raises it between resets; episodes already started keep their goals."""
        return self._goal_scale

    @goal_scale.setter
    def goal_scale(self, value: float) -> None:
        number = isinstance(value, (int, float, np.number)) and not isinstance(value, bool)
        if not number or not 0 < value <= 1:
            raise ValueError(f"goal_scale must be a number in (0, 1], got {value!r}")
        self._goal_scale = float(value)

    def _spaces(self) -> tuple[gym.spaces.Dict, gym.spaces.Box]:
        low, high = self.world.bounds / self.max_step_size
        extent = high - low
        if self.goal_frame == "absolute":
            achieved = desired = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        elif self.goal_frame == "start":  # offsets from a start inside the map
            achieved = desired = gym.spaces.Box(-extent.astype(np.float32), extent.astype(np.float32), dtype=np.float32)
        else:  # a step, in max steps: up to the largest scale
            largest = float(2**self.world.step_levels)
            achieved = gym.spaces.Box(-largest, largest, (3,), dtype=np.float32)
            desired = gym.spaces.Box(-extent.astype(np.float32), extent.astype(np.float32), dtype=np.float32)
        top = self.ray_range if self.observation_type == "raycast" else 1.0
        observation = gym.spaces.Box(0.0, top, (self.observation_size,), dtype=np.float32)
        spaces = gym.spaces.Dict(observation=observation, achieved_goal=achieved, desired_goal=desired)
        return spaces, gym.spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)

    # --- batched pieces ------------------------------------------------------------------
    # Agent state is one (4, n, 3) array (see envs.step); the kernels do the arithmetic.

    def _kernel_constants(self) -> None:
        """Arguments of the step kernels that never change, bound once."""
        world = self.world
        self._compiled = isinstance(world.backend, CompiledBackend)
        task = (
            self.max_step_size,
            self.distance_threshold,
            self.reward_type == "dense",
            names(GoalFrame).index(self.goal_frame),
            self.end_on_collision,
            names(ObservationType).index(self.observation_type),
            world.bounds,
            self.ray_range,
        )
        if not self._compiled:
            self._consts, self._codes = pack_constants(
                *task,
                end_on_success=self.terminate_on_success,
                collision=self._collision_code,
                step_levels=world.step_levels,
            )
            return
        backend = world.backend
        assert isinstance(backend, CompiledBackend)  # self._compiled
        info = backend.info
        self._consts, self._codes = pack_constants(
            *task,
            info.inv_res,
            info.max_val,
            info.tree_depth - world.depth,
            info.occ_thres_log,
            end_on_success=self.terminate_on_success,
            collision=self._collision_code,
            step_levels=world.step_levels,
        )
        longest = self.probes * float(2**world.step_levels)  # rays grow with the scale
        self._map_args = (
            self._consts,
            self._codes,
            self.probes,
            self.probe_layer,
            backend.table,
            backend.coarse_val,
            backend.coarse_brick,
            backend.bricks,
            np.empty((backend.ray_bound(longest) if self.observation_type == "raycast" else 1, 4)),  # rays' walks
            np.empty(3),  # a ray's vector at the agent's scale
        )
        self._scratch = np.empty((11, 3))  # the step kernel's work space (it allocates nothing)

    def new_state(self, n: int) -> np.ndarray:
        """State of n agents (envs.step): (6, n, 3) float64, zero but for a scale of 1."""
        state = np.zeros((6, n, 3))
        state[SCALE, :, 0] = 1.0
        return state

    def new_results(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Buffers for the step results of n agents: values (2, n) float64 and flags (3, n) bool."""
        return np.zeros((2, n)), np.zeros((3, n), dtype=bool)

    def reset_agent(self, state: np.ndarray, i: int, rng: np.random.Generator) -> None:
        """Start a new episode for agent i: start, goal and the frozen desired goal."""
        start, goal = self.sampler.sample(rng)
        if self._goal_scale < 1.0:
            goal = pulled_goal(self.world, start, goal, self._goal_scale)
        start_episode(state, i, start, goal, self._consts)

    def _outputs(self, n: int, squeeze: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fresh observation arrays (users keep what a step returns), without the batch axis if ``squeeze``."""
        m = self.observation_size
        goal_shape = 3 if squeeze else (n, 3)
        return (
            np.empty(m if squeeze else (n, m), dtype=np.float32),
            np.empty(goal_shape, dtype=np.float32),
            np.empty(goal_shape, dtype=np.float32),
        )

    def observe(
        self,
        state: np.ndarray,
        indices: np.ndarray,
        out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
        squeeze: bool = False,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(observation, achieved_goal, desired_goal) of agents ``indices``, written into ``out`` (or new arrays).

        ``squeeze``: a batch of one returned without its batch axis (the single env).
        """
        out = self._outputs(state.shape[1], squeeze) if out is None else out
        frame = self._frame_buffer(out[0], state.shape[1])
        if self._compiled:
            compiled_observe(indices, state, *self._map_args, frame, out[1], out[2])
        else:
            write_goals(indices, state, self._consts, self._codes, out[1], out[2])
            self._octomap_observation(state, indices, frame)
        if self._memory is not None:
            self._memory.restart(indices, frame)
            self._memory.write(out[0], indices)
        return out

    def _frame_buffer(self, observation: np.ndarray, n: int) -> np.ndarray:
        """Where the kernels write each agent's newest frame: the observation itself, or with a
        frame stack a buffer of one frame per agent, which the stack then takes in."""
        if self._memory is None:
            return observation
        if len(self._frame) != n:
            self._frame = np.empty((n, self.frame_size), dtype=np.float32)
        return self._frame

    def _octomap_observation(self, state: np.ndarray, indices: np.ndarray, observation: np.ndarray) -> None:
        """``_observe_compiled`` on the octomap backend: agents ``indices``' frames and scales."""
        rows = observation.reshape(state.shape[1], self.frame_size)
        indices = np.asarray(indices, dtype=np.int64)
        levels = self.world.scale_levels(state[POS, indices])
        state[SCALE, indices, 0] = 2.0**levels
        probes = len(self.probes)
        if self.world.step_levels:
            rows[indices, probes] = 1.0 / state[SCALE, indices, 0]
        for level in np.unique(levels):
            at = indices[levels == level]
            if self.observation_type == "raycast":
                vectors = self.probes * float(2**level)
                rows[at, :probes] = self.world.ray_fractions(state[POS, at], vectors) * self.ray_range
            else:
                rows[at, :probes] = self.world.observe(state[POS, at], self.observation_type, int(level))

    def step(
        self,
        state: np.ndarray,
        actions: Any,
        active: np.ndarray,
        values: np.ndarray,
        flags: np.ndarray,
        squeeze: bool = False,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One step of the ``active`` agents; the others get zero results and keep their observation rows.

        Writes ``values`` (reward, distance) and ``flags`` (terminated, success, collision)
        (see ``new_results``) and returns the new (observation, achieved_goal,
        desired_goal). ``actions`` are clipped to the action box.
        """
        n = state.shape[1]
        array = np.ascontiguousarray(actions, dtype=np.float64)
        if array.size != n * 3:
            raise ValueError(f"action must have shape {(n, 3) if n > 1 else (3,)}, got {np.shape(actions)}")
        obs = self._outputs(n, squeeze)
        frame = self._frame_buffer(obs[0], n)
        if self._compiled:
            if not compiled_step(
                active, state, array, *self._map_args, frame, obs[1], obs[2], values, flags, self._scratch
            ):
                raise ValueError("action must be finite")
        else:
            self._octomap_step(state, array, active, values, flags, obs, frame)
        if self._memory is not None:
            self._memory.push(np.flatnonzero(active), frame)
            self._memory.write(obs[0])
        return obs

    def _octomap_step(
        self,
        state: np.ndarray,
        array: np.ndarray,
        active: np.ndarray,
        values: np.ndarray,
        flags: np.ndarray,
        obs: tuple[np.ndarray, np.ndarray, np.ndarray],
        frame: np.ndarray,
    ) -> None:
        """``compiled_step`` on the octomap backend: its kernels around OctoMap's queries."""
        n = state.shape[1]
        clipped = clip_targets(active, state, array, self._consts)
        if clipped is None:
            raise ValueError("action must be finite")
        acts, targets = clipped
        moving = np.flatnonzero(active)
        collided = np.zeros(n, dtype=bool)
        collided[moving] = self.world.collides(state[POS, moving], targets[moving])
        hit = np.flatnonzero(collided)
        if self._collision_code != STAY and hit.size:
            targets[hit], acts[hit] = blocked_moves(
                state[POS, hit],
                targets[hit],
                self._collision_code,
                self.max_step_size * state[SCALE, hit, 0],
                self.world.collides,
            )
        finish_moves(active, collided, acts, targets, state, self._consts, self._codes, obs[1], obs[2], values, flags)
        self._octomap_observation(state, moving, frame)

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any = None) -> np.ndarray:
        """Reward for reaching ``achieved_goal`` when ``desired_goal`` was wanted; works on batches."""
        achieved, desired = np.broadcast_arrays(
            np.asarray(achieved_goal, dtype=np.float64), np.asarray(desired_goal, dtype=np.float64)
        )
        out = rewards(
            np.ascontiguousarray(achieved.reshape(-1, 3)),
            np.ascontiguousarray(desired.reshape(-1, 3)),
            self._consts,
            self._codes,
        )
        return out[0] if achieved.ndim == 1 else out.reshape(achieved.shape[:-1])
