"""The HER agents: stable-baselines3's DDPG, TD3 and SAC and sb3-contrib's TQC and CrossQ,
with what the thesis's agent adds.

SB3 lacks four things of OpenAI baselines' HER agent (docs/environments.md, Agent and
training protocol), added here to each algorithm's gradient step, on the machinery their
subclasses share (:class:`HERMixin`):

- an L2 penalty on the actor's actions (``action_l2``, on pi / max_u, max_u = 1 here);
- the critic target clipped to ``[-1 / (1 - gamma), 0]`` (returns of -1/0 rewards; TQC's
  target quantile by quantile, each being a return);
- target networks updated by Polyak averaging once per cycle (:meth:`end_cycle`), not
  after every gradient step (``agent.target_update=step`` gives SB3's every step; CrossQ
  has no target networks);
- gradients combined across MPI ranks before every optimizer step (``comm.allreduce_grads``;
  CrossQ's batch renormalisation statistics averaged too);
- optionally (``agent.n_step`` > 1) n-step critic targets, whose rewards the replay buffer
  relabels step by step with the HER goal (octosweep.n_step) and whose next Q is discounted
  by gamma ** (steps).

Exploration (``random_eps`` uniformly random actions, Gaussian ``noise_eps``) lives in the
trainer, which owns the rollouts; the observation normaliser is the replay buffer's too (it
normalises the batches it samples).
"""

from __future__ import annotations

import weakref
from abc import abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Union, cast

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from omegaconf import DictConfig
from sb3_contrib import TQC, CrossQ
from sb3_contrib.common.torch_layers import BatchRenorm
from sb3_contrib.common.utils import quantile_huber_loss
from sb3_contrib.crossq.policies import CrossQPolicy
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.buffers import DictReplayBufferSamples
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor
from stable_baselines3.common.utils import obs_as_tensor, polyak_update

from envs.options import GoalFrame
from octosweep.config import plain
from octosweep.distributed import Comm, LocalComm
from octosweep.normalizer import ObsGoalNormalizer
from octosweep.replay import NStepHerReplayBuffer

# What the networks see, per goal frame. The thesis's agent (OpenAI baselines' HER) feeds
# its networks the observation and the desired goal only. In the thesis and relative frames
# the achieved goal is just the last action, so that stays faithful; in the absolute and start
# frames the achieved goal is the agent's position (from the map's origin, or from its start),
# which baselines' own robotics tasks carry in their observation, so there the networks see it too.
POLICY_INPUTS = {
    GoalFrame.thesis: ("observation", "desired_goal"),
    GoalFrame.relative: ("observation", "desired_goal"),
    GoalFrame.absolute: ("observation", "achieved_goal", "desired_goal"),
    GoalFrame.start: ("observation", "achieved_goal", "desired_goal"),
}


class GoalInputs(BaseFeaturesExtractor):
    """The network input: the named keys of a Dict observation, flattened and concatenated."""

    def __init__(self, observation_space: spaces.Dict, keys: tuple[str, ...]) -> None:
        sizes = [spaces.flatdim(observation_space[key]) for key in keys]
        super().__init__(observation_space, features_dim=sum(sizes))
        self.keys = keys

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        return th.cat([observations[key].flatten(1) for key in self.keys], dim=1)


@dataclass
class UpdateStats:
    """What one gradient step measured (actor_loss is NaN on TD3's skipped actor steps)."""

    critic_loss: float
    actor_loss: float
    mean_q: float


# (trained network, its target) by attribute name; an algorithm without one of the targets
# (SAC and TQC: the actor's; CrossQ: both) leaves that attribute unset.
_TARGETS = (("critic", "critic_target"), ("actor", "actor_target"))


