"""The thesis's training protocol (docs/environments.md, Agent and training protocol), one epoch at a time.

An epoch is ``n_cycles`` cycles (or as many as make ``epoch_updates`` gradient steps:
octosweep.config.cycles_per_epoch); a cycle collects ``rollouts_per_cycle`` episodes of T steps
(``rollout_share`` of them) with exploration (from a fresh reset, all stepped as one batch), stores them in the HER
replay buffer, runs ``n_batches`` gradient steps and Polyak-averages the targets once. At the
end of an epoch ``n_test_rollouts`` deterministic episodes give the test success rate
(averaged over ranks). With a goal curriculum (``curriculum.goal_scale``) the training
goals are pulled toward their start, and as many episodes more at that scale decide whether
the next epoch's goals lie farther out. A run is a loop of epochs that can stop after any
cycle of them (checkpoint: :meth:`Trainer.state_dict`, the replay buffer and the generators'
states included) and continue later from exactly that state.

The parts, each a module of its own: the rollouts (octosweep/rollout.py: :func:`run_rollout`,
the recorders, exploration), the agent (octosweep/agents.py), the replay buffer
(octosweep/replay.py), the agent's and normaliser's checkpoint state
(octosweep/training_state.py). :class:`Trainer` builds them and runs the protocol.
"""

from __future__ import annotations

import random
import time
from dataclasses import dataclass, field
from typing import Any, Callable, cast

import gymnasium as gym
import numpy as np
import torch as th
from omegaconf import DictConfig, OmegaConf

from octosweep.agents import HerAgent, UpdateStats, make_agent
from octosweep.config import Config, cycles_per_epoch
from octosweep.distributed import Comm, LocalComm
from octosweep.environment import SB3VectorEnv, make_vector_env
from octosweep.normalizer import ObsGoalNormalizer
from octosweep.replay import NStepHerReplayBuffer
from octosweep.rollout import Exploration, ReplayRecorder, RolloutResult, StepRecorder, run_rollout
from octosweep.run_files import EpochRecord
from octosweep.rundir import RunDir
from octosweep.seeding import (
    CURRICULUM_STREAM,
    SEED_STREAM,
    TEST_STREAM,
    generator_states,
    restore_generators,
    stream_seed,
)
from octosweep.training_state import agent_state, load_agent_state, load_normalizer_state, normalizer_state

# Re-exported: octosweep.evaluate, the app and tests step their rollouts through these names.
__all__ = ["EpochTally", "ReplayRecorder", "RolloutResult", "StepRecorder", "Trainer", "run_rollout"]


