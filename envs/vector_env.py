"""N episodes stepped as numpy arrays in one process: ``NavigationTask`` on a batch of N.

Seeds, sampling order, time limit and autoreset follow gymnasium's ``SyncVectorEnv``
over N ``OctreeEnv`` (wrapped in ``TimeLimit``), so the two give identical results.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from envs.navigation import NavigationTask
from envs.step import COLLISION, DISTANCE, GOAL, POS, REWARD, SCALE, SUCCESS, TERMINATED

_NONE = np.zeros(0, dtype=np.int64)  # no env index
_NONE.flags.writeable = False


class OctreeVectorEnv(VectorEnv):
    """Batched ``OctreeEnv``: ``gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")``."""

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **kwargs: Any,
    ) -> None:
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if max_episode_steps is not None and (
            not isinstance(max_episode_steps, (int, np.integer)) or max_episode_steps < 1
        ):
            raise ValueError(f"max_episode_steps must be a positive integer or None, got {max_episode_steps!r}")
        try:
            autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(f"autoreset_mode must be 'NextStep' or 'SameStep', got {autoreset_mode!r}") from None
        if autoreset_mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"autoreset_mode must be NEXT_STEP or SAME_STEP, got {autoreset_mode!r}")
        self.task = NavigationTask(**kwargs)
        self.num_envs = int(num_envs)
        self.max_episode_steps = max_episode_steps
        self.autoreset_mode = autoreset_mode
        self.metadata = {"autoreset_mode": autoreset_mode}
        self.single_observation_space = self.task.observation_space
        self.single_action_space = self.task.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.max_step_size = self.task.max_step_size
        n = self.num_envs
        self._state = self.task.new_state(n)
        self._values, self._flags = self.task.new_results(n)
        self._elapsed = np.zeros(n, dtype=np.int64)
        self._autoreset = np.zeros(n, dtype=bool)
        self._everyone = np.ones(n, dtype=bool)  # every agent active: a SAME_STEP step's mask
        self._everyone.flags.writeable = False
        self._rngs: list[np.random.Generator | None] = [None] * n

    @property
    def positions(self) -> np.ndarray:
        """(n, 3) float64 positions (a view of the state: it changes in place)."""
        return self._state[POS]

    @property
    def goals(self) -> np.ndarray:
        """(n, 3) float64 goals (a view of the state)."""
        return self._state[GOAL]

    @property
    def step_sizes(self) -> np.ndarray:
        """(n,) float64: each env's largest move along each axis from where it is, metres
        (``max_step_size`` times its scale with scale-invariant stepping; a new array)."""
        return self.max_step_size * self._state[SCALE, :, 0]

    @property
    def step_info(self) -> dict[str, np.ndarray]:
        """The last step's ``is_success``, ``collision`` and ``distance`` of every env, those
        whose episode it ended included (read-only views: the next step rewrites them)."""
        info = {
            "is_success": self._flags[SUCCESS],
            "collision": self._flags[COLLISION],
            "distance": self._values[DISTANCE],
        }
        for key, value in info.items():
            info[key] = value.view()
            info[key].flags.writeable = False
        return info

    def _reset_envs(self, indices: np.ndarray) -> None:
        for i in indices:
            rng = self._rngs[i]
            if rng is None:  # like Env.reset(seed=None) on a fresh env
                rng, _ = seeding.np_random(None)
                self._rngs[i] = rng
            self.task.reset_agent(self._state, i, rng)
        self._elapsed[indices] = 0
        self._autoreset[indices] = False

    @staticmethod
    def _as_dict(obs: tuple[np.ndarray, np.ndarray, np.ndarray]) -> dict[str, np.ndarray]:
        return dict(zip(("observation", "achieved_goal", "desired_goal"), obs, strict=True))

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        n = self.num_envs
        seeds: list[int | None]
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]  # SyncVectorEnv's convention
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed must be an int or a list of {n} seeds, got {len(seeds)}")
        mask = (
            np.ones(n, dtype=bool)
            if options is None or "reset_mask" not in options
            else np.asarray(options["reset_mask"], dtype=bool)
        )
        if mask.shape != (n,):
            raise ValueError(f"options['reset_mask'] must have shape ({n},), got {mask.shape}")
        for i, s in enumerate(seeds):
            if s is not None and mask[i]:
                self._rngs[i], _ = seeding.np_random(s)
        self._reset_envs(np.flatnonzero(mask))
        return self._as_dict(self.task.observe(self._state, np.arange(n))), {}

    def step(self, actions: Any):
        n = self.num_envs
        # NEXT_STEP: agents whose episode ended last step reset now instead of moving. Under
        # SAME_STEP every agent moves; the work that only waiting agents need is skipped
        # then (this runs on every step of every rollout).
        next_step = self.autoreset_mode == AutoresetMode.NEXT_STEP
        pending = self._autoreset.copy() if next_step else None
        active = ~pending if pending is not None else self._everyone
        values, flags = self._values, self._flags
        obs = self.task.step(self._state, actions, active, values, flags)
        # Copies where returned as they are: the result buffers are rewritten by the next step.
        rewards, terminated = values[REWARD].copy(), flags[TERMINATED].copy()
        info = {"is_success": flags[SUCCESS], "collision": flags[COLLISION], "distance": values[DISTANCE]}
        self._elapsed += active
        truncated = np.zeros(n, dtype=bool)
        if self.max_episode_steps is not None:
            truncated = active & (self._elapsed >= self.max_episode_steps)
        infos: dict[str, Any] = {}
        done = terminated | truncated
        shown = active
        ended = np.flatnonzero(done) if not next_step and done.any() else _NONE
        if len(ended):
            final_obs = np.full(n, None, dtype=object)
            for i in ended:  # copies: the rows are overwritten by the reset's observation below
                final_obs[i] = {key: value[i].copy() for key, value in self._as_dict(obs).items()}
            infos["final_obs"], infos["_final_obs"] = final_obs, done.copy()
            infos["final_info"] = {}
            for key, value in info.items():
                infos["final_info"][key] = np.where(done, value, np.zeros_like(value))
                infos["final_info"][f"_{key}"] = done.copy()
            self._reset_envs(ended)
            shown = ~done  # the reset's (empty) info replaces the step info of ended envs
        if shown is self._everyone:  # every env reports: its values as they are
            for key, value in info.items():
                infos[key], infos[f"_{key}"] = value.copy(), np.ones(n, dtype=bool)
        elif shown.any():  # SyncVectorEnv has no key at all when no env reported it
            for key, value in info.items():
                infos[key] = np.where(shown, value, np.zeros_like(value))
                infos[f"_{key}"] = shown.copy()
        waited = np.flatnonzero(pending) if pending is not None and pending.any() else _NONE
        if len(waited):
            self._reset_envs(waited)
        if next_step:
            self._autoreset = done
        # The observation of a restarted agent is its new episode's first one.
        if len(ended) or len(waited):
            self.task.observe(self._state, np.concatenate([ended, waited]), obs)
        return self._as_dict(obs), rewards, terminated, truncated, infos

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """Batched reward, as ``OctreeEnv.compute_reward``."""
        return self.task.compute_reward(achieved_goal, desired_goal, info)