class HERMixin:
    """The thesis's additions, mixed into an SB3 off-policy algorithm (before it in the MRO)."""

    action_l2: float = 0.0
    target_range: tuple[float, float] | None = None
    targets_every_step: bool = False
    comm: Comm = LocalComm()
    normalizer: ObsGoalNormalizer  # set by configure_her
    if TYPE_CHECKING:  # what the algorithm it is mixed into provides (DDPG, TD3, SAC, TQC or CrossQ)
        actor: Any
        actor_target: Any  # DDPG and TD3 only
        critic: Any
        critic_target: Any  # all but CrossQ
        policy: Any
        replay_buffer: Any
        device: th.device
        tau: float
        gamma: float
        _n_updates: int

    def configure_her(
        self,
        *,
        action_l2: float,
        target_range: tuple[float, float] | None,
        critic_lr: float,
        comm: Comm,
        normalizer: ObsGoalNormalizer,
        targets_every_step: bool = False,
    ) -> None:
        self.action_l2 = action_l2
        self.target_range = target_range
        self.targets_every_step = targets_every_step
        self.comm = comm
        self.normalizer = normalizer
        for group in self.critic.optimizer.param_groups:
            group["lr"] = critic_lr
        self.policy.set_training_mode(True)

    @property
    def networks(self) -> dict[str, th.nn.Module]:
        """Every module whose parameters (and buffers) must agree across ranks."""
        nets = {"actor": self.actor, "critic": self.critic}
        for _, target in _TARGETS:
            if getattr(self, target, None) is not None:
                nets[target] = getattr(self, target)
        return nets

    def act(self, obs: dict[str, np.ndarray], deterministic: bool) -> np.ndarray:
        """The policy's actions in [-1, 1] for a batch of raw observations."""
        normed = self.normalizer.normalize_obs(obs)
        with th.inference_mode():
            actions = self.policy._predict(obs_as_tensor(normed, self.device), deterministic=deterministic)
        return actions.cpu().numpy()

    def train_batches(self, n_batches: int, batch_size: int) -> list[UpdateStats]:
        """``n_batches`` gradient steps on batches sampled (with HER relabelling) from replay."""
        stats = []
        for _ in range(n_batches):
            batch = self.replay_buffer.sample(batch_size)  # normalised by the buffer's normaliser
            stats.append(self.gradient_step(batch))
            if self.targets_every_step:
                self.update_targets()
        return stats

    def end_cycle(self) -> None:
        """A cycle's gradient steps are done: move the targets, unless every step did."""
        if not self.targets_every_step:
            self.update_targets()

    def _clip_target(self, target: th.Tensor) -> th.Tensor:
        if self.target_range is None:
            return target
        return target.clamp(*self.target_range)

    def _optimize(self, module: Any, loss: th.Tensor) -> None:
        # The gradient of ``module``'s parameters alone: what zero_grad() and backward() leave
        # in their .grad, without the weight gradients of the other networks the loss went
        # through (the critic's, in the actor's loss), which nothing reads.
        params = [p for group in module.optimizer.param_groups for p in group["params"]]
        grads = th.autograd.grad(loss, params, allow_unused=True)
        for param, grad in zip(params, grads, strict=True):
            param.grad = grad
        self.comm.allreduce_grads(params)
        module.optimizer.step()

    def update_targets(self) -> None:
        """Polyak-average the target networks towards the trained ones (by tau = 1 - polyak)."""
        for trained, target in _TARGETS:
            if getattr(self, target, None) is not None:
                polyak_update(getattr(self, trained).parameters(), getattr(self, target).parameters(), self.tau)

    @abstractmethod
    def gradient_step(self, batch: DictReplayBufferSamples) -> UpdateStats:
        """One critic and actor update on ``batch`` (normalised observations)."""