@dataclass
class EpochTally:
    """What the epoch in progress measured so far on this rank, which its progress row
    averages: the training episodes' successes and the gradient steps' stats."""

    train_successes: list[float] = field(default_factory=list)
    stats: list[UpdateStats] = field(default_factory=list)

    def record(
        self,
        comm: Comm,
        test: RolloutResult,
        *,
        epoch: int,
        env_steps: int,
        updates: int,
        wall_s: float,
        cpu_s: float,
        goal_scale: float = 1.0,
        curriculum_test: RolloutResult | None = None,
    ) -> EpochRecord:
        """The finished epoch's progress row, with its ``test`` rollouts (and, where it
        trained at a goal_scale below 1, its ``curriculum_test``); every rank calls this
        together (success rates are averaged, env steps and CPU seconds summed)."""
        stats = self.stats
        return EpochRecord(
            epoch=epoch,
            env_steps=int(comm.allreduce_sum(np.array([env_steps]))[0]),
            updates=updates,
            train_success=comm.mean(_mean(self.train_successes)),
            test_success=comm.mean(_mean(test.successes)),
            test_mean_return=comm.mean(_mean(test.returns)),
            actor_loss=_mean([s.actor_loss for s in stats if not np.isnan(s.actor_loss)]),
            critic_loss=_mean([s.critic_loss for s in stats]),
            mean_q=_mean([s.mean_q for s in stats]),
            wall_s=round(wall_s, 3),
            cpu_s=round(float(comm.allreduce_sum(np.array([cpu_s]))[0]), 3),
            goal_scale=goal_scale,
            curriculum_success=None if curriculum_test is None else comm.mean(_mean(curriculum_test.successes)),
        )

    def state_dict(self) -> dict[str, Any]:
        return {"train_successes": list(self.train_successes), "stats": [vars(s) for s in self.stats]}

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> EpochTally:
        return cls(list(state["train_successes"]), [UpdateStats(**s) for s in state["stats"]])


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
        self.n_cycles = cycles_per_epoch(protocol)
        self.train_env = make_vector_env(cfg, protocol.rollouts_per_cycle)
        self.test_env = make_vector_env(cfg, protocol.n_test_rollouts)
        # Each rollout slot of the replay buffer must hold a whole training episode (SB3's HER
        # buffer cannot sample one whose start it has overwritten); checked after the envs,
        # whose map errors come first.
        slot = cfg.agent.buffer_size // protocol.rollouts_per_cycle
        if slot <= self.rollout_steps:
            raise ValueError(
                f"agent.buffer_size must exceed protocol.rollouts_per_cycle ({protocol.rollouts_per_cycle}) x "
                f"{self.rollout_steps} training steps an episode = {protocol.rollouts_per_cycle * self.rollout_steps}, "
                f"got {cfg.agent.buffer_size}"
            )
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
        self.exploration = Exploration(agent.noise_eps, agent.random_eps, np.random.default_rng(seed))
        self.curriculum = cfg.curriculum if cfg.curriculum.goal_scale is not None else None
        # The training goals' scale (the env's goal_scale): the curriculum's, else the task's own.
        task = self.train_env.octree.task
        self.goal_scale = task.goal_scale if self.curriculum is None else float(self.curriculum.goal_scale)
        self.epoch = 0
        self.cycle = 0  # of the epoch in progress, done
        self.tally = EpochTally()  # what the epoch in progress's progress row will average
        self.env_steps = 0
        self.records: list[EpochRecord] = []
        self.wall_s = 0.0
        self.cpu_s = 0.0  # this rank's CPU seconds: what a run costs whatever else shares the machine

    # --- rollouts (octosweep.rollout) -----------------------------------------------------

    def explore(self, actions: np.ndarray) -> np.ndarray:
        """``actions`` with training's exploration (:class:`Exploration`)."""
        return self.exploration(actions)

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
        result = run_rollout(
            self.agent, env, self.rollout_steps, reset_seed, explore=self.exploration, recorder=recorder
        )
        self.env_steps += recorder.stored
        # Rollouts shorter than T cut first episodes that had not ended: they failed so far.
        result.successes += [0.0] * (env.num_envs - len(result.successes))
        return result

    @property
    def replay_buffer(self) -> NStepHerReplayBuffer:
        assert self.agent.replay_buffer is not None  # SB3 makes it in the agent's setup
        return cast(NStepHerReplayBuffer, self.agent.replay_buffer)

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
            self.tally = EpochTally()
        protocol = self.cfg.protocol
        scale = self.goal_scale
        if self.curriculum is not None:
            self.train_env.octree.task.goal_scale = scale
        curriculum_test = None
        try:
            while self.cycle < self.n_cycles:
                result = self.rollout(self.train_env, stream_seed(self.seed, self.epoch, self.cycle), train=True)
                self.tally.train_successes += result.successes
                self.normalizer.sync(self.comm)
                self.tally.stats += self.agent.train_batches(protocol.n_batches, protocol.batch_size)
                self.agent.end_cycle()
                self._check_identical()
                self.cycle += 1
                if self.cycle < self.n_cycles and stop is not None and stop():
                    return None
            test = self.rollout(self.test_env, stream_seed(self.seed, self.epoch, TEST_STREAM), train=False)
            if self.curriculum is not None and scale < 1.0:
                curriculum_test = self._curriculum_test(scale)
        finally:
            self.wall_s += time.perf_counter() - start
            self.cpu_s += time.process_time() - cpu_start
        self.epoch += 1
        self.cycle = 0
        record = self.tally.record(
            self.comm,
            test,
            epoch=self.epoch,
            env_steps=self.env_steps,
            updates=self.updates,
            wall_s=self.wall_s,
            cpu_s=self.cpu_s,
            goal_scale=scale,
            curriculum_test=curriculum_test,
        )
        success = record.curriculum_success
        if self.curriculum is not None and success is not None and success >= self.curriculum.success:
            self.goal_scale = min(1.0, scale + self.curriculum.step)
        self.records.append(record)
        return record

    def _curriculum_test(self, scale: float) -> RolloutResult:
        """The test episodes again, their goals pulled to ``scale`` (a stream of resets of its
        own), then the test env back at the task's goals."""
        task = self.test_env.octree.task
        task.goal_scale = scale
        try:
            return self.rollout(self.test_env, stream_seed(self.seed, self.epoch, CURRICULUM_STREAM), train=False)
        finally:
            task.goal_scale = 1.0

    def _seed_epoch(self) -> None:
        """Every generator the epoch draws from (exploration, replay sampling, torch) starts
        from (seed, epoch): a resumed run and an uninterrupted one draw the same numbers."""
        epoch_seed = stream_seed(self.seed, self.epoch, SEED_STREAM)
        self.exploration.rng = np.random.default_rng(epoch_seed)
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

    # --- checkpoints (octosweep.training_state) -------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything this rank needs to continue from here (after ``epoch`` epochs and
        ``cycle`` cycles of the next) as the uninterrupted run would: tensors and plain
        values only, for ``torch.load(weights_only=True)``. The replay buffer is in it whole,
        as one snapshot chunk (octosweep.replay_chunks) whose tensors share the buffer's
        memory: save the state before training on. ``RunDir.save`` writes only the rows of
        it that the checkpoint before lacks."""
        return {
            "epoch": self.epoch,
            "cycle": self.cycle,
            "env_steps": self.env_steps,
            "updates": self.updates,
            "wall_s": self.wall_s,
            "cpu_s": self.cpu_s,
            "goal_scale": self.goal_scale,
            "records": [vars(r) for r in self.records],
            **agent_state(self.agent),  # parameters, torch_variables
            "normalizer": normalizer_state(self.normalizer),
            "epoch_so_far": self.tally.state_dict(),
            # At an epoch's start _seed_epoch replaces them; inside one they are its draws so far.
            "generators": generator_states(self.exploration.rng),
            "replay": self.replay_buffer.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from ``state`` (:meth:`state_dict`'s); raises ``ValueError`` or
        ``KeyError`` where it does not fit this trainer."""
        self.epoch, self.cycle = state["epoch"], state["cycle"]
        self.env_steps, self.wall_s = state["env_steps"], state["wall_s"]
        self.cpu_s = state["cpu_s"]
        self.goal_scale = state.get("goal_scale", 1.0)  # checkpoints from before the curriculum: 1
        self.updates = state["updates"]
        self.records = [EpochRecord(**r) for r in state["records"]]
        load_agent_state(self.agent, state)
        load_normalizer_state(self.normalizer, state["normalizer"])
        self.tally = EpochTally.from_state_dict(state["epoch_so_far"])
        self.exploration.rng = restore_generators(state["generators"])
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


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if len(values) else float("nan")
