"""The pipeline's shortcuts give what SB3's own code gives, bit for bit: replay sampling
with HER relabelling, the observation normaliser, the policy's actions and the gradient step
(sb3-contrib's TQC and CrossQ: their own train())."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import torch.nn.functional as F
from conftest import TINY
from sb3_contrib import TQC, CrossQ
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import obs_as_tensor

from octosweep.config import compose
from octosweep.distributed import LocalComm
from octosweep.n_step import NStepReturns
from octosweep.normalizer import ObsGoalNormalizer
from octosweep.trainer import Trainer

# Episodes of up to 7 steps in a buffer of 25 rows per env: it wraps mid-episode.
SHORT = [*TINY, "task=empty_randomized", "task.max_episode_steps=7", "agent.buffer_size=50"]


def filled(rollouts: int, *overrides: str) -> Trainer:
    trainer = Trainer(compose(*SHORT, *overrides), LocalComm(), seed=0)
    for i in range(rollouts):
        trainer.rollout(trainer.train_env, reset_seed=i, train=True)
    trainer.normalizer.sync(trainer.comm)
    return trainer


def assert_same_batch(a, b) -> None:
    for field in a._fields:
        x, y = getattr(a, field), getattr(b, field)
        if x is None and y is None:  # a field SB3 fills only for n-step returns
            continue
        pairs = [(x[k], y[k]) for k in x] if isinstance(x, dict) else [(x, y)]
        assert not isinstance(x, dict) or list(x) == list(y), field
        for u, v in pairs:
            assert u.dtype == v.dtype and u.shape == v.shape and th.equal(u, v), field


@pytest.mark.parametrize("replay_k", [4, 1, 0])
@pytest.mark.parametrize("rollouts, full", [(2, False), (6, True)])
def test_sample_is_sb3s_sample(replay_k: int, rollouts: int, full: bool) -> None:
    trainer = filled(rollouts, f"agent.replay_k={replay_k}")
    buffer = trainer.agent.replay_buffer
    assert buffer.full == full
    for normalizer in (trainer.normalizer, None):  # the buffer's own; raw values
        buffer.normalizer = normalizer
        for seed in range(3):
            np.random.seed(seed)
            ours = buffer.sample(32)
            ours_rng = np.random.get_state()[1].copy()
            np.random.seed(seed)
            theirs = buffer._sb3_sample(32)
            assert_same_batch(ours, theirs)
            assert np.array_equal(ours_rng, np.random.get_state()[1])  # the same draws, no more


@pytest.mark.parametrize("strategy", ["final", "episode"])
def test_goal_selection_relabels_with_the_strategys_goals(strategy: str) -> None:
    """agent.goal_selection reaches SB3's goal sampler: each relabelled goal is its episode's
    last achieved goal (final) or one of its episode's (episode), and the batch is SB3's own."""
    trainer = filled(6, f"agent.goal_selection={strategy}")
    buffer = trainer.agent.replay_buffer
    buffer.normalizer = None  # raw goals, to compare with the buffer's rows
    np.random.seed(0)
    batch = buffer.sample(64)
    np.random.seed(0)
    assert_same_batch(batch, buffer._sb3_sample(64))
    np.random.seed(0)
    sampled = np.random.choice(buffer.valid_indices(), size=64, replace=True)
    n_virtual = int(buffer.her_ratio * 64)
    rows, envs = np.divmod(sampled[:n_virtual], buffer.n_envs)  # the relabelled draws, returned last
    achieved = buffer.next_observations["achieved_goal"]
    for i, (row, e) in enumerate(zip(rows, envs, strict=True)):
        goal = batch.observations["desired_goal"][64 - n_virtual + i].numpy()
        start, length = buffer.ep_start[row, e], buffer.ep_length[row, e]
        episode = [(start + k) % buffer.buffer_size for k in range(length)]
        if strategy == "final":
            assert np.array_equal(goal, achieved[episode[-1], e])
        else:
            assert any(np.array_equal(goal, achieved[r, e]) for r in episode)
    episode_ends = {(start + length - 1) % buffer.buffer_size for start, length in
                    zip(buffer.ep_start[rows, envs], buffer.ep_length[rows, envs], strict=True)}  # fmt: skip
    assert len(episode_ends) > 1  # goals from several episodes


def test_the_buffer_normalises_its_batches_with_the_agents_normaliser() -> None:
    trainer = filled(2)
    buffer = trainer.agent.replay_buffer
    assert buffer.normalizer is trainer.normalizer  # given explicitly (replay_buffer_kwargs)
    np.random.seed(0)
    ours = buffer.sample(32)
    np.random.seed(0)
    assert_same_batch(ours, buffer.sample(32, env=trainer.normalizer))  # SB3's argument, where given
    buffer.normalizer = None
    np.random.seed(0)
    raw = buffer.sample(32)
    for key, value in raw.observations.items():
        expected = trainer.normalizer.normalize(key, value.numpy())
        assert np.array_equal(ours.observations[key].numpy(), expected), key
        assert not np.array_equal(value.numpy(), expected), key
    assert th.equal(ours.rewards, raw.rewards)


def test_n_step_returns_alone() -> None:
    """NStepReturns on a hand-made buffer of 5 rows, 2 envs: env 0 holds an episode that
    wraps (rows 3, 4, 0, 1) and one of a step (row 2); env 1 one episode of all 5 rows."""
    n, gamma = 3, 0.5
    ep_start = np.array([[3, 0], [3, 0], [2, 0], [3, 0], [3, 0]])
    ep_length = np.array([[4, 5], [4, 5], [1, 5], [4, 5], [4, 5]])
    rewards = -np.arange(10, dtype=np.float32).reshape(5, 2) / 10  # row r, env e: -(2r + e) / 10
    achieved = np.arange(10, dtype=np.float64).reshape(5, 2, 1)
    returns = NStepReturns(n, gamma)
    rows, envs = np.array([3, 0, 2, 4, 1, 3]), np.array([0, 0, 0, 0, 1, 1])
    window = returns.windows(rows, envs, ep_start, ep_length)
    # Steps: the window is cut at its episode's end (row 1 for env 0's wrapping one).
    assert window.steps.tolist() == [3, 2, 1, 3, 3, 2]
    assert window.last.tolist() == [0, 1, 2, 1, 3, 4]
    assert window.rows[0].tolist() == [3, 4, 0] and window.rows[3].tolist() == [4, 0, 1]

    goals = np.array([[7.0], [1.0]])  # the last two transitions are relabelled

    def reward(at: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return -np.abs(at - goal).sum(axis=1).astype(np.float32)

    total, discounts = returns.returns(window, envs, rewards, achieved, 4, goals, reward)
    expected = []
    for i, (row, env) in enumerate(zip(rows, envs, strict=True)):
        value = 0.0
        for k in range(int(window.steps[i])):
            r = (row + k) % 5
            step = rewards[r, env] if i < 4 else -abs(achieved[r, env, 0] - goals[i - 4, 0])
            value += gamma**k * step
        expected.append(value)
    np.testing.assert_allclose(total, expected, rtol=1e-6)
    assert total.dtype == discounts.dtype == np.float32
    assert discounts.tolist() == [gamma**s for s in window.steps]


@pytest.mark.parametrize("rollouts", [2, 6])  # 6: the buffer has wrapped, mid-episode
def test_n_step_returns_walk_each_episode(rollouts: int) -> None:
    n = 3
    trainer = filled(rollouts, f"agent.n_step={n}")
    buffer, env = trainer.agent.replay_buffer, trainer.train_env
    buffer.normalizer = None  # raw values, to compare with the buffer's
    np.random.seed(0)
    batch = buffer.sample(64)
    # The same draws again: which transitions (real ones first) and which HER goals.
    np.random.seed(0)
    sampled = np.random.choice(buffer.valid_indices(), size=64, replace=True)
    n_virtual = int(buffer.her_ratio * 64)
    n_real = 64 - n_virtual
    rows, envs = np.divmod(np.concatenate([sampled[n_virtual:], sampled[:n_virtual]]), buffer.n_envs)
    goals = buffer._sample_goals(rows[n_real:], envs[n_real:])
    seen_steps, seen_rewards = set(), set()
    for i, (row, e) in enumerate(zip(rows, envs, strict=True)):
        goal = batch.observations["desired_goal"][i].numpy()
        if i >= n_real:
            assert np.array_equal(goal, goals[i - n_real])
        episode_end = (buffer.ep_start[row, e] + buffer.ep_length[row, e] - 1) % buffer.buffer_size
        total, r = 0.0, row
        for k in range(n):  # walk the episode from the sampled row, at most n steps
            achieved = buffer.next_observations["achieved_goal"][r, e]
            reward = buffer.rewards[r, e] if i < n_real else env.env_method("compute_reward", achieved, goal, {})[0]
            seen_rewards.add(float(reward))
            total += buffer.gamma**k * reward
            if r == episode_end or k == n - 1:
                break
            r = (r + 1) % buffer.buffer_size
        seen_steps.add(k + 1)
        assert batch.rewards[i, 0].item() == pytest.approx(total, rel=1e-6)
        assert batch.discounts[i, 0].item() == pytest.approx(buffer.gamma ** (k + 1), rel=1e-6)
        assert batch.dones[i, 0].item() == buffer.dones[r, e] * (1 - buffer.timeouts[r, e])
        for key in ("observation", "achieved_goal"):
            assert np.array_equal(batch.next_observations[key][i].numpy(), buffer.next_observations[key][r, e])
    # Windows cut by an episode's end and whole ones; goals reached and not.
    assert seen_steps == {1, 2, 3} and seen_rewards == {0.0, -1.0}


def test_sampleable_transitions_follow_every_add() -> None:
    trainer = filled(2)
    buffer = trainer.agent.replay_buffer
    before = buffer.valid_indices()
    trainer.rollout(trainer.train_env, reset_seed=9, train=True)
    after = buffer.valid_indices()
    lengths = buffer.ep_length if buffer.full else buffer.ep_length[: buffer.pos]
    assert len(after) > len(before) and np.array_equal(after, np.flatnonzero(lengths > 0))


@pytest.mark.parametrize("enabled", [True, False])
def test_normaliser_is_the_formula(enabled: bool) -> None:
    rng = np.random.default_rng(0)
    norm = ObsGoalNormalizer(obs_size=5, goal_size=3, eps=0.01, clip=5.0, obs_clip=200.0, enabled=enabled)
    norm.update(
        {
            "observation": rng.normal(3, 2, (50, 5)),
            "achieved_goal": rng.normal(size=(50, 3)),
            "desired_goal": rng.normal(size=(50, 3)),
        }
    )
    norm.sync(LocalComm())
    obs = {
        "observation": (rng.normal(3, 300, (7, 5))).astype(np.float32),
        "achieved_goal": rng.normal(0, 10, (7, 3)),  # float64 is cast after the raw clip
        "desired_goal": rng.normal(0, 10, (7, 3)).astype(np.float32),
    }

    def formula(key: str, x: np.ndarray) -> np.ndarray:
        if not enabled:
            return x.astype(np.float32)
        mean, inv_std = norm._mean_inv_std["observation" if key == "observation" else "goal"]
        return np.clip((np.clip(x, -200.0, 200.0).astype(np.float32) - mean) * inv_std, -5.0, 5.0)

    normed = norm.normalize_obs(obs)
    for key in obs:
        assert normed[key].dtype == np.float32 and np.array_equal(normed[key], formula(key, obs[key])), key
    keys = ("observation", "achieved_goal", "desired_goal")
    flat = norm.normalize_flat(obs, keys)
    assert flat.dtype == np.float32 and np.array_equal(flat, np.concatenate([formula(k, obs[k]) for k in keys], 1))


@pytest.mark.parametrize("algo", ["her_ddpg", "her_td3"])
def test_actions_are_the_sb3_policys(algo: str) -> None:
    trainer = filled(1, f"agent={algo}")
    agent = trainer.agent
    agent.train_batches(3, 16)
    obs = trainer.train_env.reset()
    with th.no_grad():
        expected = agent.policy._predict(
            obs_as_tensor(trainer.normalizer.normalize_obs(obs), agent.device), deterministic=True
        ).numpy()
    assert np.array_equal(agent.act(obs, deterministic=True), expected)


def sb3_gradient_step(agent, batch) -> tuple[float, float, float]:
    """The gradient step written with SB3's modules (actor(obs), critic(obs, a), backward)."""
    agent._n_updates += 1
    with th.no_grad():
        next_actions = agent.actor_target(batch.next_observations)
        if agent.target_policy_noise > 0:
            noise = th.randn_like(next_actions) * agent.target_policy_noise
            next_actions = (next_actions + noise.clamp(-agent.target_noise_clip, agent.target_noise_clip)).clamp(-1, 1)
        next_q = th.cat(agent.critic_target(batch.next_observations, next_actions), dim=1)
        next_q = next_q.min(dim=1, keepdim=True).values
        discount = agent.gamma if batch.discounts is None else batch.discounts
        target = agent._clip_target(batch.rewards + (1 - batch.dones) * discount * next_q)
    current_q = agent.critic(batch.observations, batch.actions)
    critic_loss = sum(F.mse_loss(q, target) for q in current_q)
    agent.critic.optimizer.zero_grad()
    critic_loss.backward()
    agent.critic.optimizer.step()
    actor_loss = float("nan")
    if agent._n_updates % agent.policy_delay == 0:
        pi = agent.actor(batch.observations)
        loss = -agent.critic.q1_forward(batch.observations, pi).mean() + agent.action_l2 * pi.pow(2).mean()
        agent.actor.optimizer.zero_grad()
        loss.backward()
        agent.actor.optimizer.step()
        actor_loss = loss.item()
    return critic_loss.item(), actor_loss, current_q[0].mean().item()