# What _sequential calls for a layer: its function and the tensors it holds (by reference,
# so in-place updates of the parameters, Polyak's and load_state_dict's, are seen). Without
# gradients (inference=True): detached views of the same parameters, and the activations in
# place on the layer outputs, which nothing else holds.
_FUNCTIONS: dict[type[th.nn.Module], Any] = {th.nn.ReLU: th.relu, th.nn.Tanh: th.tanh}
_IN_PLACE: dict[type[th.nn.Module], Any] = {th.nn.ReLU: th.relu_, th.nn.Tanh: th.tanh_}
_PLANS: dict[bool, weakref.WeakKeyDictionary[th.nn.Sequential, list]] = {
    False: weakref.WeakKeyDictionary(),
    True: weakref.WeakKeyDictionary(),
}


def _layer_call(layer: th.nn.Module, inference: bool) -> tuple[Any, tuple]:
    if type(layer) is th.nn.Linear:
        params = (layer.weight, layer.bias)
        return F.linear, tuple(p.detach() for p in params) if inference else params
    functions = _IN_PLACE if inference else _FUNCTIONS
    if type(layer) in functions:
        return functions[type(layer)], ()
    return layer.forward, ()  # ELU, LeakyReLU: no parameters, so no autograd graph either


def _sequential(layers: th.nn.Sequential, x: th.Tensor, inference: bool = False) -> th.Tensor:
    """``layers(x)`` for SB3's MLPs, calling each layer's function itself: at small sizes
    ``Module.__call__``'s bookkeeping and parameter look-ups cost as much as the layer. The
    same kernels run on the same tensors (no hooks are registered on these networks).

    ``inference``: where no gradient is wanted (a policy call on every rollout step, the
    targets): on tensors that do not require gradients, so autograd records nothing without
    an ``inference_mode`` block around it, and no activation allocates. The same values, bit
    for bit."""
    plans = _PLANS[inference]
    plan = plans.get(layers)
    if plan is None:
        plan = plans[layers] = [_layer_call(layer, inference) for layer in layers]
    for function, args in plan:
        x = function(x, *args)
    return x


def _discounts(batch: DictReplayBufferSamples, gamma: float) -> th.Tensor | float:
    """What the target's next Q is discounted by: gamma, or per transition gamma ** k for the k
    steps an n-step return spans (SB3's ``discounts``, which the one-step buffer leaves None)."""
    return gamma if batch.discounts is None else batch.discounts


