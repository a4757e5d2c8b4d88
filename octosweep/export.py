"""A trained policy taken out of the platform: ``python -m octosweep.export run_dir=DIR [out=DIR]``.

Writes three files into ``out`` (default ``<run dir>/export/``):

- ``policy.zip``: the policy as a plain SB3 (or sb3-contrib) model of the run's algorithm,
  which that library's own ``load`` reads (``TD3.load("policy.zip")``; octosweep must be
  importable, as its feature extractor is a class of ours). ``model.predict(obs,
  deterministic=True)`` takes the env's raw observations: the run's observation normaliser is
  inside, as fixed statistics of the feature extractor (:class:`NormalizedGoalInputs`). It
  holds no replay buffer and fresh optimizers: it is for flying, or a start for more training.
- ``policy.pt2``: the same deterministic policy as a ``torch.export`` program, for a robot's
  runtime: ``torch.export.load("policy.pt2").module()`` is a function of ``(observation,
  achieved_goal, desired_goal)``, float32 batches of any size, that returns the actions in
  [-1, 1] (the env's action space); AOTInductor compiles the same program for C++.
- ``env.json``: what to fly it in: the gymnasium id and keyword arguments the run trained on,
  its episode length, the algorithm and the inputs the networks read.

``torch.export`` rather than ONNX, because it needs nothing beyond torch; rather than TorchScript,
which torch 2.13 deprecates. SB3's ``predict`` rescales the policy's [-1, 1] to the action
space, which here is [-1, 1] too: its actions differ from ``policy.pt2``'s by that rounding.
"""

from __future__ import annotations

import argparse
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, cast

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from omegaconf import DictConfig
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy

from octosweep.agents import GoalInputs, HerAgent
from octosweep.environment import env_kwargs
from octosweep.files import atomic_write, write_json
from octosweep.normalizer import GOAL_KEYS, ObsGoalNormalizer
from octosweep.run_dir_cli import parse_settings, run_tool
from octosweep.rundir import RunDir
from octosweep.trainer import Trainer

INPUT_ORDER = ("observation", *GOAL_KEYS)  # policy.pt2's arguments


class NormalizedGoalInputs(GoalInputs):
    """:class:`GoalInputs` that normalises what it concatenates with fixed statistics: the
    run's :class:`ObsGoalNormalizer` at export time, the same float32 operations in the same
    order (``ObsGoalNormalizer.normalize_flat``), so the actions are the trained agent's.

    The statistics are constructor arguments (SB3 saves them with the policy's kwargs) and
    non-persistent buffers, so the policy's state dict is the trained one's, key for key.
    """

    mean: th.Tensor
    inv_std: th.Tensor

    def __init__(
        self,
        observation_space: spaces.Dict,
        keys: tuple[str, ...],
        mean: list[float],
        inv_std: list[float],
        clip: float,
        obs_clip: float,
        enabled: bool,
    ) -> None:
        super().__init__(observation_space, keys)
        self.clip, self.obs_clip, self.enabled = clip, obs_clip, enabled
        self.register_buffer("mean", th.tensor(mean, dtype=th.float32), persistent=False)
        self.register_buffer("inv_std", th.tensor(inv_std, dtype=th.float32), persistent=False)

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        x = super().forward(observations)
        if not self.enabled:
            return x
        x = x.clamp(-self.obs_clip, self.obs_clip)
        return ((x - self.mean) * self.inv_std).clamp(-self.clip, self.clip)


def _library_class(agent: HerAgent) -> type[OffPolicyAlgorithm]:
    """The SB3 / sb3-contrib algorithm our agent class extends (DDPG, TD3, SAC, TQC, CrossQ)."""
    for cls in type(agent).__mro__:
        if cls.__module__.startswith(("stable_baselines3.", "sb3_contrib.")) and issubclass(cls, OffPolicyAlgorithm):
            return cls
    raise TypeError(f"{type(agent).__name__} extends no stable-baselines3 algorithm")


def normalizing_kwargs(normalizer: ObsGoalNormalizer, keys: tuple[str, ...]) -> dict[str, Any]:
    """:class:`NormalizedGoalInputs`'s keyword arguments for ``normalizer``'s statistics now."""
    mean, inv_std = normalizer.flat_stats(keys)
    return dict(
        keys=keys,
        mean=mean.tolist(),
        inv_std=inv_std.tolist(),
        clip=normalizer.clip,
        obs_clip=normalizer.obs_clip,
        enabled=normalizer.enabled,
    )


