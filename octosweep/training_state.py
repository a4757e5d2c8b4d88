"""The agent's and the normaliser's parts of a trainer's checkpoint, as tensors and plain
values for ``torch.load(weights_only=True)`` (octosweep/trainer.py puts them together with
its counters, the replay buffer's and the generators' states)."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.save_util import recursive_getattr

from octosweep.agents import HerAgent
from octosweep.normalizer import ObsGoalNormalizer


def agent_state(agent: HerAgent) -> dict[str, Any]:
    """``parameters``, SB3's own list (the policy's networks and targets, every optimizer),
    and ``torch_variables``, the tensors SB3 keeps beside them (SAC's entropy coefficient)."""
    return {
        "parameters": agent.get_parameters(),
        "torch_variables": {name: recursive_getattr(agent, name).detach() for name in _torch_variables(agent)},
    }


def load_agent_state(agent: HerAgent, state: dict[str, Any]) -> None:
    """Restore what :func:`agent_state` gave (``state`` may hold more keys); ``ValueError`` or
    ``KeyError`` where it does not fit ``agent``."""
    agent.set_parameters(state["parameters"], exact_match=True, device=agent.device)
    _load_torch_variables(agent, state["torch_variables"])


def load_policy_state(agent: HerAgent, state: dict[str, Any]) -> None:
    """Restore the policy's networks (and targets) and ``torch_variables`` of what
    :func:`agent_state` gave, leaving ``agent``'s optimisers as they are (a fine-tune starts
    its own); ``ValueError`` or ``RuntimeError`` where they do not fit ``agent``."""
    if "policy" not in state["parameters"]:
        raise KeyError("the checkpoint holds no policy")
    agent.set_parameters({"policy": state["parameters"]["policy"]}, exact_match=False, device=agent.device)
    _load_torch_variables(agent, state["torch_variables"])


def _load_torch_variables(agent: HerAgent, variables: dict[str, th.Tensor]) -> None:
    with th.no_grad():  # in place: SAC's entropy optimizer holds log_ent_coef itself
        for name, value in variables.items():
            recursive_getattr(agent, name).copy_(value)


def _torch_variables(agent: HerAgent) -> list[str]:
    """The tensors SB3 saves beside the state dicts (SAC's ``log_ent_coef``, or its fixed
    ``ent_coef_tensor``): get_parameters leaves them out, and SB3 names them only in the
    private ``_get_torch_save_params`` that its own save and load read (pinned SB3 versions)."""
    return [name for name in agent._get_torch_save_params()[1] if recursive_getattr(agent, name) is not None]


def normalizer_state(normalizer: ObsGoalNormalizer) -> dict[str, tuple[th.Tensor, float]]:
    """The normaliser's statistics, their sums as tensors."""
    return {name: (th.from_numpy(total), count) for name, (total, count) in normalizer.state_dict().items()}


def load_normalizer_state(normalizer: ObsGoalNormalizer, state: dict[str, tuple[th.Tensor, float]]) -> None:
    """Restore what :func:`normalizer_state` gave."""
    normalizer.load_state_dict({name: (total.numpy(), count) for name, (total, count) in state.items()})