class _DeterministicActorStep(HERMixin):
    """DDPG and TD3: one critic (or twin critics) step, then a (possibly delayed) actor step.

    SB3's actor and critics each flatten and concatenate the observation (GoalInputs, no
    parameters) on every call; here that input is made once per batch and fed to their
    layers (``actor.mu``, ``critic.q_networks``): the same operations on the same values.
    """

    if TYPE_CHECKING:  # TD3's (DDPG is TD3 with one critic, no delay and no target noise)
        policy_delay: int
        target_policy_noise: float
        target_noise_clip: float

    def act(self, obs: dict[str, np.ndarray], deterministic: bool) -> np.ndarray:
        """The policy's actions in [-1, 1] for a batch of raw observations (always the
        deterministic policy: exploration noise is the trainer's)."""
        features = self.normalizer.normalize_flat(obs, self.actor.features_extractor.keys)
        return _sequential(self.actor.mu, th.from_numpy(features), inference=True).numpy()

    def _features(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        return self.actor.features_extractor.forward(obs)

    @staticmethod
    def _q_values(critic: Any, features: th.Tensor, actions: th.Tensor, inference: bool = False) -> list[th.Tensor]:
        inputs = th.cat([features, actions], dim=1)
        return [_sequential(q_net, inputs, inference) for q_net in critic.q_networks]

    def gradient_step(self, batch: DictReplayBufferSamples) -> UpdateStats:
        self._n_updates += 1
        obs, next_obs = self._features(batch.observations), self._features(batch.next_observations)
        with th.no_grad():
            next_actions = _sequential(self.actor_target.mu, next_obs, inference=True)
            # Target policy smoothing (TD3). SB3's DDPG is TD3 with the noise clipped to [-0, 0]:
            # adding it changes no action, so DDPG skips drawing it (and nothing else draws from
            # torch's generator in DDPG, whose epoch seed is set anyway).
            if self.target_policy_noise > 0 and self.target_noise_clip > 0:
                noise = th.randn_like(next_actions) * self.target_policy_noise
                next_actions = (next_actions + noise.clamp(-self.target_noise_clip, self.target_noise_clip)).clamp(
                    -1, 1
                )
            next_qs = self._q_values(self.critic_target, next_obs, next_actions, inference=True)
            # The min over twin critics (over one critic: that critic's value, exactly).
            next_q = next_qs[0] if len(next_qs) == 1 else th.cat(next_qs, dim=1).min(dim=1, keepdim=True).values
            target = self._clip_target(batch.rewards + (1 - batch.dones) * _discounts(batch, self.gamma) * next_q)

        current_q = self._q_values(self.critic, obs, batch.actions)
        critic_loss = th.stack([F.mse_loss(q, target) for q in current_q]).sum()
        self._optimize(self.critic, critic_loss)

        actor_loss = float("nan")
        if self._n_updates % self.policy_delay == 0:
            pi = _sequential(self.actor.mu, obs)
            q_pi = _sequential(self.critic.q_networks[0], th.cat([obs, pi], dim=1))  # critic.q1_forward
            loss = -q_pi.mean() + self.action_l2 * pi.pow(2).mean()
            self._optimize(self.actor, loss)
            actor_loss = loss.item()
        return UpdateStats(critic_loss.item(), actor_loss, current_q[0].mean().item())


class HerDDPG(_DeterministicActorStep, DDPG):
    """The thesis's agent: DDPG + HER."""


class HerTD3(_DeterministicActorStep, TD3):
    """TD3 + HER under the thesis's protocol."""


class _MaxEntropyStep(HERMixin):
    """SAC, TQC and CrossQ: a squashed Gaussian actor whose entropy coefficient is learned
    towards a target entropy (or fixed), as their library code does it."""

    if TYPE_CHECKING:  # what SAC, TQC and CrossQ provide
        log_ent_coef: th.Tensor | None  # None: a fixed coefficient, ent_coef_tensor
        ent_coef_optimizer: Any  # an optimizer of log_ent_coef, or None
        ent_coef_tensor: th.Tensor
        target_entropy: Any  # a float once set up

    def _ent_coef(self) -> th.Tensor:
        """The coefficient this gradient step uses: the learned one as it stands before this
        step moves it, or the fixed one."""
        if self.log_ent_coef is None:
            return self.ent_coef_tensor
        return th.exp(self.log_ent_coef.detach())

    def _sample_and_step_ent_coef(self, batch: DictReplayBufferSamples) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """The actor's actions and log-probabilities on the batch, and the coefficient this step
        uses, after which the learned coefficient takes its own step (SAC's and TQC's order)."""
        actions_pi, log_prob = self.actor.action_log_prob(batch.observations)
        log_prob = log_prob.reshape(-1, 1)
        ent_coef = self._ent_coef()
        self._step_ent_coef(log_prob)
        return actions_pi, log_prob, ent_coef

    def _step_ent_coef(self, log_prob: th.Tensor) -> None:
        """Step the learned coefficient on the actor's ``log_prob`` (nothing, when fixed)."""
        if self.ent_coef_optimizer is None:
            return
        assert self.log_ent_coef is not None  # the algorithms make both when the coefficient is learned
        ent_loss = -(self.log_ent_coef * (log_prob + float(self.target_entropy)).detach()).mean()
        self.ent_coef_optimizer.zero_grad()
        ent_loss.backward()
        self.comm.allreduce_grads([cast(th.nn.Parameter, self.log_ent_coef)])
        self.ent_coef_optimizer.step()


class HerSAC(_MaxEntropyStep, SAC):
    """SAC + HER under the thesis's protocol (entropy coefficient tuned automatically)."""

    def gradient_step(self, batch: DictReplayBufferSamples) -> UpdateStats:
        self._n_updates += 1
        actions_pi, log_prob, ent_coef = self._sample_and_step_ent_coef(batch)

        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(batch.next_observations)
            next_q = th.cat(self.critic_target(batch.next_observations, next_actions), dim=1)
            next_q = next_q.min(dim=1, keepdim=True).values - ent_coef * next_log_prob.reshape(-1, 1)
            target = self._clip_target(batch.rewards + (1 - batch.dones) * _discounts(batch, self.gamma) * next_q)

        current_q = self.critic(batch.observations, batch.actions)
        critic_loss = 0.5 * th.stack([F.mse_loss(q, target) for q in current_q]).sum()
        self._optimize(self.critic, critic_loss)

        q_pi = th.cat(self.critic(batch.observations, actions_pi), dim=1).min(dim=1, keepdim=True).values
        actor_loss = (ent_coef * log_prob - q_pi).mean() + self.action_l2 * actions_pi.pow(2).mean()
        self._optimize(self.actor, actor_loss)
        return UpdateStats(critic_loss.item(), actor_loss.item(), current_q[0].mean().item())


class HerTQC(_MaxEntropyStep, TQC):
    """TQC + HER under the thesis's protocol: SAC's actor, and critics of ``n_quantiles``
    quantiles each whose target, the critics' next-state quantiles pooled, drops the top
    ``top_quantiles_to_drop_per_net`` per critic against overestimation (sb3-contrib's
    ``TQC.train``, step for step)."""

    def gradient_step(self, batch: DictReplayBufferSamples) -> UpdateStats:
        self._n_updates += 1
        actions_pi, log_prob, ent_coef = self._sample_and_step_ent_coef(batch)

        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(batch.next_observations)
            # (batch, critics, quantiles) -> (batch, all quantiles), sorted, the top ones dropped.
            next_quantiles = self.critic_target(batch.next_observations, next_actions).flatten(1).sort(dim=1).values
            kept = self.critic.quantiles_total - self.top_quantiles_to_drop_per_net * self.critic.n_critics
            next_quantiles = next_quantiles[:, :kept] - ent_coef * next_log_prob.reshape(-1, 1)
            target = self._clip_target(
                batch.rewards + (1 - batch.dones) * _discounts(batch, self.gamma) * next_quantiles
            )

        current = self.critic(batch.observations, batch.actions)  # (batch, critics, quantiles)
        # Every critic's quantiles against the same target quantiles (broadcast over critics).
        critic_loss = quantile_huber_loss(current, target.unsqueeze(1), sum_over_quantiles=False)
        self._optimize(self.critic, critic_loss)

        q_pi = self.critic(batch.observations, actions_pi).mean(dim=2).mean(dim=1, keepdim=True)
        actor_loss = (ent_coef * log_prob - q_pi).mean() + self.action_l2 * actions_pi.pow(2).mean()
        self._optimize(self.actor, actor_loss)
        # Q is the mean of a critic's quantiles: the critics' mean estimate.
        return UpdateStats(critic_loss.item(), actor_loss.item(), current.mean().item())


class MultiInputCrossQPolicy(CrossQPolicy):
    """sb3-contrib's CrossQ policy (its actor and batch-renormalised critics) on a Dict
    observation, which CrossQ's only policy, an MlpPolicy, does not take: the same networks
    on a dict features extractor (SB3's CombinedExtractor by default, as its MultiInputPolicy
    classes have; :func:`make_agent` gives it :class:`GoalInputs`, as to every agent)."""

    def __init__(
        self, observation_space: spaces.Space, action_space: spaces.Box, lr_schedule: Any, **kwargs: Any
    ) -> None:
        kwargs.setdefault("features_extractor_class", CombinedExtractor)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)


