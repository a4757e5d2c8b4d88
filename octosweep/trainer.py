"""The thesis's training protocol (docs/environments.md, Agent and training protocol), one epoch at a time.

An epoch is ``n_cycles`` cycles; a cycle collects ``rollouts_per_cycle`` episodes of T steps
(``rollout_share`` of them) with exploration (from a fresh reset, all stepped as one batch), stores them in the HER
replay buffer, runs ``n_batches`` gradient steps and Polyak-averages the targets once. At the
end of an epoch ``n_test_rollouts`` deterministic episodes give the test success rate
(averaged over ranks). A run is a loop of epochs that can stop after any cycle of them
(checkpoint: :meth:`Trainer.state_dict`, the replay buffer and the generators' states
included) and continue later from exactly that state.

Every batch of episodes, training, test or evaluation (octosweep.evaluate), is stepped by
:func:`run_rollout`; a :class:`StepRecorder` keeps what its caller needs of the steps. What
ends an episode is ``protocol.episode_end``: its first success (``terminate``) or only the T
steps (``fixed_horizon``, baselines'), for every rollout alike (``environment.env_kwargs``).
"""

from __future__ import annotations

import random
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence, cast

import gymnasium as gym
import numpy as np
import torch as th
from omegaconf import DictConfig, OmegaConf
from stable_baselines3.common.save_util import recursive_getattr

from octosweep.agents import HerAgent, UpdateStats, make_agent
from octosweep.config import Config
from octosweep.distributed import Comm, LocalComm
from octosweep.environment import SB3VectorEnv, make_vector_env
from octosweep.normalizer import ObsGoalNormalizer
from octosweep.replay import FilledHerReplayBuffer
from octosweep.rundir import EpochRecord, RunDir
from octosweep.seeding import SEED_STREAM, TEST_STREAM, generator_states, restore_generators, stream_seed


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
    agent: HerAgent,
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


class ReplayRecorder(StepRecorder):
    """Training's recorder: every transition into the replay buffer, and one normaliser
    update per rollout at its end, as baselines does per episode batch."""

    def __init__(self, trainer: Trainer) -> None:
        self.trainer = trainer
        self.seen: list[dict[str, np.ndarray]] = []

    def after_step(self, t, obs, actions, new_obs, rewards, dones, infos, first) -> None:
        self.trainer._store(obs, new_obs, actions, rewards, dones, infos, last=t == self.trainer.rollout_steps - 1)
        self.seen.append(obs)

    def end(self) -> None:
        if self.seen:
            self.trainer.normalizer.update({key: np.concatenate([o[key] for o in self.seen]) for key in self.seen[0]})


