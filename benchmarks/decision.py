"""A trained policy's decision against the A* reference's query, on one map, timed in one
process: the thesis's "a better solution with our current technology might be traditional
path planning algorithms" (5.4.5), measured.

    python -m benchmarks.decision --run-dir outputs/rays/WallNear/<run> task=office

flies the run's final policy (as ``octosweep.evaluate`` does zero-shot: the run's reward,
observation type, goal frame and collision mode on the target's map) for ``--episodes``
episodes of the target task, one env, seeds 0, 1, ..., and times each of its decisions
(``agent.act`` on one observation: normalising and the actor's forward pass) and each env
step (moving and sensing the next observation). The planner answers each episode's start and
goal once (``analysis.planner.VoxelPlanner``: its graph is built once per map, timed apart).
Both run on one thread, after a warm-up. Writes ``reports/bench/decision.json`` and prints
the medians, and how many decisions an episode takes, so that a query can be set against
an episode's decisions too.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import gymnasium as gym
import numpy as np
import torch as th

import envs  # noqa: F401  (registers the octree ids)
from analysis.planner import VoxelPlanner, warm_up_planner
from octosweep.agents import HerAgent
from octosweep.environment import env_kwargs
from octosweep.evaluate import check_inputs, on_target
from octosweep.run_dir_cli import run_tool
from octosweep.rundir import RunDir
from octosweep.trainer import Trainer

WARM_UP = 20  # steps before the timed ones


def _ms(start: int) -> float:
    return (time.perf_counter_ns() - start) / 1e6


def _act(agent: HerAgent, obs: dict[str, np.ndarray]) -> np.ndarray:
    """The policy's decision on one observation: a batch of one, as a robot's loop would ask."""
    return agent.act({key: value[None] for key, value in obs.items()}, deterministic=True)[0]


def _summary(values: list[float]) -> dict[str, float]:
    return {"median": float(np.median(values)), "mean": float(np.mean(values)), "max": float(np.max(values))}


def measure(run_dir: RunDir, target: list[str], episodes: int) -> dict:
    """Fly ``run_dir``'s policy on the ``target`` task for ``episodes`` episodes and plan each
    of them; the timings and what the episodes did."""
    trainer = Trainer.from_run_dir(run_dir)
    th.set_num_threads(1)  # the planner's search is one thread too
    _, cfg = on_target(trainer.cfg, target)
    env = gym.make(cfg.task.id, max_episode_steps=cfg.task.max_episode_steps, **env_kwargs(cfg))
    agent, world = trainer.agent, env.unwrapped
    check_inputs(agent, env, cfg.task.name)

    warm_up_planner()
    start = time.perf_counter_ns()
    planner = VoxelPlanner(world)
    build_ms = _ms(start)
    obs, _ = env.reset(seed=0)
    for _ in range(WARM_UP):  # warm-up: numba compiles the env's step, torch allocates
        obs, _, terminated, truncated, _ = env.step(_act(agent, obs))
        if terminated or truncated:
            obs, _ = env.reset()

    query_ms, decision_ms, step_ms, lengths, successes, planned = [], [], [], [], [], []
    for seed in range(episodes):
        obs, info = env.reset(seed=seed)
        start = time.perf_counter_ns()
        planned.append(planner.path_length(world.position, world.goal))
        query_ms.append(_ms(start))
        done, steps = False, 0
        while not done:
            start = time.perf_counter_ns()
            action = _act(agent, obs)
            decision_ms.append(_ms(start))
            start = time.perf_counter_ns()
            obs, _, terminated, truncated, info = env.step(action)
            step_ms.append(_ms(start))
            done, steps = terminated or truncated, steps + 1
        lengths.append(steps)
        successes.append(bool(info["is_success"]))
    env.close()
    trainer.close()

    decision, query = _summary(decision_ms), _summary(query_ms)
    return {
        "run_dir": str(run_dir.path),
        "target": " ".join(target),
        "machine": platform.processor() or platform.machine(),
        "torch_threads": th.get_num_threads(),
        "episodes": episodes,
        "success_rate": float(np.mean(successes)),
        "decisions_per_episode": _summary(lengths),
        "episode_decisions": lengths,
        "decisions": len(decision_ms),
        "decision_ms": decision,
        "env_step_ms": _summary(step_ms),
        "planner": {
            "grid_shape": list(planner.shape),
            "free_cells": int(planner.free.sum()),
            "build_ms": build_ms,
            "query_ms": query,
            "solvable": int(np.isfinite(planned).sum()),
        },
        # Medians: a query costs this many decisions; an episode's decisions cost this many queries.
        "query_over_decision": query["median"] / decision["median"],
        "episode_decisions_over_query": float(np.median(lengths)) * decision["median"] / query["median"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.decision", description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", required=True, help="a finished run directory (its last checkpoint is flown)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--out", default=os.path.join("reports", "bench", "decision.json"))
    parser.add_argument("target", nargs="*", default=["task=office"], metavar="task=NAME [task.KEY=VALUE ...]")
    args = parser.parse_args(argv)
    if not args.target[0].startswith("task="):
        parser.error("the target starts with task=NAME")

    def work() -> str:
        report = measure(RunDir(args.run_dir), args.target, args.episodes)
        os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(report, f, indent=2)
        decision, step = report["decision_ms"]["median"], report["env_step_ms"]["median"]
        planner, per_episode = report["planner"], report["decisions_per_episode"]["median"]
        return (
            f"{report['target']}: a decision {decision:.3f} ms (median of {report['decisions']}; env step"
            f" {step:.3f} ms), an A* query {planner['query_ms']['median']:.2f} ms (median of {args.episodes};"
            f" graph built once in {planner['build_ms']:.0f} ms): a query costs {report['query_over_decision']:.0f}"
            f" decisions, an episode ({per_episode:.0f} decisions, success {report['success_rate']:.2f})"
            f" {report['episode_decisions_over_query']:.2f} queries -> {args.out}"
        )

    return run_tool(parser.prog, work)


if __name__ == "__main__":
    sys.exit(main())