class HerCrossQ(_MaxEntropyStep, CrossQ):
    """CrossQ + HER under the thesis's protocol: SAC without target networks, whose critics
    renormalise their batches and see the current and the next states in one joint batch,
    and whose actor steps every ``policy_delay`` updates (sb3-contrib's ``CrossQ.train``,
    step for step)."""

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        **CrossQ.policy_aliases,
        "MultiInputPolicy": MultiInputCrossQPolicy,
    }

    def configure_her(self, **kwargs: Any) -> None:
        super().configure_her(**kwargs)
        # Between gradient steps the batch renormalisation layers are in eval mode, as
        # CrossQ.train leaves them: acting (rollouts, tests) normalises with their running
        # statistics and does not move them.
        self.actor.set_bn_training_mode(False)
        self.critic.set_bn_training_mode(False)

    def _average_running_stats(self, module: th.nn.Module) -> None:
        """Give every rank the ranks' mean of ``module``'s running statistics, which each
        moved by its own batch: the networks' buffers must agree across ranks as their
        parameters do (``Comm.check_identical`` compares both)."""
        if self.comm.size == 1:
            return
        stats = [
            m.get_buffer(name) for m in module.modules() if isinstance(m, BatchRenorm) for name in ("ra_mean", "ra_var")
        ]
        mean = th.from_numpy(self.comm.allreduce_sum(th.cat(stats).numpy())) / self.comm.size
        for stat, value in zip(stats, mean.split([s.numel() for s in stats]), strict=True):
            stat.copy_(value)

    def gradient_step(self, batch: DictReplayBufferSamples) -> UpdateStats:
        self._n_updates += 1
        ent_coef = self._ent_coef()
        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(batch.next_observations)

        # (s, a) and (s', a') in one pass in training mode: the critic's batch statistics are
        # those of both together (CrossQ.train says why), and its running ones move by them.
        n = len(batch.actions)
        joint_obs = {key: th.cat([batch.observations[key], batch.next_observations[key]]) for key in batch.observations}
        # (2 batch, critics), split and transposed as CrossQ.train lays them out: the gradients'
        # sums over the batch then run over the same memory layout, so they agree to the bit.
        self.critic.set_bn_training_mode(True)
        q_values = th.cat(self.critic(joint_obs, th.cat([batch.actions, next_actions])), dim=1)
        self.critic.set_bn_training_mode(False)
        self._average_running_stats(self.critic)
        current_q, next_q = th.split(q_values, n, dim=0)
        with th.no_grad():
            next_q = next_q.min(dim=1, keepdim=True).values - ent_coef * next_log_prob.reshape(-1, 1)
            target = self._clip_target(batch.rewards + (1 - batch.dones) * _discounts(batch, self.gamma) * next_q)
        critic_loss = 0.5 * th.stack([F.mse_loss(q, target) for q in current_q.T[..., None]]).sum()
        self._optimize(self.critic, critic_loss)

        actor_loss = float("nan")
        if self._n_updates % self.policy_delay == 0:
            self.actor.set_bn_training_mode(True)  # the actor's running statistics move by this batch
            actions_pi, log_prob = self.actor.action_log_prob(batch.observations)
            self.actor.set_bn_training_mode(False)
            self._average_running_stats(self.actor)
            log_prob = log_prob.reshape(-1, 1)
            self._step_ent_coef(log_prob)
            q_pi = th.cat(self.critic(batch.observations, actions_pi), dim=1).min(dim=1, keepdim=True).values
            loss = (ent_coef * log_prob - q_pi).mean() + self.action_l2 * actions_pi.pow(2).mean()
            self._optimize(self.actor, loss)
            actor_loss = loss.item()
        return UpdateStats(critic_loss.item(), actor_loss, current_q[:, 0].mean().item())