@pytest.mark.parametrize("algo, n_step", [("her_ddpg", 1), ("her_td3", 1), ("her_ddpg", 3)])
def test_gradient_step_is_sb3_modules_step(algo: str, n_step: int) -> None:
    trainer = filled(2, f"agent={algo}", "agent.action_l2=1.0", f"agent.n_step={n_step}")
    ours = trainer.agent
    twin = Trainer(trainer.cfg, LocalComm(), seed=0)
    twin.load_state_dict(trainer.state_dict())
    reference = twin.agent
    for step in range(4):
        batch = ours.replay_buffer.sample(16)
        th.manual_seed(step)  # TD3's target noise
        stats = ours.gradient_step(batch)
        th.manual_seed(step)
        expected = sb3_gradient_step(reference, batch)
        np.testing.assert_array_equal([stats.critic_loss, stats.actor_loss, stats.mean_q], expected)
        for name, net in ours.networks.items():
            for a, b in zip(net.parameters(), reference.networks[name].parameters(), strict=True):
                assert th.equal(a, b), name
        for a, b in ((ours.actor, reference.actor), (ours.critic, reference.critic)):
            sa, sb = a.optimizer.state_dict()["state"], b.optimizer.state_dict()["state"]
            assert all(th.equal(sa[i][k], sb[i][k]) for i in sa for k in sa[i])


