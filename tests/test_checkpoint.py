"""Checkpoints: a trainer resumed from a saved epoch is the trainer that saved it (networks,
optimizer states, entropy coefficient, normaliser, counters), for every agent."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch as th
from conftest import TINY

from octosweep.config import compose
from octosweep.distributed import LocalComm
from octosweep.rundir import RunDir
from octosweep.trainer import Trainer


def assert_same(a: Any, b: Any, where: str = "state") -> None:
    """Equal nested dicts/lists of tensors, arrays and plain values."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for key in a:
            assert_same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, th.Tensor):
        assert th.equal(a, b), where
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert a == b, where


def optimizers(agent) -> dict[str, th.optim.Optimizer]:
    found = {"actor": agent.actor.optimizer, "critic": agent.critic.optimizer}
    if getattr(agent, "ent_coef_optimizer", None) is not None:
        found["ent_coef"] = agent.ent_coef_optimizer
    return found


@pytest.mark.parametrize("algo", ["her_ddpg", "her_td3", "her_sac"])
def test_a_resumed_trainer_is_the_saved_one(tmp_path, algo):
    cfg = compose(*TINY, f"agent={algo}")
    saved = Trainer(cfg, LocalComm(), seed=0)
    saved.run_epoch()
    run_dir = RunDir(tmp_path)
    run_dir.save(saved.records, saved.state_dict())
    resumed = Trainer(cfg, LocalComm(), seed=0)
    resumed.load_state_dict(run_dir.load_checkpoint())

    a, b = saved.agent, resumed.agent
    assert_same(a.policy.state_dict(), b.policy.state_dict(), "policy")  # actor, critics and targets
    for name, optimizer in optimizers(a).items():
        assert_same(optimizer.state_dict(), optimizers(b)[name].state_dict(), name)
    if algo == "her_sac":
        assert th.equal(a.log_ent_coef, b.log_ent_coef) and a.log_ent_coef.item() != 0.0  # trained, then restored
        # Restored in place: the entropy optimizer still steps the coefficient SAC reads.
        assert b.ent_coef_optimizer.param_groups[0]["params"][0] is b.log_ent_coef
    assert_same(a.normalizer.state_dict(), b.normalizer.state_dict(), "normalizer")
    assert (resumed.epoch, resumed.env_steps, resumed.wall_s) == (saved.epoch, saved.env_steps, saved.wall_s)
    assert resumed.updates == saved.updates == 4 and resumed.records == saved.records

    # The same gradient step from both (same batch, same noise) leaves the same networks:
    # optimizer moments, TD3's actor delay and SAC's coefficient all took part.
    th.manual_seed(1)
    np.random.seed(1)
    batch = a.replay_buffer.sample(16, env=a.normalizer)
    for agent in (a, b):
        th.manual_seed(2)
        agent.gradient_step(batch)
    assert_same(a.policy.state_dict(), b.policy.state_dict(), "policy after a step")
    saved.close()
    resumed.close()
