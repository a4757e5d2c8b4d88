"""Batches of episodes, stepped: training's, the tests' and evaluation's alike.

Every batch of episodes, training, test or evaluation (octosweep.evaluate), is stepped by
:func:`run_rollout`; a :class:`StepRecorder` keeps what its caller needs of the steps
(training's, :class:`ReplayRecorder`, stores them in the replay buffer), and an
:class:`Exploration` perturbs training's actions. What ends an episode is
``protocol.episode_end``: its first success (``terminate``) or only the T steps
(``fixed_horizon``, baselines'), for every rollout alike (``environment.env_kwargs``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, Sequence, cast

import numpy as np

from octosweep.environment import SB3VectorEnv
from octosweep.normalizer import ObsGoalNormalizer
from octosweep.replay import NStepHerReplayBuffer


class Policy(Protocol):
    """What :func:`run_rollout` asks for actions (a HER agent, or a scripted stand-in)."""

    def act(self, obs: dict[str, np.ndarray], deterministic: bool) -> np.ndarray: ...


@dataclass
class RolloutResult:
    """What the episodes that ended inside a batch of rollouts did."""

    successes: list[float] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)


class StepRecorder:
    """What a caller of :func:`run_rollout` keeps of its steps; this base keeps nothing."""

    def before_step(self, t: int, obs: dict[str, np.ndarray], actions: np.ndarray) -> None:
        """Step ``t`` is about to apply ``actions``, chosen from ``obs``."""

    def after_step(
        self,
        t: int,
        obs: dict[str, np.ndarray],
        actions: np.ndarray,
        new_obs: dict[str, np.ndarray],
        rewards: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
        first: np.ndarray,
    ) -> None:
        """Step ``t`` is done (SB3 VecEnv results); ``first`` marks the envs whose first
        episode it belongs to."""

    def end(self) -> None:
        """The rollout's last step is done."""


def run_rollout(
    agent: Policy,
    env: SB3VectorEnv,
    steps: int,
    seeds: int | Sequence[int],
    explore: Callable[[np.ndarray], np.ndarray] | None = None,
    recorder: StepRecorder | None = None,
    first_episodes_only: bool = False,
) -> RolloutResult:
    """``steps`` steps of every env from a reset, with the agent's deterministic actions
    unless ``explore`` perturbs them; ``recorder`` sees every step.

    seeds: an int seeds env i with ``seeds + i`` (SB3's ``VecEnv.seed``), a sequence gives
    each env its own. An env whose episode ends early starts another, which the rollout's end
    cuts; only the first episode per env counts towards the result (as in baselines), with the
    ``is_success`` of the step that ended it (under ``fixed_horizon`` the T-th, the last), and
    with ``first_episodes_only`` the rollout stops once every env's first episode ended.
    """
    if isinstance(seeds, (int, np.integer)):
        env.seed(int(seeds))
        obs = env.reset()
    else:  # SB3's VecEnv.seed knows only seed + i; gymnasium's vector reset takes a seed per env
        obs, _ = env.vector.reset(seed=[int(s) for s in seeds])  # type: ignore[arg-type]  # a list: one per env
    result = RolloutResult()
    first_done = np.zeros(env.num_envs, dtype=bool)
    returns = np.zeros(env.num_envs)
    for t in range(steps):
        actions = agent.act(obs, deterministic=explore is None)
        if explore is not None:
            actions = explore(actions)
        if recorder is not None:
            recorder.before_step(t, obs, actions)
        step = env.step(actions)
        new_obs, rewards, dones, infos = cast(dict[str, np.ndarray], step[0]), step[1], step[2], step[3]
        first = ~first_done
        returns += np.where(first_done, 0.0, rewards)
        for i in np.flatnonzero(dones & first):
            result.successes.append(float(infos[i].get("is_success", False)))
            result.returns.append(float(returns[i]))
        first_done |= dones
        if recorder is not None:
            recorder.after_step(t, obs, actions, new_obs, rewards, dones, infos, first)
        obs = new_obs
        if first_episodes_only and first_done.all():
            break
    if recorder is not None:
        recorder.end()
    return result


class Exploration:
    """Training's exploration, as OpenAI baselines' HER explores: Gaussian noise of std
    ``noise_eps`` on the policy's actions, then with probability ``random_eps`` a uniformly
    random action instead. ``rng`` is its generator (the trainer reseeds and checkpoints it)."""

    def __init__(self, noise_eps: float, random_eps: float, rng: np.random.Generator) -> None:
        # Plain floats: read on every step, where an OmegaConf lookup would cost more than the env.
        self.noise_eps, self.random_eps = float(noise_eps), float(random_eps)
        self.rng = rng

    def __call__(self, actions: np.ndarray) -> np.ndarray:
        noisy = np.clip(actions + self.noise_eps * self.rng.standard_normal(actions.shape), -1.0, 1.0)
        uniform = self.rng.uniform(-1.0, 1.0, size=actions.shape)
        pick = self.rng.random(len(actions)) < self.random_eps
        return np.where(pick[:, None], uniform, noisy).astype(np.float32)


class ReplayTarget(Protocol):
    """Where a training rollout's steps go (a :class:`octosweep.trainer.Trainer` is one): the
    replay buffer that stores them, the normaliser that learns from their observations, and
    the rollout's length, whose last step ends the cycle."""

    @property
    def replay_buffer(self) -> NStepHerReplayBuffer: ...

    @property
    def normalizer(self) -> ObsGoalNormalizer: ...

    @property
    def rollout_steps(self) -> int: ...


class ReplayRecorder(StepRecorder):
    """Training's recorder: every transition into the replay buffer (:func:`store_transitions`),
    and one normaliser update per rollout at its end, as baselines does per episode batch.
    ``stored`` counts the transitions (env steps) it stored."""

    def __init__(self, target: ReplayTarget) -> None:
        self.buffer, self.normalizer = target.replay_buffer, target.normalizer
        self.last_step = target.rollout_steps - 1
        self.seen: list[dict[str, np.ndarray]] = []
        self.stored = 0

    def after_step(self, t, obs, actions, new_obs, rewards, dones, infos, first) -> None:
        store_transitions(self.buffer, obs, new_obs, actions, rewards, dones, infos, last=t == self.last_step)
        self.stored += len(actions)
        self.seen.append(obs)

    def end(self) -> None:
        if self.seen:
            self.normalizer.update({key: np.concatenate([o[key] for o in self.seen]) for key in self.seen[0]})


def store_transitions(
    buffer: NStepHerReplayBuffer,
    obs: dict[str, np.ndarray],
    new_obs: dict[str, np.ndarray],
    actions: np.ndarray,
    rewards: np.ndarray,
    dones: np.ndarray,
    infos: list[dict[str, Any]],
    last: bool,
) -> None:
    """One step of every env into ``buffer`` (SB3 VecEnv results): a transition that ends an
    episode ends in its final observation, not the reset one; with ``last`` (the cycle's end)
    every episode still open is closed as a time-limit end, so HER sees only whole episodes."""
    next_obs = new_obs
    if dones.any():  # the transition ends in the final observation, not the reset one
        next_obs = {key: value.copy() for key, value in new_obs.items()}
        for i in np.flatnonzero(dones):
            for key, value in infos[i]["terminal_observation"].items():
                next_obs[key][i] = value
    if last:  # the cycle ends here: close every open episode as a time-limit end
        for i in np.flatnonzero(~dones):
            infos[i]["TimeLimit.truncated"] = True
        dones = np.ones_like(dones)
    buffer.add(obs, next_obs, actions, rewards, dones, infos)
