"""A trained policy taken out (octosweep.export): the library's own ``load`` and ``torch.export``
give the trained agent's actions on the env's raw observations, its normaliser inside."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import sb3_contrib
import stable_baselines3
import torch as th
from conftest import TINY, run_job

from octosweep.environment import make_vector_env
from octosweep.export import INPUT_ORDER, main
from octosweep.rundir import RunDir
from octosweep.trainer import Trainer


def observations(trainer: Trainer, n: int) -> dict[str, np.ndarray]:
    """A batch of real raw observations: ``n`` envs reset, then moved by random steps."""
    env = make_vector_env(trainer.cfg, n)
    env.seed(11)
    env.reset()
    obs, *_ = env.step(np.random.default_rng(0).uniform(-1, 1, (n, 3)).astype(np.float32))
    env.close()
    return obs


@pytest.mark.parametrize(
    "overrides",
    [
        ("agent=her_ddpg", "goal_frame=relative"),  # the networks read two of the three keys
        ("agent=her_sac",),
        ("agent=her_tqc",),
        ("agent=her_crossq",),  # our dict-input policy on sb3-contrib's classes, batch renorm in eval
    ],
)
def test_exported_policy_acts_as_the_trained_agent(tmp_path, capsys, overrides):
    run, out = tmp_path / "run", tmp_path / "exported"
    run_job(run, *TINY, "task=empty_randomized", "epochs=1", "evaluate=false", *overrides)
    assert main([f"run_dir={run}", f"out={out}"]) == 0
    assert str(out) in capsys.readouterr().out

    trainer = Trainer.from_run_dir(RunDir(run))
    obs = observations(trainer, 32)
    expected = trainer.agent.act(obs, deterministic=True)
    mean, _ = trainer.agent.normalizer.flat_stats(trainer.agent.actor.features_extractor.keys)
    trainer.close()
    assert np.any(mean != 0.0)  # a normaliser that matters: dropping it would change the actions

    spec = json.loads((out / "env.json").read_text())
    library = stable_baselines3 if hasattr(stable_baselines3, spec["algorithm"]) else sb3_contrib
    model = getattr(library, spec["algorithm"]).load(out / "policy.zip", device="cpu")
    actions, _ = model.predict(obs, deterministic=True)
    # predict maps the policy's [-1, 1] to the action space's bounds, [-1, 1] here, with rounding.
    np.testing.assert_array_equal(actions, model.policy.unscale_action(expected))

    policy = th.export.load(out / "policy.pt2").module()
    with th.no_grad():
        exported = policy(*(th.as_tensor(obs[key]) for key in INPUT_ORDER)).numpy()
    np.testing.assert_array_equal(exported, expected)

    # env.json makes the env the policy trained in, with the gymnasium API alone.
    env = gym.make(spec["id"], max_episode_steps=spec["max_episode_steps"], **spec["kwargs"])
    assert env.observation_space == model.observation_space
    env.close()


def test_export_of_no_run_is_one_line_error(tmp_path, capsys):
    assert main([f"run_dir={tmp_path / 'none'}"]) == 2
    err = capsys.readouterr().err
    assert "not a run directory" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit) as exit_:
        main(["run=x"])
    assert exit_.value.code == 2 and "unknown setting 'run'" in capsys.readouterr().err