class Trainer:
    """Trains one agent on one rank; :meth:`run_epoch` is the unit of progress."""

    def __init__(self, cfg: DictConfig, comm: Comm, seed: int) -> None:
        self.cfg, self.comm, self.seed = cfg, comm, seed
        # Sparse rewards give tiny critic gradients whose squares in Adam's second moments go
        # subnormal; x86 computes on subnormal floats about 8x slower. Flushing them to zero
        # changes no learned value that matters and keeps an update at its compute cost.
        th.set_flush_denormal(True)
        self.T = int(cfg.task.max_episode_steps)
        protocol = cfg.protocol
        # At least 2 steps: a rollout of first steps alone shows nothing of what comes after
        # them (RandomDirection's T is 2).
        self.rollout_steps = min(self.T, max(2, round(protocol.rollout_share * self.T)))
        self.train_env = make_vector_env(cfg, protocol.rollouts_per_cycle)
        self.test_env = make_vector_env(cfg, protocol.n_test_rollouts)
        spaces = cast(gym.spaces.Dict, self.train_env.observation_space).spaces
        agent = cfg.agent
        self.normalizer = ObsGoalNormalizer(
            obs_size=gym.spaces.flatdim(spaces["observation"]),
            goal_size=gym.spaces.flatdim(spaces["desired_goal"]),
            eps=agent.norm_eps,
            clip=agent.norm_clip,
            obs_clip=agent.obs_clip,
            enabled=agent.normalize_obs,
        )
        self.agent: HerAgent = make_agent(cfg, self.train_env, self.normalizer, comm, seed)
        # Plain floats: read on every step, where an OmegaConf lookup would cost more than the env.
        self.noise_eps, self.random_eps = float(agent.noise_eps), float(agent.random_eps)
        self.rng = np.random.default_rng(seed)  # reseeded every epoch
        self.epoch = 0
        # The epoch in progress: cycles done, and what its progress row will average.
        self.cycle = 0
        self.train_successes: list[float] = []
        self.stats: list[UpdateStats] = []
        self.env_steps = 0
        self.records: list[EpochRecord] = []
        self.wall_s = 0.0
        self.cpu_s = 0.0  # this rank's CPU seconds: what a run costs whatever else shares the machine

    # --- rollouts -------------------------------------------------------------------------

    def explore(self, actions: np.ndarray) -> np.ndarray:
        """Gaussian noise of std noise_eps, then with probability random_eps a uniform action."""
        noisy = np.clip(actions + self.noise_eps * self.rng.standard_normal(actions.shape), -1.0, 1.0)
        uniform = self.rng.uniform(-1.0, 1.0, size=actions.shape)
        pick = self.rng.random(len(actions)) < self.random_eps
        return np.where(pick[:, None], uniform, noisy).astype(np.float32)

    def rollout(self, env: SB3VectorEnv, reset_seed: int, train: bool) -> RolloutResult:
        """T steps of every env from a reset (:func:`run_rollout`); in training,
        ``rollout_steps`` with exploration, stored in the replay buffer; in a test, until
        every env's first episode ended.

        The cycle's end cuts the episodes still open: that last transition is stored as a
        time-limit end, so HER sees only whole episodes. Under ``fixed_horizon`` every episode
        is the whole T steps, ended by the env's time limit (``TimeLimit.truncated``), and HER
        relabels with future goals from all of them.
        """
        if not train:
            # Only the first episodes count, and the next test rollout reseeds: stop there.
            return run_rollout(self.agent, env, self.T, reset_seed, first_episodes_only=True)
        recorder = ReplayRecorder(self)
        result = run_rollout(self.agent, env, self.rollout_steps, reset_seed, explore=self.explore, recorder=recorder)
        # Rollouts shorter than T cut first episodes that had not ended: they failed so far.
        result.successes += [0.0] * (env.num_envs - len(result.successes))
        return result

    def _store(self, obs, new_obs, actions, rewards, dones, infos, last: bool) -> None:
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
        self.replay_buffer.add(obs, next_obs, actions, rewards, dones, infos)
        self.env_steps += len(actions)

    # --- epochs ---------------------------------------------------------------------------

    def run_epoch(self, stop: Callable[[], bool] | None = None) -> EpochRecord | None:
        """One epoch of the protocol (the rest of it, after a resume inside it); returns (and
        remembers) its progress row.

        ``stop`` is asked after every cycle but the last (every rank together: it may be a
        collective); when it says True the epoch pauses there and this returns None, with
        ``state_dict`` holding the epoch so far.
        """
        start, cpu_start = time.perf_counter(), time.process_time()
        if self.cycle == 0:  # inside an epoch, the generators are the checkpoint's
            self._seed_epoch()
            self.train_successes, self.stats = [], []
        protocol = self.cfg.protocol
        try:
            while self.cycle < protocol.n_cycles:
                result = self.rollout(self.train_env, stream_seed(self.seed, self.epoch, self.cycle), train=True)
                self.train_successes += result.successes
                self.normalizer.sync(self.comm)
                self.stats += self.agent.train_batches(protocol.n_batches, protocol.batch_size)
                self.agent.end_cycle()
                self._check_identical()
                self.cycle += 1
                if self.cycle < protocol.n_cycles and stop is not None and stop():
                    return None
            test = self.rollout(self.test_env, stream_seed(self.seed, self.epoch, TEST_STREAM), train=False)
        finally:
            self.wall_s += time.perf_counter() - start
            self.cpu_s += time.process_time() - cpu_start
        self.epoch += 1
        self.cycle = 0
        stats = self.stats
        record = EpochRecord(
            epoch=self.epoch,
            env_steps=int(self.comm.allreduce_sum(np.array([self.env_steps]))[0]),
            updates=self.updates,
            train_success=self.comm.mean(_mean(self.train_successes)),
            test_success=self.comm.mean(_mean(test.successes)),
            test_mean_return=self.comm.mean(_mean(test.returns)),
            actor_loss=_mean([s.actor_loss for s in stats if not np.isnan(s.actor_loss)]),
            critic_loss=_mean([s.critic_loss for s in stats]),
            mean_q=_mean([s.mean_q for s in stats]),
            wall_s=round(self.wall_s, 3),
            cpu_s=round(float(self.comm.allreduce_sum(np.array([self.cpu_s]))[0]), 3),
        )
        self.records.append(record)
        return record

    def _seed_epoch(self) -> None:
        """Every generator the epoch draws from (exploration, replay sampling, torch) starts
        from (seed, epoch): a resumed run and an uninterrupted one draw the same numbers."""
        epoch_seed = stream_seed(self.seed, self.epoch, SEED_STREAM)
        self.rng = np.random.default_rng(epoch_seed)
        random.seed(epoch_seed)
        np.random.seed(epoch_seed)  # HerReplayBuffer samples from numpy's global generator
        th.manual_seed(epoch_seed)

    def _check_identical(self) -> None:
        every = self.cfg.mpi.check_every
        updates = self.updates
        n_batches = self.cfg.protocol.n_batches
        # Called once per cycle: check when this cycle's updates crossed a multiple of `every`.
        if self.comm.size > 1 and updates // every != (updates - n_batches) // every:
            for name, module in self.agent.networks.items():
                self.comm.check_identical(module, name)

    @property
    def updates(self) -> int:
        """Gradient steps so far. SB3's ``_n_updates`` holds the count (the agents' gradient
        step increments it, TD3's actor delay reads it), so a resumed run restores it there;
        this property is the trainer's one access to it."""
        return int(self.agent._n_updates)

    @updates.setter
    def updates(self, value: int) -> None:
        self.agent._n_updates = int(value)

    # --- checkpoints ----------------------------------------------------------------------

    @property
    def replay_buffer(self) -> FilledHerReplayBuffer:
        assert self.agent.replay_buffer is not None  # SB3 makes it in the agent's setup
        return cast(FilledHerReplayBuffer, self.agent.replay_buffer)

    def state_dict(self) -> dict[str, Any]:
        """Everything this rank needs to continue from here (after ``epoch`` epochs and
        ``cycle`` cycles of the next) as the uninterrupted run would: tensors and plain
        values only, for ``torch.load(weights_only=True)``. The replay buffer is in it whole,
        as one snapshot chunk (octosweep.replay) whose tensors share the buffer's memory:
        save the state before training on. ``RunDir.save`` writes only the rows of it that
        the checkpoint before lacks."""
        return {
            "epoch": self.epoch,
            "cycle": self.cycle,
            "env_steps": self.env_steps,
            "updates": self.updates,
            "wall_s": self.wall_s,
            "cpu_s": self.cpu_s,
            "records": [vars(r) for r in self.records],
            # SB3's own list: the policy (networks and targets) and every optimizer.
            "parameters": self.agent.get_parameters(),
            "torch_variables": {
                name: recursive_getattr(self.agent, name).detach() for name in _torch_variables(self.agent)
            },
            "normalizer": {name: (th.from_numpy(t), n) for name, (t, n) in self.normalizer.state_dict().items()},
            "epoch_so_far": {"train_successes": list(self.train_successes), "stats": [vars(s) for s in self.stats]},
            # At an epoch's start _seed_epoch replaces them; inside one they are its draws so far.
            "generators": generator_states(self.rng),
            "replay": self.replay_buffer.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from ``state`` (:meth:`state_dict`'s); raises ``ValueError`` or
        ``KeyError`` where it does not fit this trainer."""
        agent = self.agent
        self.epoch, self.cycle = state["epoch"], state["cycle"]
        self.env_steps, self.wall_s = state["env_steps"], state["wall_s"]
        self.cpu_s = state["cpu_s"]
        self.updates = state["updates"]
        self.records = [EpochRecord(**r) for r in state["records"]]
        agent.set_parameters(state["parameters"], exact_match=True, device=agent.device)
        with th.no_grad():  # in place: SAC's entropy optimizer holds log_ent_coef itself
            for name, value in state["torch_variables"].items():
                recursive_getattr(agent, name).copy_(value)
        self.normalizer.load_state_dict({name: (t.numpy(), n) for name, (t, n) in state["normalizer"].items()})
        so_far = state["epoch_so_far"]
        self.train_successes = list(so_far["train_successes"])
        self.stats = [UpdateStats(**s) for s in so_far["stats"]]
        self.rng = restore_generators(state["generators"])
        self.replay_buffer.load_state_dict(state["replay"])

    @classmethod
    def from_run_dir(cls, run_dir: RunDir) -> Trainer:
        """A trainer of this process alone holding the last checkpoint of ``run_dir``, with the
        run's config as ``cfg``: a finished (or killed) run's policy, for evaluation."""
        config_file = run_dir.path / "config.yaml"
        if not config_file.exists():
            raise FileNotFoundError(f"{config_file} not found: not a run directory")
        cfg = cast(DictConfig, OmegaConf.merge(OmegaConf.structured(Config), OmegaConf.load(config_file)))
        state = run_dir.load_checkpoint()
        if state is None:
            raise FileNotFoundError(f"{run_dir.checkpoint} not found: the run has no checkpoint")
        trainer = cls(cfg, LocalComm(), cfg.seed)
        trainer.load_state_dict(state)
        return trainer

    def close(self) -> None:
        self.train_env.close()
        self.test_env.close()


def _torch_variables(agent: HerAgent) -> list[str]:
    """The tensors SB3 saves beside the state dicts (SAC's ``log_ent_coef``, or its fixed
    ``ent_coef_tensor``): get_parameters leaves them out, and SB3 names them only in the
    private ``_get_torch_save_params`` that its own save and load read (pinned SB3 versions)."""
    return [name for name in agent._get_torch_save_params()[1] if recursive_getattr(agent, name) is not None]


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if len(values) else float("nan")