class FeatureSpaces(gym.Env):
    """An env of spaces alone, for an algorithm that is built and never stepped: a Box of
    what the networks see (GoalInputs' flat features) and the task's actions."""

    def __init__(self, size: int, action_space: gym.spaces.Box) -> None:
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self.action_space = action_space


# What a policy's constructor parameters say of its input, which the reference's MlpPolicy has its own of.
DICT_INPUT = (
    "observation_space",
    "action_space",
    "lr_schedule",
    "features_extractor_class",
    "features_extractor_kwargs",
)
# The algorithm's own settings besides gamma and the learning rate.
SETTINGS = {TQC: ("tau", "top_quantiles_to_drop_per_net"), CrossQ: ("policy_delay",)}


def contrib_reference(agent) -> TQC | CrossQ:
    """sb3-contrib's algorithm of ``agent`` (TQC or CrossQ) with its own MlpPolicy on the
    flat features ``agent``'s networks see (CrossQ.train cannot take Dict observations: it
    concatenates observations with torch.cat), with ``agent``'s settings, weights,
    optimizer states and entropy coefficient."""
    library = TQC if isinstance(agent, TQC) else CrossQ
    policy_kwargs = {k: v for k, v in agent.policy._get_constructor_parameters().items() if k not in DICT_INPUT}
    reference = library(
        "MlpPolicy",
        FeatureSpaces(agent.actor.features_extractor.features_dim, agent.action_space),
        learning_rate=agent.learning_rate,
        learning_starts=0,
        gamma=agent.gamma,
        policy_kwargs=policy_kwargs,
        device="cpu",
        **{name: getattr(agent, name) for name in SETTINGS[library]},
    )
    reference.policy.load_state_dict(agent.policy.state_dict())  # strict: the same modules, named alike
    for name in ("actor", "critic"):
        getattr(reference, name).optimizer.load_state_dict(getattr(agent, name).optimizer.state_dict())
    reference.ent_coef_optimizer.load_state_dict(agent.ent_coef_optimizer.state_dict())
    with th.no_grad():
        reference.log_ent_coef.copy_(agent.log_ent_coef)
    reference.set_logger(Logger(folder=None, output_formats=[]))  # train() records its losses there
    return reference


