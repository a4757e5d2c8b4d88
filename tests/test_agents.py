"""What the thesis's agent adds to SB3, checked on real gradient steps and rollouts."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from conftest import TINY

from octosweep.config import compose
from octosweep.distributed import LocalComm
from octosweep.trainer import Trainer


def make_trainer(*overrides: str) -> Trainer:
    cfg = compose(*TINY, *overrides)
    return Trainer(cfg, LocalComm(), seed=0)


def filled(trainer: Trainer) -> Trainer:
    trainer.rollout(trainer.train_env, reset_seed=1, train=True)
    trainer.normalizer.sync(trainer.comm)
    return trainer


def batch(trainer: Trainer, size: int = 32):
    return trainer.agent.replay_buffer.sample(size, env=trainer.normalizer)


def test_gamma_is_one_minus_one_over_T():
    trainer = make_trainer()
    assert trainer.agent.gamma == pytest.approx(1 - 1 / 2)  # RandomDirection: T = 2


def test_critic_target_is_clipped_to_the_return_range():
    trainer = filled(make_trainer())
    agent = trainer.agent
    data = batch(trainer)
    # Rewards far above the sparse range: unclipped targets would be +10, clipped ones 0.
    data = data._replace(rewards=th.full_like(data.rewards, 10.0), dones=th.ones_like(data.dones))
    with th.no_grad():
        q = agent.critic(data.observations, data.actions)[0]
    stats = agent.gradient_step(data)
    assert stats.critic_loss == pytest.approx(q.pow(2).mean().item(), rel=1e-5)


def test_actor_loss_carries_the_action_l2_penalty():
    trainer = filled(make_trainer("agent.action_l2=3.0"))
    agent = trainer.agent
    for group in agent.critic.optimizer.param_groups:
        group["lr"] = 0.0  # keep the critic as it is, so the expected loss can be computed first
    data = batch(trainer)
    with th.no_grad():
        pi = agent.actor(data.observations)
        expected = -agent.critic.q1_forward(data.observations, pi).mean() + 3.0 * pi.pow(2).mean()
    stats = agent.gradient_step(data)
    assert stats.actor_loss == pytest.approx(expected.item(), rel=1e-5)


@pytest.mark.parametrize("algo", ["her_ddpg", "her_tqc"])
def test_targets_move_once_per_cycle_by_polyak(algo):
    trainer = filled(make_trainer(f"agent={algo}", "agent.polyak=0.9"))
    agent = trainer.agent
    before = [p.clone() for p in agent.critic_target.parameters()]
    agent.train_batches(3, 16)
    assert all(th.equal(a, b) for a, b in zip(before, agent.critic_target.parameters(), strict=True))
    agent.end_cycle()
    for old, new, main in zip(before, agent.critic_target.parameters(), agent.critic.parameters(), strict=True):
        assert th.allclose(new, 0.9 * old + 0.1 * main, atol=1e-6)


@pytest.mark.parametrize("algo", ["her_ddpg", "her_tqc"])
def test_targets_move_after_every_step_with_target_update_step(algo):
    trainer = filled(make_trainer(f"agent={algo}", "agent.polyak=0.9", "agent.target_update=step"))
    agent = trainer.agent
    before = [p.clone() for p in agent.critic_target.parameters()]
    agent.train_batches(1, 16)
    for old, new, main in zip(before, agent.critic_target.parameters(), agent.critic.parameters(), strict=True):
        assert th.allclose(new, 0.9 * old + 0.1 * main, atol=1e-6)
    after_step = [p.clone() for p in agent.critic_target.parameters()]
    agent.end_cycle()  # the steps did it: the cycle's end adds nothing
    assert all(th.equal(a, b) for a, b in zip(after_step, agent.critic_target.parameters(), strict=True))


def twins(common: tuple[str, ...], first: tuple[str, ...], second: tuple[str, ...]) -> tuple[Trainer, Trainer]:
    """Two trainers in one state (the second loaded from the first's checkpoint, after a
    rollout), of the ``common`` overrides and then each its own."""
    a = filled(make_trainer(*common, *first))
    b = make_trainer(*common, *second)
    b.load_state_dict(a.state_dict())
    return a, b


@pytest.mark.parametrize("algo", ["her_tqc", "her_crossq"])
def test_contrib_agents_clip_every_target_quantile_to_the_return_range(algo):
    # Rewards of +100 on unended transitions put every target (each TQC quantile) above 0,
    # so clipped they are all 0: the step of an unclipped agent whose targets are 0 exactly
    # (reward 0 on ended transitions), bit for bit. gamma = 1/2: the range's floor is -2.
    clipped, unclipped = twins((f"agent={algo}", "agent.policy_delay=1"), (), ("agent.clip_target=false",))
    data = batch(clipped)
    high = data._replace(rewards=th.full_like(data.rewards, 100.0), dones=th.zeros_like(data.dones))
    zero = data._replace(rewards=th.zeros_like(data.rewards), dones=th.ones_like(data.dones))
    steps = []
    for trainer, data in ((clipped, high), (unclipped, zero)):
        th.manual_seed(0)
        steps.append(trainer.agent.gradient_step(data))
    assert steps[0] == steps[1]
    unclipped_state = unclipped.agent.policy.state_dict()
    for name, value in clipped.agent.policy.state_dict().items():
        assert th.equal(value, unclipped_state[name]), name
    th.manual_seed(0)
    assert unclipped.agent.gradient_step(high).critic_loss > 100 * steps[1].critic_loss  # unclipped: far off


@pytest.mark.parametrize("algo", ["her_tqc", "her_crossq"])
def test_contrib_agents_actor_loss_carries_the_action_l2_penalty(algo):
    penalised, plain = twins(
        (f"agent={algo}", "agent.policy_delay=1"), ("agent.action_l2=3.0",), ("agent.action_l2=0",)
    )
    data = batch(penalised)
    actions = []
    actor = penalised.agent.actor
    draw = actor.action_log_prob

    def recording(obs):  # the actions the actor loss is on: those drawn for the batch's own observations
        pi, log_prob = draw(obs)
        if obs is data.observations:
            actions.append(pi.detach())
        return pi, log_prob

    actor.action_log_prob = recording
    steps = []
    for trainer in (penalised, plain):
        th.manual_seed(0)
        steps.append(trainer.agent.gradient_step(data))
    assert steps[0].critic_loss == steps[1].critic_loss  # the penalty is the actor's alone
    [pi] = actions
    assert steps[0].actor_loss == pytest.approx(steps[1].actor_loss + 3.0 * pi.pow(2).mean().item(), rel=1e-5)


def test_activation_and_raw_observations_are_settings():
    trainer = filled(make_trainer("agent.activation=tanh", "agent.normalize_obs=false"))
    assert any(isinstance(m, th.nn.Tanh) for m in trainer.agent.actor.modules())
    assert not any(isinstance(m, th.nn.ReLU) for m in trainer.agent.critic.modules())
    obs = {"observation": np.full((2, 26), 7.0), "achieved_goal": np.ones((2, 3)), "desired_goal": np.ones((2, 3))}
    raw = trainer.normalizer.normalize_obs(obs)
    assert all(np.array_equal(raw[k], obs[k]) and raw[k].dtype == np.float32 for k in obs)
    normed = filled(make_trainer()).normalizer.normalize_obs(obs)
    assert not np.array_equal(normed["observation"], obs["observation"])


def test_exploration_mixes_noise_and_uniform_actions():
    trainer = make_trainer("agent.random_eps=0.3", "agent.noise_eps=0.0")
    policy = np.full((20000, 3), 0.25, dtype=np.float32)
    explored = trainer.explore(policy)
    replaced = ~np.isclose(explored, 0.25).all(axis=1)
    assert replaced.mean() == pytest.approx(0.3, abs=0.02)
    assert explored[replaced].min() >= -1 and explored[replaced].max() <= 1
    assert abs(explored[replaced].mean()) < 0.05  # uniform on [-1, 1]

    noisy = make_trainer("agent.random_eps=0.0", "agent.noise_eps=0.2").explore(policy)
    assert (noisy - 0.25).std() == pytest.approx(0.2, abs=0.01)


def test_normalizer_statistics_follow_the_data():
    trainer = filled(make_trainer())
    obs = trainer.agent.replay_buffer.observations
    n = trainer.agent.replay_buffer.size() * trainer.train_env.num_envs
    mean, std = trainer.normalizer.stats["goal"].mean_std(eps=0.01)
    goals = np.concatenate(
        [obs[k][: trainer.agent.replay_buffer.pos].reshape(-1, 3) for k in ("achieved_goal", "desired_goal")]
    )
    assert len(goals) == 2 * n
    np.testing.assert_allclose(mean, goals.mean(axis=0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(std, np.maximum(goals.std(axis=0), 0.01), rtol=1e-4, atol=1e-6)


def test_blind_task_trains():
    # WallBlind has visual range 0: an empty observation the normaliser and networks must take.
    trainer = filled(make_trainer("task=wall_blind", "task.max_episode_steps=5"))
    assert trainer.train_env.observation_space["observation"].shape == (0,)
    agent = trainer.agent
    data = batch(trainer)

    def weights() -> list[th.Tensor]:
        return [*agent.critic.parameters(), *agent.actor.parameters()]

    before = [p.clone() for p in weights()]
    # The first step (Adam's first moves each weight against its gradient's sign) returns the
    # critic's loss before it and the actor's on the stepped critic before the actor moved.
    stepped = agent.gradient_step(data)
    assert all(not th.equal(a, b) for a, b in zip(before, weights(), strict=True))
    # The same losses on the same batch after the step, with nothing moving (the targets stay
    # until the cycle ends): both went down.
    lrs = [(group, group["lr"]) for module in (agent.critic, agent.actor) for group in module.optimizer.param_groups]
    for group, _ in lrs:
        group["lr"] = 0.0
    after = agent.gradient_step(data)
    assert after.critic_loss < stepped.critic_loss
    assert after.actor_loss < stepped.actor_loss
    for group, lr in lrs:
        group["lr"] = lr
    assert np.isfinite(trainer.run_epoch().critic_loss)


@pytest.mark.parametrize(
    "frame, sees_achieved", [("thesis", False), ("relative", False), ("absolute", True), ("start", True)]
)
def test_networks_see_the_achieved_goal_only_where_it_is_the_position(frame, sees_achieved):
    trainer = filled(make_trainer(f"goal_frame={frame}"))
    obs = {key: value[:1].copy() for key, value in trainer.train_env.reset().items()}
    moved = {key: value.copy() for key, value in obs.items()}
    moved["achieved_goal"] += 1.0
    changed = not np.allclose(trainer.agent.act(obs, True), trainer.agent.act(moved, True))
    assert changed == sees_achieved