def library_model(agent: HerAgent, env: gym.Env) -> OffPolicyAlgorithm:
    """A plain library model of ``agent``'s algorithm holding its trained networks, whose
    feature extractor normalises as the agent's normaliser does."""
    keys = agent.actor.features_extractor.keys
    policy_kwargs = dict(agent.policy_kwargs)
    policy_kwargs.update(
        features_extractor_class=NormalizedGoalInputs,
        features_extractor_kwargs=normalizing_kwargs(agent.normalizer, keys),
    )
    model = _library_class(agent)(
        type(agent.policy),
        env,
        policy_kwargs=policy_kwargs,
        learning_rate=agent.learning_rate,
        gamma=agent.gamma,
        batch_size=agent.batch_size,
        buffer_size=1,  # no replay travels with the policy
        learning_starts=0,
        device="cpu",
    )
    model.policy.load_state_dict(agent.policy.state_dict())
    model.policy.set_training_mode(False)
    return model


class _DeterministicPolicy(th.nn.Module):
    """The library policy's deterministic action, with the observation's keys as arguments."""

    def __init__(self, policy: BasePolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, observation: th.Tensor, achieved_goal: th.Tensor, desired_goal: th.Tensor) -> th.Tensor:
        obs = dict(observation=observation, achieved_goal=achieved_goal, desired_goal=desired_goal)
        return self.policy._predict(obs, deterministic=True)


@contextmanager
def _no_distribution_checks() -> Iterator[None]:
    # torch.distributions checks its arguments' values, a data-dependent branch that
    # torch.export cannot trace; the SAC family's deterministic action builds a Normal.
    previous = th.distributions.Distribution._validate_args
    th.distributions.Distribution.set_default_validate_args(False)
    try:
        yield
    finally:
        th.distributions.Distribution.set_default_validate_args(previous)


def exported_program(model: OffPolicyAlgorithm) -> th.export.ExportedProgram:
    """``model``'s deterministic policy as a ``torch.export`` program, any batch size."""
    space = cast(spaces.Dict, model.observation_space)
    example = {key: np.stack([space[key].sample() for _ in range(2)]) for key in INPUT_ORDER}
    inputs = tuple(th.as_tensor(example[key], dtype=th.float32) for key in INPUT_ORDER)
    batch = th.export.Dim("batch")  # an example of 2 rows: a batch of 1 would be specialised
    with _no_distribution_checks():
        return th.export.export(
            _DeterministicPolicy(model.policy).eval(), inputs, dynamic_shapes=tuple({0: batch} for _ in inputs)
        )


def export_policy(agent: HerAgent, cfg: DictConfig, out: Path) -> None:
    """Write ``agent``'s ``policy.zip``, ``policy.pt2`` and ``env.json`` (it trained on ``cfg``) into ``out``."""
    kwargs = env_kwargs(cfg)
    env = gym.make(cfg.task.id, max_episode_steps=cfg.task.max_episode_steps, **kwargs)
    try:
        model = library_model(agent, env)
    finally:
        env.close()
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "policy.zip", model.save)
    atomic_write(out / "policy.pt2", lambda f: th.export.save(exported_program(model), f))
    write_json(
        out / "env.json",
        {
            "id": cfg.task.id,
            "kwargs": kwargs,
            "max_episode_steps": int(cfg.task.max_episode_steps),
            "algorithm": type(model).__name__,
            "policy_inputs": list(agent.actor.features_extractor.keys),
        },
    )


def export(run_dir: RunDir, out: Path) -> None:
    """Export the policy of ``run_dir``'s last checkpoint into ``out``."""
    trainer = Trainer.from_run_dir(run_dir)
    try:
        export_policy(trainer.agent, trainer.cfg, out)
    finally:
        trainer.close()


def main(argv: list[str] | None = None) -> int:
    """``python -m octosweep.export run_dir=DIR [out=DIR]``."""
    parser = argparse.ArgumentParser(
        prog="python -m octosweep.export",
        description=__doc__.strip().splitlines()[0],
        epilog="arguments: run_dir=DIR (required), out=DIR (default: <run_dir>/export)",
    )
    settings = parse_settings(parser, argv, {"run_dir", "out"}.__contains__)

    def work() -> str:
        run_dir = RunDir(settings["run_dir"])
        out = Path(settings.get("out") or run_dir.path / "export")
        export(run_dir, out)
        return f"{out}: policy.zip (SB3), policy.pt2 (torch.export) and env.json of {run_dir.path}"

    return run_tool(parser.prog, work)


if __name__ == "__main__":
    sys.exit(main())