def assert_same_training_state(ours, reference) -> None:
    """Networks (targets and batch renormalisation statistics included), optimizers,
    entropy coefficient and update count, bit for bit."""
    for name, value in ours.policy.state_dict().items():
        assert th.equal(value, reference.policy.state_dict()[name]), name
    for name in ("actor.optimizer", "critic.optimizer", "ent_coef_optimizer"):
        a = ours.get_parameters()[name]
        b = reference.get_parameters()[name]
        assert a["param_groups"] == b["param_groups"], name
        assert all(th.equal(a["state"][i][k], b["state"][i][k]) for i in a["state"] for k in a["state"][i]), name
    assert th.equal(ours.log_ent_coef, reference.log_ent_coef)
    assert ours._n_updates == reference._n_updates


@pytest.mark.parametrize("algo, n_step", [("her_tqc", 1), ("her_tqc", 3), ("her_crossq", 1), ("her_crossq", 3)])
def test_gradient_step_is_sb3_contribs_train(algo: str, n_step: int) -> None:
    # train() lacks the action L2 and the target clipping (off here), moves TQC's targets
    # after every step (target_update=step here) and sets every optimizer's learning rate to
    # the actor's (critic_lr is the same by default).
    trainer = filled(
        2, f"agent={algo}", "agent.action_l2=0", "agent.clip_target=false", "agent.target_update=step",
        f"agent.n_step={n_step}",
    )  # fmt: skip
    ours = trainer.agent
    reference = contrib_reference(ours)
    features = ours.actor.features_extractor
    sample = ours.replay_buffer.sample
    actor_steps = 0
    for step in range(4):  # CrossQ's actor steps at the third (policy_delay 3)
        batch = sample(16)
        flat = ReplayBufferSamples(
            features(batch.observations), batch.actions, features(batch.next_observations),
            batch.dones, batch.rewards, batch.discounts,
        )  # fmt: skip
        ours.replay_buffer.sample = lambda *_, batch=batch, **__: batch  # train_batches samples it
        reference.replay_buffer.sample = lambda *_, flat=flat, **__: flat  # and so does train()
        th.manual_seed(step)  # the actor's draws
        [stats] = ours.train_batches(1, 16)
        th.manual_seed(step)
        reference.train(gradient_steps=1, batch_size=16)
        logged = dict(reference.logger.name_to_value)
        reference.logger.dump()  # clears them
        assert stats.critic_loss == logged["train/critic_loss"]
        if "train/actor_loss" in logged:
            assert stats.actor_loss == logged["train/actor_loss"]
            actor_steps += 1
        else:
            assert np.isnan(stats.actor_loss)  # CrossQ's delayed actor
        assert_same_training_state(ours, reference)
    assert actor_steps == (4 if algo == "her_tqc" else 1)
