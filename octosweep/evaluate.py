"""Evaluation episodes of a trained policy, step by step, for the analysis.

Run at the end of training, or on a finished run directory:
``python -m octosweep.evaluate run_dir=outputs/... [episodes=N]``. Writes
``episodes.parquet`` (one row per step, columns in docs/CONTRACTS.md) and
``evaluation.json`` into the run directory.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
from omegaconf import DictConfig

from octosweep.environment import env_kwargs
from octosweep.rundir import RunDir, atomic_write, write_json
from octosweep.seeding import EVAL_STREAM, stream_seed


def run_episodes(agent: Any, cfg: DictConfig, n_episodes: int, seed: int) -> tuple[pd.DataFrame, float]:
    """``n_episodes`` deterministic episodes stepped together (one batched policy call per
    step); returns one row per step and the env's max step size."""
    kwargs = env_kwargs(cfg)
    envs_ = [gym.make(cfg.task.id, max_episode_steps=cfg.task.max_episode_steps, **kwargs) for _ in range(n_episodes)]
    obs = [env.reset(seed=stream_seed(seed, EVAL_STREAM, i))[0] for i, env in enumerate(envs_)]
    max_step = float(envs_[0].unwrapped.max_step_size)
    running = list(range(n_episodes))
    rows: list[dict[str, Any]] = []
    t = 0
    while running:
        batch = {key: np.stack([obs[i][key] for i in running]) for key in obs[0]}
        actions = agent.act(batch, deterministic=True)
        still = []
        for action, i in zip(actions, running):
            base = envs_[i].unwrapped
            position, goal = base.position.copy(), base.goal.copy()
            desired = obs[i]["desired_goal"]
            offset = action * max_step
            obs[i], _, terminated, truncated, info = envs_[i].step(action)
            rows.append(dict(
                episode=i, t=t,
                x=position[0], y=position[1], z=position[2],
                ax=offset[0], ay=offset[1], az=offset[2],
                goal_x=goal[0], goal_y=goal[1], goal_z=goal[2],
                dg_x=desired[0], dg_y=desired[1], dg_z=desired[2],
                collision=bool(info["collision"]), distance=float(info["distance"]),
                success=bool(info["is_success"]),
            ))
            if not (terminated or truncated):
                still.append(i)
        running = still
        t += 1
    for env in envs_:
        env.close()
    return pd.DataFrame(rows), max_step


def write_episodes(run_dir: RunDir, agent: Any, cfg: DictConfig, seed: int, n_episodes: int | None = None) -> float:
    """Evaluate, write ``episodes.parquet`` + ``evaluation.json``; return the success rate."""
    n = int(cfg.task.eval_episodes if n_episodes is None else n_episodes)
    frame, max_step = run_episodes(agent, cfg, n, seed)
    success = float(frame.groupby("episode").success.any().mean()) if n else float("nan")
    atomic_write(run_dir.path / "episodes.parquet", lambda f: frame.to_parquet(f, index=False))
    write_json(run_dir.path / "evaluation.json", {
        "task_id": cfg.task.id,
        "env_kwargs": env_kwargs(cfg),
        "max_episode_steps": int(cfg.task.max_episode_steps),
        "max_step_size": max_step,
        "n_episodes": n,
        "success_rate": success,
    })
    return success


def main(argv: list[str] | None = None) -> int:
    """``python -m octosweep.evaluate run_dir=DIR [episodes=N]``."""
    from octosweep.app import load_trained

    parser = argparse.ArgumentParser(prog="python -m octosweep.evaluate", description=__doc__.strip().splitlines()[0],
                                     epilog="arguments: run_dir=DIR (required), episodes=N (default: the task's)")
    parser.add_argument("settings", nargs="*", metavar="KEY=VALUE")
    settings = dict(s.partition("=")[::2] for s in parser.parse_args(argv).settings)
    unknown = set(settings) - {"run_dir", "episodes"}
    if unknown or "run_dir" not in settings:
        parser.error(f"unknown setting {sorted(unknown)[0]!r}" if unknown else "run_dir=DIR is required")
    try:
        run_dir = RunDir(settings["run_dir"])
        cfg, trainer = load_trained(run_dir)
        episodes = int(settings["episodes"]) if "episodes" in settings else None
        success = write_episodes(run_dir, trainer.agent, cfg, cfg.seed, episodes)
    except (ValueError, FileNotFoundError) as error:
        print(f"octosweep.evaluate: error: {error}", file=sys.stderr)
        return 2
    print(f"{run_dir.path}: success rate {success:.3f} over the episodes in {run_dir.path / 'episodes.parquet'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
