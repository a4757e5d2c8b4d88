"""Evaluation episodes of a trained policy, step by step, for the analysis.

Run at the end of training, or on a finished run directory:
``python -m octosweep.evaluate run_dir=outputs/... [episodes=N]``. Writes
``episodes.parquet`` (one row per step, columns in docs/CONTRACTS.md) and
``evaluation.json`` into the run directory. ``task=NAME [task.KEY=VALUE ...]`` evaluates the
policy zero-shot on another task or map instead (the run's reward, observation type, goal
frame and collision mode kept), into ``<run dir>/transfer/<target>/``: the task's name, and
after a comma the ``task.kwargs`` it was given (``Building,map.seed=7``), which change the
map or its starts and goals.

The episodes are stepped as one batch by the trainer's own rollout (``run_rollout``), each
env with its own evaluation seed, and end as the run's training episodes did
(``protocol.episode_end``: at the first success, or after T steps); :class:`EpisodeRecorder`
keeps every env's steps until its first episode ends. An episode's success is its last
step's ``success`` (:func:`episode_success`).
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np
import pandas as pd
from gymnasium import spaces
from hydra.errors import HydraException
from omegaconf import DictConfig

from octosweep.config import compose, run_dir_name
from octosweep.environment import SB3VectorEnv, env_kwargs, make_vector_env
from octosweep.files import atomic_write, write_json
from octosweep.run_dir_cli import parse_settings, run_tool
from octosweep.run_files import EPISODE_COLUMNS
from octosweep.rundir import RunDir
from octosweep.seeding import EVAL_STREAM, stream_seed
from octosweep.trainer import StepRecorder, Trainer, run_rollout

log = logging.getLogger(__name__)


class EpisodeRecorder(StepRecorder):
    """The rows of episodes.parquet: each env's steps until its first episode ends."""

    def __init__(self, env: SB3VectorEnv) -> None:
        self.base = env.octree  # positions, goals, step sizes and step_info of every env
        self.max_step = env.max_step_size
        self.steps: list[dict[str, np.ndarray]] = []
        self._before: dict[str, np.ndarray] = {}

    def before_step(self, t, obs, actions) -> None:
        # Copies: positions and goals are views of the state that the step moves.
        self._before = dict(
            position=self.base.positions.copy(),
            goal=self.base.goals.copy(),
            desired=obs["desired_goal"],
            offset=actions * self.base.step_sizes[:, None].astype(actions.dtype),  # in the actions' dtype
        )

    def after_step(self, t, obs, actions, new_obs, rewards, dones, infos, first) -> None:
        # SB3's infos carry only an episode's end; the env's step_info has every env's step.
        i = np.flatnonzero(first)
        before, info = self._before, self.base.step_info
        position, goal, desired, offset = (before[key][i] for key in ("position", "goal", "desired", "offset"))
        self.steps.append(
            dict(
                episode=i,
                t=np.full(len(i), t),
                x=position[:, 0],
                y=position[:, 1],
                z=position[:, 2],
                ax=offset[:, 0],
                ay=offset[:, 1],
                az=offset[:, 2],
                goal_x=goal[:, 0],
                goal_y=goal[:, 1],
                goal_z=goal[:, 2],
                dg_x=desired[:, 0],
                dg_y=desired[:, 1],
                dg_z=desired[:, 2],
                collision=info["collision"][i],
                distance=info["distance"][i].astype(float),
                success=info["is_success"][i],
            )
        )

    def frame(self) -> pd.DataFrame:
        """One row per step, by step and then episode."""
        data = {key: np.concatenate([step[key] for step in self.steps]) for key in self.steps[0]}
        return pd.DataFrame(data, columns=list(EPISODE_COLUMNS))


def run_episodes(
    agent: Any, cfg: DictConfig, n_episodes: int, seed: int, zero_shot: bool = False
) -> tuple[pd.DataFrame, float]:
    """``n_episodes`` deterministic episodes stepped together (one batched policy call per
    step), episode i reset with the seed ``stream_seed(seed, EVAL_STREAM, i)``; returns one
    row per step and the env's max step size. ``zero_shot``: ``cfg``'s task is not the one
    ``agent`` trained on, so its observations' shapes are checked first."""
    env = make_vector_env(cfg, n_episodes)
    try:
        if zero_shot:
            check_inputs(agent, env, cfg.task.name)
        recorder = EpisodeRecorder(env)
        seeds = [stream_seed(seed, EVAL_STREAM, i) for i in range(n_episodes)]
        run_rollout(agent, env, int(cfg.task.max_episode_steps), seeds, recorder=recorder, first_episodes_only=True)
        return recorder.frame(), recorder.max_step
    finally:
        env.close()


def episode_success(frame: pd.DataFrame) -> pd.Series:
    """Per episode, the ``success`` of its last step: baselines' count under ``fixed_horizon``
    (an episode that reached the goal and left it failed); under ``terminate`` an episode ends
    at its first success, so this is whether it ever succeeded."""
    return frame.sort_values("t", kind="stable").groupby("episode").success.last()


def write_episodes(
    directory: Path, agent: Any, cfg: DictConfig, seed: int, n_episodes: int | None = None, zero_shot: bool = False
) -> float:
    """Evaluate, write ``episodes.parquet`` + ``evaluation.json`` into ``directory``; return the
    success rate (``zero_shot``: as ``run_episodes``)."""
    n = int(cfg.task.eval_episodes if n_episodes is None else n_episodes)
    frame, max_step = run_episodes(agent, cfg, n, seed, zero_shot)
    success = float(episode_success(frame).mean()) if n else float("nan")
    atomic_write(directory / "episodes.parquet", lambda f: frame.to_parquet(f, index=False))
    write_json(
        directory / "evaluation.json",
        {
            "task_id": cfg.task.id,
            "env_kwargs": env_kwargs(cfg),
            "max_episode_steps": int(cfg.task.max_episode_steps),
            "max_step_size": max_step,
            "n_episodes": n,
            "success_rate": success,
        },
    )
    return success