HerAgent = Union[HerDDPG, HerTD3, HerSAC, HerTQC, HerCrossQ]
ACTIVATIONS: dict[str, type[th.nn.Module]] = {
    "relu": th.nn.ReLU,
    "tanh": th.nn.Tanh,
    "elu": th.nn.ELU,
    "leaky_relu": th.nn.LeakyReLU,
}
_CLASSES = {"ddpg": HerDDPG, "td3": HerTD3, "sac": HerSAC, "tqc": HerTQC, "crossq": HerCrossQ}


def discount(agent_cfg: DictConfig, max_episode_steps: int) -> float:
    """The agent's gamma: as configured, or the thesis's 1 - 1/T."""
    return agent_cfg.gamma if agent_cfg.gamma is not None else 1.0 - 1.0 / max_episode_steps


def make_agent(cfg: DictConfig, env: Any, normalizer: ObsGoalNormalizer, comm: Comm, seed: int) -> HerAgent:
    """Build the configured agent on ``env`` (an SB3 VecEnv of the run's task)."""
    agent = cfg.agent
    algo = plain(agent.algo)
    gamma = discount(agent, cfg.task.max_episode_steps)
    kwargs: dict[str, Any] = dict(
        policy="MultiInputPolicy",
        env=env,
        learning_rate=agent.actor_lr,
        buffer_size=agent.buffer_size,
        learning_starts=0,
        batch_size=cfg.protocol.batch_size,
        tau=1.0 - agent.polyak,
        gamma=gamma,
        replay_buffer_class=NStepHerReplayBuffer,
        replay_buffer_kwargs=dict(
            n_sampled_goal=agent.replay_k,
            goal_selection_strategy=plain(agent.goal_selection),
            n_step=agent.n_step,
            gamma=gamma,
            normalizer=normalizer,  # the batches it samples are normalised as the policy's input
        ),
        policy_kwargs=dict(
            net_arch=[agent.hidden_size] * agent.n_hidden,
            activation_fn=ACTIVATIONS[plain(agent.activation)],
            features_extractor_class=GoalInputs,
            features_extractor_kwargs=dict(keys=POLICY_INPUTS[GoalFrame(cfg.goal_frame)]),
            # Adam's multi-tensor update: the for-loop default's arithmetic (bitwise), in a few
            # batched calls instead of ~10 per parameter tensor.
            optimizer_kwargs=dict(foreach=True),
        ),
        seed=seed,
        device="cpu",
    )
    policy_kwargs = kwargs["policy_kwargs"]
    if algo == "td3":
        kwargs.update(
            policy_delay=agent.policy_delay,
            target_policy_noise=agent.target_policy_noise,
            target_noise_clip=agent.target_noise_clip,
        )
    elif algo == "tqc":
        kwargs.update(top_quantiles_to_drop_per_net=agent.top_quantiles_to_drop_per_net)
        policy_kwargs.update(n_quantiles=agent.n_quantiles, n_critics=agent.n_critics)
    elif algo == "crossq":
        del kwargs["tau"]  # no target networks: CrossQ takes no tau
        kwargs.update(policy_delay=agent.policy_delay)
        policy_kwargs.update(
            n_critics=agent.n_critics,
            batch_norm_momentum=agent.batch_norm_momentum,
            renorm_warmup_steps=agent.renorm_warmup_steps,
        )
        # CrossQ's own Adam betas, which its policy sets only where no optimizer_kwargs are given.
        policy_kwargs["optimizer_kwargs"]["betas"] = (0.5, 0.999)
    model = _CLASSES[algo](**kwargs)
    model.configure_her(
        action_l2=agent.action_l2,
        target_range=(-1.0 / (1.0 - gamma), 0.0) if agent.clip_target else None,
        critic_lr=agent.critic_lr,
        comm=comm,
        normalizer=normalizer,
        targets_every_step=plain(agent.target_update) == "step",
    )
    for module in model.networks.values():
        comm.broadcast_module(module)
    return model