def target_task(overrides: list[str]) -> DictConfig:
    """The task config that ``task=NAME [task.KEY=VALUE ...]`` composes to."""
    try:
        return compose(*overrides).task
    except HydraException as error:
        raise ValueError(f"bad target {' '.join(overrides)!r}: {str(error).splitlines()[0]}") from None


def check_inputs(agent: Any, env: SB3VectorEnv | gym.Env, task_name: str) -> None:
    """A ValueError unless ``env`` (of task ``task_name``) gives observations of the shapes
    ``agent`` trained on (a task's observation has more layers where its map is larger:
    Office's 130 values, a room's 26), before any episode runs."""
    theirs, ours = cast(spaces.Dict, env.observation_space), cast(spaces.Dict, agent.observation_space)
    for key in ours.spaces:
        if theirs[key].shape != ours[key].shape:
            raise ValueError(
                f"task {task_name} gives {key} of shape {theirs[key].shape}, the policy reads {ours[key].shape}"
            )


def on_target(cfg: DictConfig, overrides: list[str]) -> tuple[str, DictConfig]:
    """A run's config flown on another task (``task=NAME [task.KEY=VALUE ...]``): its folder
    name in ``transfer/`` and the config with the target's task, the run's reward,
    observation type, goal frame and collision mode kept."""
    target = cfg.copy()
    target.task = target_task(overrides)
    return target_name(target.task.name, overrides), target


def transfer_targets(cfg: DictConfig) -> list[tuple[str, DictConfig]]:
    """The run's ``transfer`` targets, each as its folder in ``transfer/`` and the run's
    config with the target's task; a ValueError for one that is not ``task=NAME
    [task.KEY=VALUE ...]`` or does not compose."""
    targets = []
    for text in cfg.transfer:
        overrides = shlex.split(text)
        if (
            not overrides
            or not overrides[0].startswith("task=")
            or not all(_is_task_key(o.partition("=")[0]) for o in overrides)
        ):
            raise ValueError(f"transfer: a target is 'task=NAME [task.KEY=VALUE ...]', got {text!r}")
        targets.append(on_target(cfg, overrides))
    return targets


def check_transfers(agent: Any, cfg: DictConfig) -> None:
    """A ValueError, before training, for a ``transfer`` target whose observations the agent
    cannot read."""
    for _, target in transfer_targets(cfg):
        env = make_vector_env(target, 1)
        try:
            check_inputs(agent, env, target.task.name)
        finally:
            env.close()


def write_transfers(run_dir: Path, agent: Any, cfg: DictConfig) -> None:
    """The zero-shot evaluations of ``cfg.transfer`` that ``run_dir/transfer/`` lacks, as
    :func:`main` writes them (the run's seed, ``transfer_episodes`` or the target's own)."""
    for name, target in transfer_targets(cfg):
        out = run_dir / "transfer" / name
        if (out / "evaluation.json").exists():
            continue
        success = write_episodes(out, agent, target, int(cfg.seed), cfg.transfer_episodes, zero_shot=True)
        log.info("zero-shot on %s: success rate %.3f (%s)", name, success, out)


def target_name(task_name: str, overrides: list[str]) -> str:
    """The folder of a zero-shot evaluation in ``transfer/``: the task's name and the
    ``task.kwargs`` overrides (another map, other ranges), not those of its episodes' length."""
    kwargs = [o.removeprefix("task.kwargs.") for o in overrides if o.startswith("task.kwargs.")]
    return run_dir_name(",".join([task_name, *kwargs]))


def _is_task_key(key: str) -> bool:
    return key.lstrip("+").split(".")[0] == "task"


def main(argv: list[str] | None = None) -> int:
    """``python -m octosweep.evaluate run_dir=DIR [episodes=N] [task=NAME [task.KEY=VALUE ...]]``."""
    parser = argparse.ArgumentParser(
        prog="python -m octosweep.evaluate",
        description=__doc__.strip().splitlines()[0],
        epilog="arguments: run_dir=DIR (required), episodes=N (default: the task's), task=NAME and task.KEY=VALUE"
        " (another task or map: zero-shot, into <run_dir>/transfer/<task name>/)",
    )
    settings = parse_settings(parser, argv, lambda key: _is_task_key(key) or key in ("run_dir", "episodes"))
    target = [f"{key}={value}" for key, value in settings.items() if _is_task_key(key)]
    if target and "task" not in settings:
        parser.error("task.KEY=VALUE needs task=NAME: the target task they change")

    def work() -> str:
        run_dir = RunDir(settings["run_dir"])
        trainer = Trainer.from_run_dir(run_dir)
        cfg, out = trainer.cfg, run_dir.path
        if target:
            name, cfg = on_target(cfg, target)
            out = run_dir.path / "transfer" / name
        episodes = int(settings["episodes"]) if "episodes" in settings else None
        success = write_episodes(out, trainer.agent, cfg, cfg.seed, episodes, zero_shot=bool(target))
        trainer.close()
        return f"{out}: success rate {success:.3f} over the episodes in {out / 'episodes.parquet'}"

    return run_tool(parser.prog, work)


if __name__ == "__main__":
    sys.exit(main())
